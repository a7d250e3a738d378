"""MPPI baseline and RAY-TOLD planner (SPEC §2): ``make_plan(cfg) -> plan(params, state, key)``."""

from raytold_jax.planner.config import (
    DEFAULT_INFLATION,
    METHODS,
    PERCEPTIONS,
    PlannerConfig,
    paper_config,
)
from raytold_jax.planner.hypotheses import (
    Hypotheses,
    hypotheses_from_observation,
    obstacle_snapshot,
)
from raytold_jax.planner.mppi import (
    PlanState,
    braking_sequence,
    init_plan_state,
    make_plan,
    mppi_weights,
    observe,
    rollout,
    terminal_observations,
)

__all__ = [
    "DEFAULT_INFLATION",
    "METHODS",
    "PERCEPTIONS",
    "Hypotheses",
    "PlanState",
    "PlannerConfig",
    "braking_sequence",
    "hypotheses_from_observation",
    "init_plan_state",
    "make_plan",
    "mppi_weights",
    "observe",
    "obstacle_snapshot",
    "paper_config",
    "rollout",
    "terminal_observations",
]
