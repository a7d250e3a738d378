"""Table II from whatever method results exist in a results folder (paper layout + intervals)."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np

from raytold_jax.evaluate.stats import mcnemar_exact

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


def _improvement(value: float, base: float, lower_is_better: bool = False) -> str:
    if base == 0:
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


def render_table(results: dict[str, dict[str, Any]]) -> str:
    """Markdown in the paper's Table II layout; rates with 95% Wilson intervals, Improv. columns
    relative to MPPI (success and safety margin: relative gain; collision: relative reduction),
    and the exact McNemar p-value of success against MPPI on the shared seeds."""
    base = results.get(BASELINE)
    header = (
        "| Method | Success Rate | Improv. | Collision Rate | Improv. | Safety Margin | Improv. "
        "| Out of bounds | Timeout | p (McNemar vs MPPI) | Episodes |\n"
        "|---|---|---|---|---|---|---|---|---|---|---|\n"
    )
    rows = []
    for name, data in results.items():
        m = data["metrics"]
        if base is None or name == BASELINE:
            imp_s = imp_c = imp_m = "-"
            p_text = "-"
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
            f"| {data.get('label', name)} | {_rate(m, 'success')} | {imp_s} | "
            f"{_rate(m, 'collision')} | {imp_c} | {m['safety_margin']:.2f} m | {imp_m} | "
            f"{_rate(m, 'out_of_bounds')} | {_rate(m, 'timeout')} | {p_text} | {m['episodes']} |"
        )
    note = (
        "\nRates: % with 95% Wilson intervals. Improv.: relative to MPPI (success and safety "
        "margin: gain; collision: reduction). p: exact two-sided McNemar test on paired success "
        "(discordant pairs: this method only / MPPI only).\n"
    )
    return header + "\n".join(rows) + "\n" + note


def write_table(folder: str | Path) -> Path:
    """Regenerate ``folder/table.md`` from the JSON results in ``folder``."""
    folder = Path(folder)
    results = load_results(folder)
    out = folder / "table.md"
    title = f"# Results: {folder.name}\n\n"
    out.write_text(title + render_table(results))
    return out
