"""Observation normalisation inside the model: raw 186-float x_t -> O(1) features.

Frame: **ego frame** for everything the LiDAR sees and for the goal. The scan is already
indexed relative to the heading (beam 0 along it), so rotating each beam's world-frame hit
velocity into the ego frame makes the pair (range_i, velocity_i) describe the same local
situation whatever the heading: obstacle avoidance is rotation-invariant, and the encoder then
need not learn a heading-dependent rotation for all 60 beams. The goal vector is rotated too
(it is what the steering has to turn towards). The absolute position and heading (as cos/sin)
are kept, scaled to the arena, because the walls (leaving the arena ends the episode) and the
fixed goal break that invariance.

Features (for B beams), in this order:
  position      2   (x - x_mid) / half_width, (y - y_mid) / half_height    in [-1, 1] inside
  heading       2   cos θ, sin θ
  speed         1   v / v_max
  goal          3   goal vector in the ego frame / arena length, distance / arena length
  ranges        B   range / lidar_range                                    in [0, 1]
  proximity     B   exp(-2 range / 1 m): resolves the last ~1.5 m where collisions are decided
  velocities    2B  hit velocities in the ego frame / obstacle_speed_scale (0 where no hit)
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from raytold_jax.env.observation import split_observation
from raytold_jax.told.config import TOLDConfig

PROXIMITY_DECAY = 2.0  # 1/m


def feature_dim(cfg: TOLDConfig) -> int:
    """Length of the normalised feature vector: 8 + 4 * n_beams (248 for 60 beams)."""
    return 8 + 4 * cfg.n_beams


def normalize_observation(obs: jax.Array, cfg: TOLDConfig) -> jax.Array:
    """Raw observations (..., 6 + 3B) in SI units -> features (..., 8 + 4B), see module doc."""
    parts = split_observation(obs, cfg.n_beams)
    x, y, heading, speed = (parts["ego"][..., i] for i in range(4))
    cos, sin = jnp.cos(heading), jnp.sin(heading)
    (x_lo, x_hi), (y_lo, y_hi) = cfg.arena_x, cfg.arena_y
    length = x_hi - x_lo
    position = jnp.stack(
        [
            (x - 0.5 * (x_lo + x_hi)) / (0.5 * length),
            (y - 0.5 * (y_lo + y_hi)) / (0.5 * (y_hi - y_lo)),
        ],
        axis=-1,
    )

    def to_ego(vx: jax.Array, vy: jax.Array) -> tuple[jax.Array, jax.Array]:
        # Rotation by -heading; cos/sin broadcast over a trailing beam axis when given one.
        c, s = (cos, sin) if vx.ndim == cos.ndim else (cos[..., None], sin[..., None])
        return c * vx + s * vy, -s * vx + c * vy

    gx, gy = to_ego(parts["goal_delta"][..., 0], parts["goal_delta"][..., 1])
    goal = jnp.stack([gx, gy, jnp.hypot(gx, gy)], axis=-1) / length
    ranges = parts["ranges"]
    hvx, hvy = to_ego(parts["hit_velocities"][..., 0], parts["hit_velocities"][..., 1])
    velocities = jnp.stack([hvx, hvy], axis=-1).reshape(ranges.shape[:-1] + (-1,))
    return jnp.concatenate(
        [
            position,
            jnp.stack([cos, sin, speed / cfg.v_max], axis=-1),
            goal,
            ranges / cfg.lidar_range,
            jnp.exp(-PROXIMITY_DECAY * ranges),
            velocities / cfg.obstacle_speed_scale,
        ],
        axis=-1,
    )
