"""What the planners believe about the crowd (SPEC §2): in the ``lidar`` regime one hypothesis
per beam that hit, in the ``simulator`` regime the simulator's own obstacles."""

from __future__ import annotations

import jax
import jax.numpy as jnp
from flax import struct

from raytold_jax.env.lidar import beam_directions, cast_rays
from raytold_jax.env.observation import (
    build_observation,
    goal_from_observation,
    split_observation,
)
from raytold_jax.env.types import EnvParams, EnvState


@struct.dataclass
class Hypotheses:
    """Obstacles the planner believes in, at the time of the observation.

    centres (B, 2) m and velocities (B, 2) m/s (world frame), valid (B,) bool. From a scan
    (``hypotheses_from_observation``) B is the beam count: a beam that saw nothing
    (range >= R_max) gives no hypothesis, and several beams on one obstacle give several
    hypotheses, which is harmless for a minimum-distance cost. From the simulator
    (``obstacle_snapshot``) B is the slot count and valid the active mask.
    """

    centres: jax.Array
    velocities: jax.Array
    valid: jax.Array

    def at(self, t: jax.Array | float) -> jax.Array:
        """Constant-velocity centres after t seconds, (B, 2)."""
        return self.centres + self.velocities * t


def hypotheses_from_observation(obs: jax.Array, params: EnvParams) -> Hypotheses:
    """The ``lidar`` regime's obstacles from one observation ``obs`` (obs_size,), one per beam
    (n_beams,): centre = p + (range + r) * beam direction, velocity = the beam's hit velocity,
    valid where the beam hit (range < lidar_range). vmap it for a batch."""
    parts = split_observation(obs, params.n_beams)
    ego, ranges = parts["ego"], parts["ranges"]
    direction = beam_directions(ego[2], params.n_beams)
    centres = ego[:2] + (ranges + params.obstacle_radius)[:, None] * direction
    return Hypotheses(
        centres=centres,
        velocities=parts["hit_velocities"],
        valid=ranges < params.lidar_range,
    )


def regime_obstacles(obs: jax.Array, params: EnvParams, snapshot: Hypotheses | None) -> Hypotheses:
    """The obstacles a planner that saw ``obs`` (obs_size,) plans against: the simulator's
    ``snapshot`` taken with it (``simulator`` regime) or, when None, the scan's hypotheses
    (``lidar`` regime)."""
    return hypotheses_from_observation(obs, params) if snapshot is None else snapshot


def obstacle_snapshot(env_state: EnvState) -> Hypotheses:
    """The ``simulator`` regime's obstacles: every slot's centre (S, 2), velocity (S, 2) and the
    active mask (S,) at this instant, and nothing of the crowd's future (no waypoints, preferred
    speeds or random forces). Works on a batched ``env_state`` too."""
    return Hypotheses(
        centres=env_state.obstacle_pos,
        velocities=env_state.obstacle_vel,
        valid=env_state.active,
    )


def min_clearance(
    positions: jax.Array, centres: jax.Array, valid: jax.Array, radius: float | jax.Array
) -> jax.Array:
    """Distance from each of ``positions`` (K, 2) to the nearest valid disc surface, (K,).

    ``centres`` (B, 2) is shared by all K positions (the hypotheses at one time step).
    """
    dx = positions[:, None, 0] - centres[None, :, 0]
    dy = positions[:, None, 1] - centres[None, :, 1]
    dist = jnp.sqrt(dx * dx + dy * dy) - radius
    return jnp.min(jnp.where(valid[None, :], dist, jnp.inf), axis=-1)


def predicted_observation(
    ego: jax.Array,
    goal: jax.Array,
    hypotheses: Hypotheses,
    t_ahead: float | jax.Array,
    params: EnvParams,
) -> jax.Array:
    """The observation (obs_size,) the planner expects at ``ego`` (4,) ``t_ahead`` s after the
    scan behind ``hypotheses``: a scan cast from ``ego`` at the hypotheses predicted that far
    (true radius: the layout and statistics the encoder saw), with goal ``goal`` (2,).

    RAY-TOLD's terminal observation x_{k,H} (SPEC §2) is this at each rollout's end, t_ahead = H
    dt; training can show the model the same view of its own data (``TrainConfig``'s
    ``planner_view_fraction``).
    """
    ranges, hit_velocities = cast_rays(
        ego[:2],
        ego[2],
        hypotheses.at(t_ahead),
        hypotheses.velocities,
        hypotheses.valid,
        params.obstacle_radius,
        params.n_beams,
        params.lidar_range,
    )
    return build_observation(ego, goal, ranges, hit_velocities)


def planner_view(
    earlier_obs: jax.Array,
    ego: jax.Array,
    t_ahead: float | jax.Array,
    params: EnvParams,
    snapshot: Hypotheses | None = None,
) -> jax.Array:
    """What a planner that saw ``earlier_obs`` (obs_size,) predicts it would observe at ``ego``
    (4,) ``t_ahead`` s later: ``predicted_observation`` with that observation's goal and the
    obstacles of its perception regime, the simulator's ``snapshot`` taken with it or, when None,
    the scan's hypotheses."""
    goal = goal_from_observation(earlier_obs)
    hypotheses = regime_obstacles(earlier_obs, params, snapshot)
    return predicted_observation(ego, goal, hypotheses, t_ahead, params)
