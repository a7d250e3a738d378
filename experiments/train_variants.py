"""The training variants tried to make RAY-TOLD beat MPPI (docs/raytold_attempts.md).

    python experiments/train_variants.py small            # -> runs/variant_small
    python experiments/train_variants.py planner-data     # -> runs/variant_planner-data
    python experiments/train_variants.py mixed-data       # -> runs/variant_mixed-data
    python experiments/train_variants.py mixed-data-256   # -> runs/variant_mixed-data-256
    python experiments/train_variants.py planner-sarsa    # -> runs/variant_planner-sarsa
    python experiments/train_variants.py wide             # -> runs/variant_wide

Each is the ``cpu`` preset with one change; the run resumes like ``make train``. Compare the
result on calibration seeds, never on the suites:

    python -m raytold_jax.evaluate --method raytold --alpha 0.2 --seeds 100000:100100 \\
        --ckpt runs/variant_small --results runs/calib_small
"""

from __future__ import annotations

import argparse
import dataclasses

from raytold_jax.planner.config import PlannerConfig
from raytold_jax.train.config import TrainConfig, preset
from raytold_jax.train.loop import train


def small() -> TrainConfig:
    """MLPs of 128 instead of 256 (encoder too): a cheaper terminal value for the planner."""
    base = preset("cpu")
    return dataclasses.replace(
        base, told=dataclasses.replace(base.told, hidden_dim=128, encoder_dim=128)
    )


def wide() -> TrainConfig:
    """MLPs of 512, the paper preset's width (encoder 256 as there), on the ``cpu`` preset's
    16 envs and schedule: MLP 128 loses ~9 points to the shipped MLP 256 at alpha 0.1, so width
    may be what the model lacks."""
    base = preset("cpu")
    return dataclasses.replace(base, told=dataclasses.replace(base.told, hidden_dim=512))


def planner_data() -> TrainConfig:
    """``small``, with the hybrid planner collecting the data instead of the noisy policy
    (RAY-TOLD, alpha 0.1, at K = 128 and M = 2 to halve its cost, in 8 envs)."""
    return dataclasses.replace(
        small(),
        n_envs=8,
        behaviour="planner",
        planner=PlannerConfig(method="raytold", alpha=0.1, num_samples=128, iterations=2),
    )


def mixed_data() -> TrainConfig:
    """``small`` with 16 envs, of which the hybrid planner (as in ``planner-data``) drives 4 and
    the noisy policy the other 12: the value sees the states the planner reaches, and the TD
    targets' bootstrap actions pi(s') stay among actions the data holds."""
    return dataclasses.replace(
        small(),
        behaviour="planner",
        planner=planner_data().planner,
        planner_envs=4,
    )


def mixed_data_256() -> TrainConfig:
    """``mixed-data``'s behaviour on the shipped model's own preset (``cpu``, MLP 256): the
    MLP-128 variants all sit below the shipped model at alpha 0.1, so this compares the data
    alone."""
    return dataclasses.replace(
        preset("cpu"),
        behaviour="planner",
        planner=planner_data().planner,
        planner_envs=4,
    )


def planner_sarsa() -> TrainConfig:
    """``planner-data`` with SARSA targets (td_bootstrap "behaviour"): the TD target bootstraps
    from the action the planner took next, so Q is the planner's value, not the policy's, and
    nothing is bootstrapped from actions the data never tried."""
    base = planner_data()
    return dataclasses.replace(base, told=dataclasses.replace(base.told, td_bootstrap="behaviour"))


VARIANTS = {
    "small": small,
    "planner-data": planner_data,
    "mixed-data": mixed_data,
    "mixed-data-256": mixed_data_256,
    "planner-sarsa": planner_sarsa,
    "wide": wide,
}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("variant", choices=sorted(VARIANTS))
    parser.add_argument("--run-dir", default=None, help="default: runs/variant_<variant>")
    args = parser.parse_args()
    cfg = VARIANTS[args.variant]()
    train(cfg, args.run_dir or f"runs/variant_{args.variant}")


if __name__ == "__main__":
    main()
