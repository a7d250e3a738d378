"""The training variants tried to make RAY-TOLD beat MPPI (docs/raytold_attempts.md).

    python experiments/train_variants.py small            # -> runs/variant_small
    python experiments/train_variants.py planner-data     # -> runs/variant_planner-data
    python experiments/train_variants.py mixed-data       # -> runs/variant_mixed-data
    python experiments/train_variants.py mixed-data-256   # -> runs/variant_mixed-data-256
    python experiments/train_variants.py planner-sarsa    # -> runs/variant_planner-sarsa
    python experiments/train_variants.py wide             # -> runs/variant_wide
    python experiments/train_variants.py utd4             # -> runs/variant_utd4
    python experiments/train_variants.py planner-view     # -> runs/variant_planner-view
    python experiments/train_variants.py planner-view-value  # -> runs/variant_planner-view-value
    python experiments/train_variants.py planner-view-q      # -> runs/variant_planner-view-q
    python experiments/train_variants.py sim-mixed-data-256  # -> runs/variant_sim-mixed-data-256
    python experiments/train_variants.py mean-symexp         # -> runs/variant_mean-symexp
    python experiments/train_variants.py sim-mixed-mean-symexp  # -> runs/variant_<name>
    python experiments/train_variants.py sim-planner-half       # -> runs/variant_<name>
    python experiments/train_variants.py sim-planner-three-quarters  # -> runs/variant_<name>
    python experiments/train_variants.py sim-planner-half-five-heads  # -> runs/variant_<name>

Each is the ``cpu`` preset with one change; the run resumes like ``make train``. ``--seed N``
trains the same variant from another training seed (-> runs/variant_<name>_seedN). Compare the
result on calibration seeds, never on the suites:

    python -m raytold_jax.evaluate --method raytold --alpha 0.2 --seeds 100000:100100 \\
        --ckpt runs/variant_small --results runs/calib_small
"""

from __future__ import annotations

import argparse
import dataclasses

from raytold_jax.planner.config import PlannerConfig
from raytold_jax.reproducibility import pin_xla_cpu
from raytold_jax.train.config import TrainConfig, preset
from raytold_jax.train.loop import train

# The hybrid planner that collects training data: RAY-TOLD at alpha 0.1, with K = 128 and M = 2
# to cut its cost about three-fold against the evaluation planner.
DATA_PLANNER = PlannerConfig(method="raytold", alpha=0.1, num_samples=128, iterations=2)


def _with_width(base: TrainConfig, hidden: int, encoder: int | None = None) -> TrainConfig:
    """``base`` with MLPs ``hidden`` wide (and the encoder ``encoder`` wide, if given)."""
    told = dataclasses.replace(base.told, hidden_dim=hidden)
    if encoder is not None:
        told = dataclasses.replace(told, encoder_dim=encoder)
    return dataclasses.replace(base, told=told)


def _with_model(base: TrainConfig, **changes: object) -> TrainConfig:
    """``base`` with its ``TOLDConfig`` fields ``changes`` replaced."""
    return dataclasses.replace(base, told=dataclasses.replace(base.told, **changes))


def _planner_collects(base: TrainConfig, planner_envs: int | None = None) -> TrainConfig:
    """``base`` with ``DATA_PLANNER`` driving the first ``planner_envs`` envs (all if None) and
    the noisy policy the rest."""
    return dataclasses.replace(
        base, behaviour="planner", planner=DATA_PLANNER, planner_envs=planner_envs
    )


def small() -> TrainConfig:
    """MLPs of 128 instead of 256 (encoder too): a cheaper terminal value for the planner."""
    return _with_width(preset("cpu"), 128, encoder=128)


def wide() -> TrainConfig:
    """MLPs of 512, the paper preset's width (encoder 256 as there), on the ``cpu`` preset's
    16 envs and schedule: MLP 128 loses ~9 points to the shipped MLP 256 at alpha 0.1, so width
    may be what the model lacks."""
    return _with_width(preset("cpu"), 512)


def planner_data() -> TrainConfig:
    """``small``, with the hybrid planner collecting all the data, in 8 envs."""
    return dataclasses.replace(_planner_collects(small()), n_envs=8)


def mixed_data() -> TrainConfig:
    """``small`` with 16 envs, of which the hybrid planner drives 4 and the noisy policy the
    other 12: the value sees the states the planner reaches, and the TD targets' bootstrap
    actions pi(s') stay among actions the data holds."""
    return _planner_collects(small(), planner_envs=4)


def mixed_data_256() -> TrainConfig:
    """``mixed-data``'s behaviour on the shipped model's own preset (``cpu``, MLP 256): the
    MLP-128 variants all sit below the shipped model at alpha 0.1, so this compares the data
    alone."""
    return _planner_collects(preset("cpu"), planner_envs=4)


def planner_sarsa() -> TrainConfig:
    """``planner-data`` with SARSA targets (td_bootstrap "behaviour"): the TD target bootstraps
    from the action the planner took next, so Q is the planner's value, not the policy's, and
    nothing is bootstrapped from actions the data never tried."""
    base = planner_data()
    return _with_model(base, td_bootstrap="behaviour")


def utd4() -> TrainConfig:
    """Four gradient updates per env step, as TD-MPC2 leans on, for 5 000 steps: 19 600 updates
    (the shipped run has 14 900) on a third of its data, ~10 min on the 2-core CPU."""
    return dataclasses.replace(preset("cpu"), updates_per_step=4, total_steps=5_000)


def planner_view() -> TrainConfig:
    """Half of each batch's first observations replaced by the planner's view of them from 3 s
    earlier (``planner_view_fraction`` 0.5): RAY-TOLD computes its terminal value on such views,
    whose scans miss what the old scan did not see, and which the shipped model never saw."""
    return dataclasses.replace(preset("cpu"), planner_view_fraction=0.5)


def planner_view_value() -> TrainConfig:
    """The views train the value only: every window stays real, and each one that has an
    x_{t-L} also gets Q at its view fitted to its first TD target (``planner_view_value_only``,
    fraction 1). With the views in every loss (``planner-view``) the policy prior collapsed
    (training success ~1%)."""
    return dataclasses.replace(
        preset("cpu"), planner_view_fraction=1.0, planner_view_value_only=True
    )


def planner_view_q() -> TrainConfig:
    """``planner-view-value`` with the views' gradient kept out of the encoder
    (``view_loss_trains_encoder`` False): only the Q heads learn from the views, so the encoder
    the policy prior reads is trained on real scans alone. Tests whether the views reached the
    policy prior (14% training success in ``planner-view-value``) through the shared encoder."""
    base = planner_view_value()
    return _with_model(base, view_loss_trains_encoder=False)


def sim_mixed_data_256() -> TrainConfig:
    """``mixed-data-256`` in the simulator regime: the hybrid planner that drives 4 of the 16
    envs sees the simulator's obstacles, as the evaluation planner of that regime does, so the
    value learns the states that planner reaches (~90% of its episodes succeed)."""
    base = mixed_data_256()
    return dataclasses.replace(base, planner=base.planner.replace(perception="simulator"))


def mean_symexp() -> TrainConfig:
    """The shipped recipe with values decoded as the distribution's mean in reward units,
    sum_i p_i symexp(b_i) (``value_decoding="mean_of_symexp"``), in the TD targets, the policy
    loss and Phi: TD-MPC2's symexp(sum_i p_i b_i) shrinks a two-peaked return toward 0."""
    base = preset("cpu")
    return _with_model(base, value_decoding="mean_of_symexp")


def sim_mixed_mean_symexp() -> TrainConfig:
    """``sim-mixed-data-256`` (the simulator regime's shipped recipe) with ``mean-symexp``'s
    decoding: the planner-collected data holds both peaks of the return, crashes and goals, so
    it is where symexp(sum_i p_i b_i) shrinks the value most."""
    base = sim_mixed_data_256()
    return _with_model(base, value_decoding="mean_of_symexp")


def sim_planner_half() -> TrainConfig:
    """``sim-mixed-data-256`` with the hybrid planner driving 8 of the 16 envs instead of 4:
    planner-collected data was the one change that helped in the simulator regime, so this
    doubles it, keeping half the envs on the noisy policy so that the TD targets' bootstrap
    actions pi(s') stay among actions the data holds."""
    return dataclasses.replace(sim_mixed_data_256(), planner_envs=8)


def sim_planner_three_quarters() -> TrainConfig:
    """``sim-planner-half`` with the hybrid planner driving 12 of the 16 envs: going from a
    quarter to a half of planner-collected data raised the recipe's three ``large`` seeds from
    +1.3 to +1.8 points over MPPI, so this takes the next step while 4 envs stay on the noisy
    policy (the bootstrap actions pi(s') of the TD targets stay among actions the data holds)."""
    return dataclasses.replace(sim_planner_half(), planner_envs=12)


def sim_planner_half_five_heads() -> TrainConfig:
    """``sim-planner-half`` with 5 Q heads, Table I's ensemble, instead of the ``cpu`` preset's 2:
    with 2 heads, the min over "2 random heads" of each TD target is always the min of both
    (pessimism compounding through the targets), and the planner's Phi, the mean of all heads,
    averages only two."""
    base = sim_planner_half()
    return _with_model(base, num_q=5)


VARIANTS = {
    "small": small,
    "planner-data": planner_data,
    "mixed-data": mixed_data,
    "mixed-data-256": mixed_data_256,
    "planner-sarsa": planner_sarsa,
    "wide": wide,
    "utd4": utd4,
    "planner-view": planner_view,
    "planner-view-value": planner_view_value,
    "planner-view-q": planner_view_q,
    "sim-mixed-data-256": sim_mixed_data_256,
    "mean-symexp": mean_symexp,
    "sim-mixed-mean-symexp": sim_mixed_mean_symexp,
    "sim-planner-half": sim_planner_half,
    "sim-planner-three-quarters": sim_planner_three_quarters,
    "sim-planner-half-five-heads": sim_planner_half_five_heads,
}


def main() -> None:
    pin_xla_cpu()
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("variant", choices=sorted(VARIANTS))
    parser.add_argument("--seed", type=int, default=0, help="training seed (TrainConfig.seed)")
    parser.add_argument(
        "--run-dir", default=None, help="default: runs/variant_<variant>[_seed<N> for N != 0]"
    )
    args = parser.parse_args()
    cfg = dataclasses.replace(VARIANTS[args.variant](), seed=args.seed)
    suffix = f"_seed{args.seed}" if args.seed else ""
    train(cfg, args.run_dir or f"runs/variant_{args.variant}{suffix}")


if __name__ == "__main__":
    main()
