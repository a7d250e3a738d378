"""Calibration curve (SPEC §6): MPPI success against the crowd's preferred speed.

Runs the default MPPI planner on calibration seeds (100 000 up, outside both suites) for several
preferred-speed ranges and writes docs/calibration.json and docs/calibration.png.

    python experiments/calibrate.py --episodes 32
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
from raytold_jax.planner import PlannerConfig, make_plan  # noqa: E402

SPEED_RANGES = [(0.05, 0.25), (0.1, 0.5), (0.2, 0.7), (0.3, 1.0), (0.5, 1.5)]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--episodes", type=int, default=32)
    parser.add_argument("--out", default="docs/calibration")
    args = parser.parse_args()
    seeds = list(range(CALIBRATION_START, CALIBRATION_START + args.episodes))
    cfg = PlannerConfig()
    rows = []
    for low, high in SPEED_RANGES:
        params = EnvParams(pref_speed_min=low, pref_speed_max=high)
        episodes = run_episodes(make_plan(cfg, params), None, seeds, params, desc=f"{low}-{high}")
        m = summarize(episodes, params.dt)
        rows.append(
            {"pref_speed": [low, high], **{k: m[k] for k in ("success", "collision", "timeout")}}
        )
        print(
            f"pref speed {low}-{high} m/s: success {m['success']['count']}/{len(seeds)}, "
            f"collision {m['collision']['count']}, timeout {m['timeout']['count']}",
            flush=True,
        )
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.with_suffix(".json").write_text(
        json.dumps({"seeds": [seeds[0], seeds[-1] + 1], "rows": rows}, indent=1)
    )
    fig, ax = plt.subplots(figsize=(6, 3.6))
    mids = [(r["pref_speed"][0] + r["pref_speed"][1]) / 2 for r in rows]
    for key, colour in (
        ("success", "tab:green"),
        ("collision", "tab:red"),
        ("timeout", "tab:grey"),
    ):
        rate = [100 * r[key]["rate"] for r in rows]
        low = [100 * (r[key]["rate"] - r[key]["ci95"][0]) for r in rows]
        high = [100 * (r[key]["ci95"][1] - r[key]["rate"]) for r in rows]
        ax.errorbar(mids, rate, yerr=[low, high], marker="o", capsize=3, color=colour, label=key)
    ax.axhspan(80, 95, color="tab:green", alpha=0.1, label="target band (80-95%)")
    ax.set_xticks(mids, [f"{a}-{b}" for a, b in (r["pref_speed"] for r in rows)])
    ax.set_xlabel("obstacle preferred speed range (m/s)")
    ax.set_ylabel(f"% of {len(seeds)} calibration scenarios")
    ax.set_ylim(0, 100)
    ax.legend(fontsize=7)
    ax.set_title("MPPI baseline vs crowd speed (95% Wilson intervals)")
    fig.tight_layout()
    fig.savefig(out.with_suffix(".png"), dpi=120)
    print(f"wrote {out.with_suffix('.png')}")


if __name__ == "__main__":
    main()
