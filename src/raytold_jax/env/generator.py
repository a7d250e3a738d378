"""Scenario generation: the random crowd at the start of an episode (SPEC §1)."""

from __future__ import annotations

import jax
import jax.numpy as jnp

from raytold_jax.env.dynamics import sample_in_arena
from raytold_jax.env.types import EnvParams, EnvState

# Candidates drawn per slot; the first one far enough from the start and from every placed
# obstacle is kept. At the maximum density (60 discs in 200 m^2) a candidate is accepted with
# probability >= ~0.2, so 64 candidates fail with probability < 1e-6 per slot.
SPAWN_CANDIDATES = 64


def spawn_obstacles(key: jax.Array, params: EnvParams) -> jax.Array:
    """(n_slots, 2) non-overlapping centres, each ``start_clearance`` (surface distance) from the
    ego start, placed slot by slot with rejection sampling inside a ``lax.scan``.

    If no candidate qualifies (practically never), the one farthest from the others is kept.
    """
    r = params.obstacle_radius
    start = jnp.stack([params.start_x, params.start_y])
    min_centre_gap = 2.0 * r + params.spawn_gap
    n = params.n_slots

    def place(carry, inputs):
        placed, count = carry
        slot_key, slot = inputs
        candidates = sample_in_arena(slot_key, SPAWN_CANDIDATES, params)
        d_others = jnp.linalg.norm(candidates[:, None, :] - placed[None, :, :], axis=-1)
        d_others = jnp.where(jnp.arange(n)[None, :] < count, d_others, jnp.inf)
        nearest_other = jnp.min(d_others, axis=-1)
        d_start = jnp.linalg.norm(candidates - start, axis=-1) - r
        ok = (nearest_other >= min_centre_gap) & (d_start >= params.start_clearance)
        score = jnp.where(ok, 1.0, 0.0) * 1e6 + jnp.where(
            d_start >= params.start_clearance, jnp.minimum(nearest_other, 1e3), -1.0
        )
        choice = jnp.where(jnp.any(ok), jnp.argmax(ok), jnp.argmax(score))
        placed = placed.at[slot].set(candidates[choice])
        return (placed, count + 1), None

    keys = jax.random.split(key, n)
    # float32, not a weak type: the state it becomes must keep one type across jitted calls.
    init = (jnp.full((n, 2), jnp.inf, jnp.float32), jnp.int32(0))
    (placed, _), _ = jax.lax.scan(place, init, (keys, jnp.arange(n)))
    return placed


def sample_state(key: jax.Array, params: EnvParams) -> EnvState:
    """A fresh episode: the ego at rest at the start, n ~ U{min..max} active obstacles with random
    preferred speeds, initial velocities (uniform direction, speed U(0, v_pref)) and waypoints."""
    k_count, k_pos, k_pref, k_dir, k_speed, k_wp = jax.random.split(key, 6)
    n = params.n_slots
    count = jax.random.randint(k_count, (), params.n_obstacles_min, params.n_obstacles_max + 1)
    active = jnp.arange(n) < count
    pos = spawn_obstacles(k_pos, params)
    pref = jax.random.uniform(
        k_pref, (n,), minval=params.pref_speed_min, maxval=params.pref_speed_max
    )
    direction = jax.random.uniform(k_dir, (n,), minval=-jnp.pi, maxval=jnp.pi)
    speed = pref * jax.random.uniform(k_speed, (n,))
    vel = speed[:, None] * jnp.stack([jnp.cos(direction), jnp.sin(direction)], axis=-1)
    vel = jnp.where(active[:, None], vel, 0.0)
    ego = jnp.array([params.start_x, params.start_y, 0.0, 0.0], dtype=jnp.float32)
    return EnvState(
        ego=ego,
        obstacle_pos=pos,
        obstacle_vel=vel,
        obstacle_pref_speed=pref,
        waypoints=sample_in_arena(k_wp, n, params),
        active=active,
        step_count=jnp.int32(0),
        heading_turns=jnp.int32(0),
    )
