"""The crowd arena (SPEC §1): pure functions over ``EnvParams`` / ``EnvState``."""

from raytold_jax.env.dynamics import (
    action_bounds,
    bicycle_step,
    crowd_step,
    sanitize_action,
    social_force,
)
from raytold_jax.env.environment import (
    OUTCOMES,
    episode_end,
    observe,
    out_of_bounds,
    reset,
    step,
    step_autoreset,
)
from raytold_jax.env.gymnax_env import CrowdNav
from raytold_jax.env.lidar import cast_rays, clearance
from raytold_jax.env.observation import (
    build_observation,
    goal_from_observation,
    goal_of,
    observed_ego,
    split_observation,
)
from raytold_jax.env.reward import REWARD_TERMS, reward_terms, total_reward
from raytold_jax.env.types import EnvParams, EnvState

__all__ = [
    "OUTCOMES",
    "REWARD_TERMS",
    "CrowdNav",
    "EnvParams",
    "EnvState",
    "action_bounds",
    "bicycle_step",
    "build_observation",
    "cast_rays",
    "clearance",
    "crowd_step",
    "episode_end",
    "goal_from_observation",
    "goal_of",
    "observe",
    "observed_ego",
    "out_of_bounds",
    "reset",
    "reward_terms",
    "sanitize_action",
    "social_force",
    "split_observation",
    "step",
    "step_autoreset",
    "total_reward",
]
