"""Interval estimates and paired tests for episode outcomes."""

from __future__ import annotations

import math

import numpy as np

Z_95 = 1.959963984540054


def wilson_interval(successes: int, trials: int, z: float = Z_95) -> tuple[float, float]:
    """95% Wilson score interval of a binomial proportion; (0, 1) for zero trials."""
    if trials < 0 or successes < 0 or successes > trials:
        raise ValueError(
            f"wilson_interval needs 0 <= successes <= trials, got {successes}/{trials}"
        )
    if trials == 0:
        return 0.0, 1.0
    p = successes / trials
    denom = 1.0 + z**2 / trials
    centre = (p + z**2 / (2 * trials)) / denom
    half = z * math.sqrt(p * (1 - p) / trials + z**2 / (4 * trials**2)) / denom
    # At 0 and at all successes the bound is exactly 0 (1) analytically; the float formula
    # leaves a ~1e-18 residue there.
    lower = 0.0 if successes == 0 else max(0.0, centre - half)
    upper = 1.0 if successes == trials else min(1.0, centre + half)
    return lower, upper


def _sign_test_p(wins: int, losses: int) -> float:
    """Exact two-sided binomial p-value of ``wins`` against ``losses`` under p = 1/2."""
    n = wins + losses
    if n == 0:
        return 1.0
    tail = sum(math.comb(n, i) for i in range(min(wins, losses) + 1)) / 2.0**n
    return min(1.0, 2.0 * tail)


def mcnemar_exact(a: np.ndarray, b: np.ndarray) -> dict[str, float]:
    """Exact (binomial) two-sided McNemar test on paired booleans ``a`` and ``b`` (same scenarios).

    Returns the discordant counts (``a_only``: a true and b false, ``b_only``) and the p-value.
    """
    a, b = np.asarray(a, bool), np.asarray(b, bool)
    if a.shape != b.shape:
        raise ValueError(f"mcnemar_exact needs paired arrays, got shapes {a.shape} and {b.shape}")
    a_only = int(np.sum(a & ~b))
    b_only = int(np.sum(~a & b))
    return {"a_only": a_only, "b_only": b_only, "p_value": _sign_test_p(a_only, b_only)}


def paired_difference_over_seeds(method: np.ndarray, baseline: np.ndarray) -> dict[str, float]:
    """Paired test of S trained models together (e.g. training seeds of a recipe) against a
    baseline.

    ``method`` (S, N): success of each of S trained models (training seeds) on N scenarios;
    ``baseline`` (N,): the baseline's success on the same scenarios. Per scenario, d = the
    models' mean success minus the baseline's. If the recipe's models and the baseline succeed
    with the same probability on every scenario, E[d] = 0; the test is the two-sided normal
    (large-N) test of mean(d) = 0 with the standard error of the N paired differences.

    A sign test on d would be wrong for S > 1: with a baseline that usually succeeds, a single
    failing model makes d negative, so d < 0 is more likely than d > 0 even when the models
    are exactly as good (success probability 0.8, S = 2: 0.288 against 0.192).

    It treats the S models as fixed: it tests these trained models together, not the spread a
    new training seed would add. Returns ``mean_difference`` (a fraction), its ``ci95``, the
    ``p_value`` and ``scenarios``.

    For S >= 2 it also returns two tests that count the spread between models:
    ``models_t_p_value``, the two-sided t-test (S - 1 degrees of freedom) of the S models' own
    mean differences from the baseline, which takes the scenarios (and the baseline's one run
    on them) as fixed; and ``both_sources_p_value``, the normal test with the two standard
    errors added in quadrature, which counts both sources of chance (the model-by-scenario
    noise twice, so it errs towards caution). Both are None for S = 1.
    """
    method = np.atleast_2d(np.asarray(method, bool))
    baseline = np.asarray(baseline, bool)
    if method.ndim != 2 or baseline.shape != method.shape[1:]:
        raise ValueError(
            "paired_difference_over_seeds needs method (S, N) and baseline (N,), got "
            f"{method.shape} and {baseline.shape}"
        )
    n = baseline.size
    if n < 2:
        raise ValueError(f"paired_difference_over_seeds needs at least 2 scenarios, got {n}")
    difference = method.mean(axis=0) - baseline
    mean = float(difference.mean())
    stderr = float(difference.std(ddof=1)) / math.sqrt(n)
    p_value = _two_sided_p(mean, stderr)
    models_t_p_value = both_sources_p_value = None
    seeds = method.shape[0]
    if seeds >= 2:
        per_model = method.mean(axis=1) - baseline.mean()
        models_stderr = float(per_model.std(ddof=1)) / math.sqrt(seeds)
        models_t_p_value = _two_sided_p(mean, models_stderr, t_dof=seeds - 1)
        both_sources_p_value = _two_sided_p(mean, math.hypot(stderr, models_stderr))
    return {
        "mean_difference": mean,
        "ci95": (mean - Z_95 * stderr, mean + Z_95 * stderr),
        "p_value": p_value,
        "scenarios": n,
        "models_t_p_value": models_t_p_value,
        "both_sources_p_value": both_sources_p_value,
    }


def _two_sided_p(mean: float, stderr: float, t_dof: int | None = None) -> float:
    """Two-sided p of mean = 0 given its standard error: normal, or Student t with ``t_dof``."""
    if stderr == 0.0:
        return 1.0 if mean == 0.0 else 0.0
    score = abs(mean) / stderr
    if t_dof is None:
        return math.erfc(score / math.sqrt(2.0))
    # Imported here: scipy.stats takes 1-2 s to import, and only this seeds-level test needs it
    # (every evaluation, test worker and CLI call would pay it otherwise).
    import scipy.stats

    return float(2.0 * scipy.stats.t.sf(score, t_dof))
