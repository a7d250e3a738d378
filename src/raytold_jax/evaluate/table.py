"""Table II from whatever method results exist in a results folder (paper layout + intervals)."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np

from raytold_jax.evaluate.stats import mcnemar_exact
from raytold_jax.reproducibility import MATCH_FIELDS, match_key

BASELINE = "mppi"


def method_order(name: str) -> tuple[int, float, str]:
    """MPPI first, then RAY-TOLD by alpha (variants such as ``raytold_a0.1_vs1.5`` after their
    alpha's plain row), then everything else by name."""
    if name == BASELINE:
        return (0, 0.0, name)
    if name.startswith("raytold_a"):
        return (1, float(name.removeprefix("raytold_a").split("_")[0]), name)
    return (2, 0.0, name)


def load_results(folder: str | Path) -> dict[str, dict[str, Any]]:
    """Every ``<method>.json`` in ``folder``, keyed by method name, in table order."""
    results = {}
    for path in sorted(Path(folder).glob("*.json")):
        data = json.loads(path.read_text())
        if "metrics" in data and "episodes" in data:
            results[data["method"]] = data
    return dict(sorted(results.items(), key=lambda item: method_order(item[0])))


def format_rate(rate: float, ci95: tuple[float, float]) -> str:
    """A rate and its 95% interval as the tables write them: ``74.0% [65, 82]``."""
    low, high = ci95
    return f"{100 * rate:.1f}% [{100 * low:.0f}, {100 * high:.0f}]"


def _rate(metrics: dict, key: str) -> str:
    return format_rate(metrics[key]["rate"], metrics[key]["ci95"])


def format_margin(metres: float | None) -> str:
    """A clearance in metres, or "-" where no episode had an obstacle (``summarize`` gives None)."""
    return "-" if metres is None else f"{metres:.2f} m"


def _improvement(value: float | None, base: float | None, lower_is_better: bool = False) -> str:
    if value is None or base is None or base == 0:
        return "n/a"
    change = (base - value) / base if lower_is_better else (value - base) / base
    return f"{100 * change:+.2f}%"


def paired_success_test(result: dict, baseline: dict) -> dict[str, float] | None:
    """Exact McNemar on success over the seeds both results share (None if they share none)."""
    seeds = np.asarray(result["episodes"]["seed"])
    base_seeds = np.asarray(baseline["episodes"]["seed"])
    common, idx, base_idx = np.intersect1d(seeds, base_seeds, return_indices=True)
    if len(common) == 0:
        return None
    success = np.asarray(result["episodes"]["outcome"])[idx] == "success"
    base_success = np.asarray(baseline["episodes"]["outcome"])[base_idx] == "success"
    test = mcnemar_exact(success, base_success)
    return {**test, "pairs": int(len(common))}


def comparable(result: dict, baseline: dict) -> bool:
    """Whether two results were made the same way (``reproducibility.MATCH_FIELDS`` of their
    ``provenance`` records agree), so that pairing their episodes compares methods, not
    machines or builds. A result without a record pairs with nothing."""
    key = match_key(result.get("provenance"))
    return key is not None and key == match_key(baseline.get("provenance"))


# What makes two rows the same run, besides their seeds: the method and how it was set up.
RUN_FIELDS = ("method", "planner_config", "env_params", "ckpt")


def reproduction(result: dict, committed: dict) -> dict[str, Any]:
    """How a new row ``result`` compares, episode for episode, with ``committed``, a row of
    the same run made before (``make eval`` against the row under ``results/``). Both are
    rows as loaded from their JSON files (lists, not tuples or arrays).

    Returns ``{"differs_in": [...]}``, the ``RUN_FIELDS`` (and ``"seeds"``, ``"episode
    fields"``) in which the two are not the same run, empty when they are; then also
    ``"episodes"``, ``"identical"`` (the episodes equal in every recorded field: outcome,
    steps, clearances, path length), ``"outcomes_differ"`` and ``"same_record"``
    (``comparable``: without it, identical episodes are not expected: another XLA build or
    flags compile other floats).
    """
    differs = [field for field in RUN_FIELDS if result.get(field) != committed.get(field)]
    new, old = result["episodes"], committed["episodes"]
    if new.get("seed") != old.get("seed"):
        differs.append("seeds")
    if set(new) != set(old):
        differs.append("episode fields")
    if differs:
        return {"differs_in": differs}
    same = np.ones(len(new["seed"]), bool)
    for key in new:
        same &= np.array([a == b for a, b in zip(new[key], old[key], strict=True)])
    outcomes = np.asarray(new["outcome"]) != np.asarray(old["outcome"])
    return {
        "differs_in": [],
        "episodes": int(len(same)),
        "identical": int(same.sum()),
        "outcomes_differ": int(outcomes.sum()),
        "same_record": comparable(result, committed),
    }


def render_table(results: dict[str, dict[str, Any]]) -> str:
    """Markdown in the paper's Table II layout; rates with 95% Wilson intervals, Improv. columns
    relative to MPPI (success and safety margin: relative gain; collision: relative reduction),
    and the exact McNemar p-value of success against MPPI on the shared seeds. Only rows whose
    provenance records match MPPI's are paired; any other row is marked with a dagger and gets
    no Improv. or p."""
    base = results.get(BASELINE)
    header = (
        "| Method | Success Rate | Improv. | Collision Rate | Improv. | Safety Margin | Improv. "
        "| Out of bounds | Timeout | p (McNemar vs MPPI) | Episodes |\n"
        "|---|---|---|---|---|---|---|---|---|---|---|\n"
    )
    rows = []
    unmatched = False
    for name, data in results.items():
        m = data["metrics"]
        label = data.get("label", name)
        if base is None or name == BASELINE:
            imp_s = imp_c = imp_m = "-"
            p_text = "-"
        elif not comparable(data, base):
            unmatched = True
            label += " †"
            imp_s = imp_c = imp_m = p_text = "†"
        else:
            bm = base["metrics"]
            imp_s = _improvement(m["success"]["rate"], bm["success"]["rate"])
            imp_c = _improvement(m["collision"]["rate"], bm["collision"]["rate"], True)
            imp_m = _improvement(m["safety_margin"], bm["safety_margin"])
            test = paired_success_test(data, base)
            p_text = (
                "-"
                if test is None
                else f"{test['p_value']:.3g} ({test['a_only']}/{test['b_only']})"
            )
        rows.append(
            f"| {label} | {_rate(m, 'success')} | {imp_s} | "
            f"{_rate(m, 'collision')} | {imp_c} | {format_margin(m['safety_margin'])} | {imp_m} | "
            f"{_rate(m, 'out_of_bounds')} | {_rate(m, 'timeout')} | {p_text} | {m['episodes']} |"
        )
    note = (
        "\nRates: % with 95% Wilson intervals. Improv.: relative to MPPI (success and safety "
        "margin: gain; collision: reduction). p: exact two-sided McNemar test on paired success "
        "(discordant pairs: this method only / MPPI only).\n"
    )
    if unmatched:
        note += (
            f"\n†: not paired with MPPI: the two rows' records ({', '.join(MATCH_FIELDS)}) "
            "differ or are missing, so their episodes were not made the same way.\n"
        )
    records = {
        (r.get("commit"), r.get("cpu"), r.get("xla_flags"), r.get("jax"))
        for r in (data.get("provenance") for data in results.values())
        if r
    }
    for commit, cpu, flags, jax_version in sorted(records, key=str):
        note += f"\nMade at commit {commit} on {cpu}, jax {jax_version}, XLA_FLAGS `{flags}`."
    return header + "\n".join(rows) + "\n" + note + ("\n" if records else "")


def write_table(folder: str | Path, reference: str | Path | None = None) -> Path:
    """Regenerate ``folder/table.md`` from the JSON results in ``folder``.

    ``reference``: a folder whose MPPI row stands in as the baseline when ``folder`` has none
    (``make eval`` of one method pairs it with the committed MPPI row of its suite and regime);
    the table says which file the baseline row came from. It is paired like any other row:
    only where the provenance records match.
    """
    folder = Path(folder)
    results = load_results(folder)
    borrowed = ""
    if BASELINE not in results and reference is not None:
        baseline = load_results(reference).get(BASELINE)
        if baseline is not None:
            results = {BASELINE: baseline, **results}
            borrowed = (
                f"\nThe MPPI row is the reference row in `{Path(reference) / BASELINE}.json`, "
                "not a run made into this folder.\n"
            )
    out = folder / "table.md"
    regimes = {
        data["provenance"]["perception"] for data in results.values() if data.get("provenance")
    }
    regime = f" ({', '.join(sorted(regimes))} perception)" if regimes else ""
    title = f"# Results: {folder.name}{regime}\n\n"
    out.write_text(title + render_table(results) + borrowed)
    return out
