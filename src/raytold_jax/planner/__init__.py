"""MPPI baseline and RAY-TOLD planner (SPEC §2): ``make_plan(cfg) -> plan(params, state, key)``."""

from raytold_jax.planner.config import METHODS, PlannerConfig, paper_config
from raytold_jax.planner.hypotheses import Hypotheses, hypotheses_from_observation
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
    "METHODS",
    "Hypotheses",
    "PlanState",
    "PlannerConfig",
    "braking_sequence",
    "hypotheses_from_observation",
    "init_plan_state",
    "make_plan",
    "mppi_weights",
    "observe",
    "paper_config",
    "rollout",
    "terminal_observations",
]
