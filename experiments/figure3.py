"""Paper Fig. 3 from the paired results: the four paper-suite scenarios where the methods'
outcomes differ most, each method's path over the obstacles' tracks, and a side-by-side GIF.

    python experiments/figure3.py --methods mppi raytold:0.1 raytold:0.2

Scenarios are ranked by how many methods disagree with MPPI's outcome there, RAY-TOLD successes
over MPPI failures first, then MPPI successes over RAY-TOLD failures.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np
from plot_trajectories import animate, parse_method, plot_trajectories, record

from raytold_jax.env import EnvParams
from raytold_jax.evaluate.cli import build_method
from raytold_jax.evaluate.table import load_results


def pick_scenarios(results: dict, names: list[str], count: int = 4) -> list[int]:
    """Seeds where the listed methods' outcomes differ most from MPPI's."""
    base = results["mppi"]["episodes"]
    seeds = np.asarray(base["seed"])
    base_ok = np.asarray(base["outcome"]) == "success"
    wins = np.zeros(len(seeds))
    losses = np.zeros(len(seeds))
    for name in names:
        if name == "mppi" or name not in results:
            continue
        ok = np.asarray(results[name]["episodes"]["outcome"]) == "success"
        wins += ok & ~base_ok
        losses += ~ok & base_ok
    order = np.lexsort((seeds, -losses, -wins))  # most RAY-TOLD wins first, then its losses
    chosen = [int(seeds[i]) for i in order if wins[i] + losses[i] > 0][:count]
    return chosen or [int(s) for s in seeds[:count]]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--methods", nargs="+", default=["mppi", "raytold:0.1", "raytold:0.2"])
    parser.add_argument("--results", default="results/paper")
    parser.add_argument("--out", default="docs/figure3.png")
    parser.add_argument("--gif", default="docs/raytold_vs_mppi.gif")
    args = parser.parse_args()
    params = EnvParams()
    methods = [build_method(name, alpha) for name, alpha in map(parse_method, args.methods)]
    seeds = pick_scenarios(load_results(args.results), [m.name for m in methods])
    print(f"scenarios: {seeds}")
    runs = record(methods, seeds, params)
    labels = {m.name: m.label for m in methods}
    plot_trajectories(runs, labels, seeds, params, Path(args.out))
    print(f"wrote {args.out}")
    animate(runs, labels, params, Path(args.gif))  # the first, most telling, scenario
    print(f"wrote {args.gif}")


if __name__ == "__main__":
    main()
