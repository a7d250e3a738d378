"""RAY-TOLD with PlannerConfig fields changed, on calibration seeds (never the suites).

    python experiments/eval_planner_variant.py policy-anchor --alpha 0.1 \\
        --set '{"policy_anchor": true}'

writes ``results/calibration/seeds_<start>-<stop>/<name>/raytold_a<alpha>.json`` and the table of
that folder (copy the MPPI row of the same seeds there to get the paired p-value).
"""

from __future__ import annotations

import argparse
import dataclasses
import json

from raytold_jax.env import EnvParams
from raytold_jax.evaluate.cli import build_method, evaluate, results_folder
from raytold_jax.evaluate.suites import CALIBRATION_START, calibration_seeds
from raytold_jax.planner import PERCEPTIONS, make_plan
from raytold_jax.reproducibility import pin_xla_cpu


def main() -> None:
    pin_xla_cpu()
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("name", help="folder name of the variant")
    parser.add_argument("--alpha", type=float, default=0.1, help="RAY-TOLD's; 0.2 ships")
    parser.add_argument("--set", default="{}", help="JSON object of PlannerConfig fields")
    parser.add_argument("--seeds", default=f"{CALIBRATION_START}:{CALIBRATION_START + 200}")
    parser.add_argument("--ckpt", default=None)
    parser.add_argument("--perception", default="simulator", choices=PERCEPTIONS)
    parser.add_argument("--results", default="results/calibration")
    args = parser.parse_args()
    try:
        seeds = calibration_seeds(args.seeds)
    except ValueError as err:
        parser.error(str(err))
    method = build_method("raytold", args.alpha, args.ckpt, perception=args.perception)
    try:
        cfg = method.config.replace(**json.loads(args.set))
    except (TypeError, ValueError) as err:
        parser.error(f"--set: {err}")
    method = dataclasses.replace(
        method,
        config=cfg,
        plan=make_plan(cfg, EnvParams(), method.model_cfg),
        label=f"{method.label[:-1]}, {args.name})",
    )
    folder = (
        results_folder(args.results, "calibration", args.seeds, perception=args.perception)
        / args.name
    )
    result = evaluate(method, seeds, folder)
    print(f"{method.label}: success {result['metrics']['success']} -> {folder}")


if __name__ == "__main__":
    main()
