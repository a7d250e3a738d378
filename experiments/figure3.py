"""Paper Fig. 3 from the paired results: the four paper-suite scenarios where the methods'
outcomes differ most, each method's path over the obstacles' tracks, and a side-by-side GIF.

    python experiments/figure3.py --methods mppi raytold:0.1 raytold:0.2

The whole suite is re-simulated, traces recorded, in the batch the table was made in: XLA
rounds a smaller batch differently (by ~1e-6 in a plan), and the ego's path through a crowd is
chaotic enough that such a difference flips outcomes (a batch of the 12 most telling scenarios
kept the table's disagreement in only 2 of them). In the table's batch the re-run is the
table's: the 300 `simulator` episodes of the three default rows came back with the table's
outcomes (MPPI's 100 with the same lengths too, 98 identical in every field). Scenarios are
ranked on the re-run by how many methods disagree with MPPI's outcome there, RAY-TOLD successes
over MPPI failures first, then MPPI successes over RAY-TOLD failures. The three default methods
took 26 minutes on 2 cores beside another job.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np
from plot_trajectories import animate, parse_method, plot_trajectories, record

from raytold_jax.env import EnvParams
from raytold_jax.evaluate.cli import build_method
from raytold_jax.evaluate.table import load_results
from raytold_jax.planner import PERCEPTIONS
from raytold_jax.reproducibility import pin_xla_cpu


def rank_disagreement(seeds, outcomes: dict[str, np.ndarray], count: int) -> list[int]:
    """Positions of the ``count`` seeds where the other methods' success differs most from
    MPPI's: most wins over MPPI first, then most losses."""
    base_ok = np.asarray(outcomes["mppi"]) == "success"
    wins = np.zeros(len(seeds))
    losses = np.zeros(len(seeds))
    for name, outcome in outcomes.items():
        if name == "mppi":
            continue
        ok = np.asarray(outcome) == "success"
        wins += ok & ~base_ok
        losses += ~ok & base_ok
    order = np.lexsort((np.asarray(seeds), -losses, -wins))
    return [int(i) for i in order[:count]]


def subset(run: dict, positions: list[int]) -> dict:
    """The recorded run restricted to the scenarios at ``positions`` (time-major traces too)."""
    time_major = {"ego", "obstacles", "live"}
    return {
        key: (value[:, positions] if key in time_major else value[positions])
        if isinstance(value, np.ndarray)
        else value
        for key, value in run.items()
    }


def main() -> None:
    pin_xla_cpu()
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--methods", nargs="+", default=["mppi", "raytold:0.1", "raytold:0.2"])
    parser.add_argument("--perception", default="simulator", choices=PERCEPTIONS)
    parser.add_argument("--results", default=None, help="default results/<perception>/paper")
    parser.add_argument("--out", default="docs/figure3.png")
    parser.add_argument("--gif", default="docs/raytold_vs_mppi.gif")
    args = parser.parse_args()
    params = EnvParams()
    methods = [
        build_method(name, alpha, perception=args.perception)
        for name, alpha in map(parse_method, args.methods)
    ]
    results = load_results(args.results or f"results/{args.perception}/paper")
    names = [m.name for m in methods if m.name in results]
    seeds = [int(s) for s in results["mppi"]["episodes"]["seed"]]
    table = {name: results[name]["episodes"]["outcome"] for name in names}
    runs = record(methods, seeds, params)
    rerun = {name: run["outcome"] for name, run in runs.items()}
    for name in names:
        same = int(np.sum(np.asarray(rerun[name]) == np.asarray(table[name])))
        print(f"{name}: {same} of {len(seeds)} outcomes as in the table")
    chosen = rank_disagreement(seeds, rerun, 4)
    runs = {name: subset(run, chosen) for name, run in runs.items()}
    seeds = [seeds[i] for i in chosen]
    for i, seed in enumerate(seeds):
        print(f"scenario {seed}: " + ", ".join(f"{n} {runs[n]['outcome'][i]}" for n in runs))
    labels = {m.name: m.label for m in methods}
    plot_trajectories(runs, labels, seeds, params, Path(args.out), args.perception)
    print(f"wrote {args.out}")
    # The GIF shows the first, most telling, scenario.
    animate(runs, labels, params, Path(args.gif), args.perception)
    print(f"wrote {args.gif}")


if __name__ == "__main__":
    main()
