"""``python -m raytold_jax.train --preset {cpu,gpu,paper,smoke} --run-dir DIR`` (``make train``).

Trains on every device JAX sees; a multi-host run starts every process with the ``RAYTOLD_*``
variables of ``raytold_jax.distributed`` (docs/distributed.md)."""

from __future__ import annotations

import argparse
import sys

import jax

from raytold_jax.distributed import data_mesh, initialize_from_env, main_print
from raytold_jax.reproducibility import pin_xla_cpu
from raytold_jax.train.checkpoint import ConfigMismatchError
from raytold_jax.train.config import BEHAVIOURS, PRESETS, preset
from raytold_jax.train.loop import TrainingDivergedError, check_mesh, train


def main(argv: list[str] | None = None) -> int:
    pin_xla_cpu(compilation_cache=True)
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--preset", default="cpu", choices=sorted(PRESETS))
    parser.add_argument("--run-dir", default=None, help="default: runs/<preset>")
    parser.add_argument(
        "--total-steps", type=int, default=None, help="override the preset's run length"
    )
    parser.add_argument("--seed", type=int, default=None)
    parser.add_argument(
        "--behaviour",
        default="policy",
        choices=BEHAVIOURS,
        help="who acts while collecting: the policy prior with noise, or the hybrid planner",
    )
    parser.add_argument(
        "--planner-envs",
        type=int,
        default=None,
        help="with --behaviour planner: the planner drives only the first N envs, the noisy "
        "policy the rest (default: all)",
    )
    args = parser.parse_args(argv)
    try:
        initialize_from_env()
    except ValueError as err:
        parser.error(str(err))
    overrides = {}
    if args.planner_envs is not None:
        overrides["planner_envs"] = args.planner_envs
    if args.total_steps is not None:
        overrides["total_steps"] = args.total_steps
    if args.seed is not None:
        overrides["seed"] = args.seed
    try:
        cfg = preset(args.preset, behaviour=args.behaviour, **overrides)
        check_mesh(cfg, data_mesh())
    except ValueError as err:
        parser.error(str(err))
    run_dir = args.run_dir or f"runs/{args.preset}"
    main_print(
        f"preset {args.preset}: {cfg.total_steps} steps x {cfg.n_envs} envs "
        f"({cfg.env_steps} env steps), {cfg.updates_per_step} update(s)/step on "
        f"{jax.device_count()} device(s) of {jax.process_count()} process(es) -> {run_dir}",
        flush=True,
    )
    try:
        summary = train(cfg, run_dir)
    except (TrainingDivergedError, ConfigMismatchError) as err:
        print(f"error: {err}", file=sys.stderr)
        return 1
    rate = summary.get("success_rate")
    rate = "-" if rate is None else f"{rate:.2f}"
    main_print(f"done: step {summary['step']}, training success rate of the last interval {rate}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
