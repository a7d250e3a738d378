"""One planner row, several trained models of the same recipe, against one baseline.

A Table II row measures one trained model; training runs of one recipe differ by several points
(docs/raytold_attempts.md). This script puts the rows of several models (training seeds) side by
side, each paired with the same baseline episodes, and adds a test of the models together: per
scenario, their mean success minus the baseline's, and the normal test of its mean
(``evaluate.stats.paired_difference_over_seeds``; the models are taken as fixed, so this is not
a test of the recipe over new training seeds).

    python experiments/training_seed_spread.py \\
        --baseline results/lidar/large/mppi.json \\
        --rows "seed 0 (shipped)=results/lidar/large/raytold_a0.1.json" \\
               "seed 1=results/training_seeds/cpu-seed1/large/raytold_a0.1.json" \\
        --out results/training_seeds/large.md --plot docs/training_seeds_large.png

The rows made with the code before the goal-term fix, each folder with the MPPI row it was
paired with, are in ``results/training_seeds/before_goal_fix/``.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import matplotlib
import numpy as np

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402

from raytold_jax.evaluate.stats import mcnemar_exact, paired_difference_over_seeds, wilson_interval
from raytold_jax.evaluate.table import format_rate


def successes_by_seed(path: str | Path) -> dict[int, bool]:
    """{scenario seed: success} from a results JSON of ``python -m raytold_jax.evaluate``."""
    episodes = json.loads(Path(path).read_text())["episodes"]
    return {
        int(s): o == "success" for s, o in zip(episodes["seed"], episodes["outcome"], strict=True)
    }


def spread_table(baseline: str | Path, rows: dict[str, str | Path]) -> tuple[str, dict]:
    """Markdown table and a summary dict: each row against the baseline, then the pooled test."""
    base = successes_by_seed(baseline)
    runs = {name: successes_by_seed(path) for name, path in rows.items()}
    scenarios = sorted(set(base).intersection(*runs.values()))
    if not scenarios:
        raise ValueError("the rows and the baseline share no scenario seeds")
    b = np.array([base[s] for s in scenarios])
    models = np.array([[run[s] for s in scenarios] for run in runs.values()])
    n = len(scenarios)
    left_out = {
        name: len(seeds) - n
        for name, seeds in [("baseline", base), *runs.items()]
        if len(seeds) > n
    }
    listed = ", ".join(f"{name} {count}" for name, count in left_out.items())
    note = f"; left out, not in every file: {listed}" if left_out else ""

    def rate(x: np.ndarray) -> str:
        return format_rate(x.mean(), wilson_interval(int(x.sum()), n))

    lines = [
        f"Paired on {n} scenarios (seeds {scenarios[0]}–{scenarios[-1]}){note}; "
        f"baseline {rate(b)}.",
        "",
        "| model | success | vs baseline | p (exact McNemar) | only this model / only baseline |",
        "|---|---|---|---|---|",
    ]
    summary = {
        "scenarios": n,
        "left_out": left_out,
        "baseline_success": float(b.mean()),
        "baseline_ci95": wilson_interval(int(b.sum()), n),
        "rows": {},
    }
    for name, x in zip(runs, models, strict=True):
        test = mcnemar_exact(x, b)
        diff = 100 * (x.mean() - b.mean())
        lines.append(
            f"| {name} | {rate(x)} | {diff:+.1f} points | {test['p_value']:.3g} | "
            f"{test['a_only']} / {test['b_only']} |"
        )
        summary["rows"][name] = {
            "success": float(x.mean()),
            "ci95": wilson_interval(int(x.sum()), n),
            **test,
        }
    pooled = paired_difference_over_seeds(models, b)
    low, high = (100 * x for x in pooled["ci95"])
    lines += [
        f"| mean of the {len(runs)} models (paired difference per scenario) | "
        f"{100 * models.mean():.1f}% | {100 * pooled['mean_difference']:+.1f} points "
        f"[{low:+.1f}, {high:+.1f}] | {pooled['p_value']:.3g} (normal test) | |",
        "",
        "Last row: per scenario, the models' mean success minus the baseline's; its mean with a "
        "95% interval and the two-sided normal test of mean 0. It treats these models as fixed: "
        "it does not cover the spread of a new training seed.",
    ]
    if pooled["models_t_p_value"] is not None:
        lines += [
            "",
            f"Counting the spread between models: a t-test over the {len(runs)} models' own "
            f"differences from the baseline gives p = {pooled['models_t_p_value']:.3g} (it takes "
            "the scenarios and the baseline's run on them as fixed); with both standard errors "
            f"added, p = {pooled['both_sources_p_value']:.3g}.",
        ]
    summary["pooled"] = pooled
    return "\n".join(lines) + "\n", summary


def plot_spread(summary: dict, title: str, path: str | Path) -> None:
    """Each model's success with its 95% interval, the baseline's as a band, and the models'
    mean difference with its interval in the legend."""
    names = list(summary["rows"])
    fig, ax = plt.subplots(figsize=(6.4, 0.55 * len(names) + 1.8), dpi=120)
    low, high = summary["baseline_ci95"]
    b_rate = summary["baseline_success"]
    ax.axvspan(100 * low, 100 * high, color="0.88")
    ax.axvline(100 * summary["baseline_success"], color="0.4", lw=1)
    right = 100 * high
    for i, name in enumerate(names):
        row = summary["rows"][name]
        rate = 100 * row["success"]
        lo, hi = (100 * v for v in row["ci95"])
        right = max(right, hi)
        significant = row["p_value"] < 0.05
        colour = (
            "tab:blue" if not significant else ("tab:green" if rate > 100 * b_rate else "tab:red")
        )
        ax.errorbar(rate, i, xerr=[[rate - lo], [hi - rate]], fmt="o", color=colour, capsize=3)
        ax.annotate(
            f"p = {row['p_value']:.2g}", (hi, i), xytext=(5, -3), textcoords="offset points"
        )
    pooled = summary["pooled"]
    d_lo, d_hi = (100 * v for v in pooled["ci95"])
    ax.set_yticks(range(len(names)), names)
    ax.set_ylim(len(names) - 0.4, -0.6)
    ax.set_xlim(None, right + 0.3 * (right - 100 * low))
    ax.set_xlabel(
        "success rate (%) with 95% Wilson intervals\n"
        "grey: the baseline and its interval; p: exact McNemar against it\n"
        "green / red: significantly better / worse than the baseline (p < 0.05)",
        fontsize=8,
    )
    ax.set_title(
        f"{title}\nmodels' mean minus baseline: {100 * pooled['mean_difference']:+.1f} points "
        f"[{d_lo:+.1f}, {d_hi:+.1f}], p = {pooled['p_value']:.2g}",
        fontsize=9,
    )
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--baseline", required=True, help="the baseline's results JSON")
    parser.add_argument(
        "--rows", nargs="+", required=True, help="NAME=PATH of each model's results JSON"
    )
    parser.add_argument("--out", required=True, help="Markdown file to write (JSON beside it)")
    parser.add_argument("--plot", default=None, help="PNG of the rows against the baseline")
    parser.add_argument("--title", default="", help="title of the plot")
    args = parser.parse_args(argv)
    rows = {}
    for item in args.rows:
        name, sep, path = item.partition("=")
        if not sep or not name or not path:
            parser.error(f"--rows takes NAME=PATH, got {item!r}")
        if name in rows:
            parser.error(f"--rows names {name!r} twice")
        rows[name] = path
    table, summary = spread_table(args.baseline, rows)
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(table)
    out.with_suffix(".json").write_text(json.dumps(summary, indent=2) + "\n")
    if args.plot:
        plot_spread(summary, args.title or out.stem, args.plot)
    print(table)


if __name__ == "__main__":
    main()
