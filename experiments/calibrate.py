"""Calibration curves (SPEC §6), on calibration seeds (100 000 up, outside both suites) only.

``--sweep crowd-speed`` runs the default MPPI planner for several preferred-speed ranges of the
crowd (docs/calibration.{json,png}); ``--sweep inflation`` runs it in one perception regime for
several rollout inflations (docs/calibration_inflation_<perception>.{json,png}).

    python experiments/calibrate.py --episodes 32
    python experiments/calibrate.py --sweep inflation --perception simulator --episodes 200
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402

from raytold_jax.env import EnvParams  # noqa: E402
from raytold_jax.evaluate.metrics import summarize  # noqa: E402
from raytold_jax.evaluate.runner import run_episodes  # noqa: E402
from raytold_jax.evaluate.suites import CALIBRATION_START  # noqa: E402
from raytold_jax.planner import PERCEPTIONS, PlannerConfig, make_plan  # noqa: E402
from raytold_jax.reproducibility import pin_xla_cpu, provenance  # noqa: E402

SPEED_RANGES = [(0.05, 0.25), (0.1, 0.5), (0.2, 0.7), (0.3, 1.0), (0.5, 1.5)]
INFLATIONS = [-0.2, -0.1, 0.0, 0.1, 0.2]
OUTCOME_KEYS = ("success", "collision", "timeout")


def run_setting(cfg: PlannerConfig, params: EnvParams, seeds: list[int], name: str) -> dict:
    """MPPI with ``cfg`` in arena ``params`` on ``seeds``: success / collision / timeout."""
    plan = make_plan(cfg, params)
    episodes = run_episodes(plan, None, seeds, params, desc=name, perception=cfg.perception)
    m = summarize(episodes, params.dt)
    print(
        f"{name}: success {m['success']['count']}/{len(seeds)}, "
        f"collision {m['collision']['count']}, timeout {m['timeout']['count']}",
        flush=True,
    )
    return {key: m[key] for key in OUTCOME_KEYS}


def plot_curve(
    rows: list[dict], xs: list[float], ticks: list[str], xlabel: str, title: str, n: int, out: Path
) -> None:
    """Success, collision and timeout rates with their 95% intervals against ``xs``."""
    fig, ax = plt.subplots(figsize=(6, 3.6))
    for key, colour in zip(OUTCOME_KEYS, ("tab:green", "tab:red", "tab:grey"), strict=True):
        rate = [100 * r[key]["rate"] for r in rows]
        low = [100 * (r[key]["rate"] - r[key]["ci95"][0]) for r in rows]
        high = [100 * (r[key]["ci95"][1] - r[key]["rate"]) for r in rows]
        ax.errorbar(xs, rate, yerr=[low, high], marker="o", capsize=3, color=colour, label=key)
    ax.axhspan(80, 95, color="tab:green", alpha=0.1, label="target band (80-95%)")
    ax.set_xticks(xs, ticks)
    ax.set_xlabel(xlabel)
    ax.set_ylabel(f"% of {n} calibration scenarios")
    ax.set_ylim(0, 100)
    ax.legend(fontsize=7)
    ax.set_title(title)
    fig.tight_layout()
    fig.savefig(out.with_suffix(".png"), dpi=120)
    print(f"wrote {out.with_suffix('.png')}")


def main() -> None:
    pin_xla_cpu()
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--sweep", default="crowd-speed", choices=("crowd-speed", "inflation"))
    parser.add_argument("--perception", default="lidar", choices=PERCEPTIONS)
    parser.add_argument("--episodes", type=int, default=32)
    parser.add_argument("--out", default=None, help="output stem (default under docs/)")
    args = parser.parse_args()
    seeds = list(range(CALIBRATION_START, CALIBRATION_START + args.episodes))
    rows = []
    if args.sweep == "crowd-speed":
        cfg = PlannerConfig(perception=args.perception)
        for low, high in SPEED_RANGES:
            params = EnvParams(pref_speed_min=low, pref_speed_max=high)
            row = run_setting(cfg, params, seeds, f"pref speed {low}-{high} m/s")
            rows.append({"pref_speed": [low, high], **row})
        xs = [(low + high) / 2 for low, high in SPEED_RANGES]
        ticks = [f"{low}-{high}" for low, high in SPEED_RANGES]
        xlabel, title = "obstacle preferred speed range (m/s)", "MPPI baseline vs crowd speed"
        out = Path(args.out or "docs/calibration")
    else:
        params = EnvParams()
        for inflation in INFLATIONS:
            cfg = PlannerConfig(perception=args.perception, inflation=inflation)
            row = run_setting(cfg, params, seeds, f"{args.perception} inflation {inflation:+g} m")
            rows.append({"inflation": inflation, **row})
        xs, ticks = INFLATIONS, [f"{x:+g}" for x in INFLATIONS]
        xlabel = "rollout inflation of the obstacle radius (m)"
        title = f"MPPI vs inflation, {args.perception} perception"
        out = Path(args.out or f"docs/calibration_inflation_{args.perception}")
    out.parent.mkdir(parents=True, exist_ok=True)
    record = {
        "seeds": [seeds[0], seeds[-1] + 1],
        "provenance": provenance(args.perception),
        "rows": rows,
    }
    out.with_suffix(".json").write_text(json.dumps(record, indent=1))
    plot_curve(rows, xs, ticks, xlabel, f"{title} (95% Wilson intervals)", len(seeds), out)


if __name__ == "__main__":
    main()
