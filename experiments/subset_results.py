"""Restrict a method's results to a seed range, so that a partial run of another method on that
range gets a like-for-like, paired table.

    python experiments/subset_results.py results/lidar/large/mppi.json 1000:1250 \
        results/lidar/seeds_1000-1250
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np

from raytold_jax.evaluate.metrics import summarize
from raytold_jax.evaluate.suites import parse_seeds
from raytold_jax.evaluate.table import write_table


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("source", help="a <method>.json written by raytold_jax.evaluate")
    parser.add_argument("seeds", help="START:STOP")
    parser.add_argument("out_dir")
    args = parser.parse_args()
    data = json.loads(Path(args.source).read_text())
    wanted = set(parse_seeds(None, args.seeds))
    episodes = data["episodes"]
    keep = [i for i, seed in enumerate(episodes["seed"]) if seed in wanted]
    if len(keep) != len(wanted):
        raise SystemExit(f"{args.source} holds {len(keep)} of the {len(wanted)} seeds asked for")
    subset = {key: [values[i] for i in keep] for key, values in episodes.items()}
    metrics = summarize({key: np.asarray(values) for key, values in subset.items()})
    out = {**data, "episodes": subset, "metrics": {**data["metrics"], **metrics}}
    out["subset_of"] = args.source
    folder = Path(args.out_dir)
    folder.mkdir(parents=True, exist_ok=True)
    (folder / Path(args.source).name).write_text(json.dumps(out, indent=1))
    print(write_table(folder).read_text())


if __name__ == "__main__":
    main()
