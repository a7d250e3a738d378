"""The 60-beam occlusion-aware LiDAR (SPEC §1) and exact clearance.

One ``cast_rays`` serves the simulator, the planners' terminal observations and the tests.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp


def beam_angles(heading: jax.Array, n_beams: int) -> jax.Array:
    """(n_beams,) world-frame angles heading + 2 pi i / n_beams; i = 0 along the heading, CCW."""
    return heading + 2.0 * jnp.pi * jnp.arange(n_beams) / n_beams


def cast_rays(
    origin: jax.Array,
    heading: jax.Array,
    centres: jax.Array,
    velocities: jax.Array,
    active: jax.Array,
    radius: float | jax.Array,
    n_beams: int,
    max_range: float | jax.Array,
) -> tuple[jax.Array, jax.Array]:
    """Cast ``n_beams`` beams from ``origin`` (2,) at discs of ``radius`` at ``centres`` (N, 2).

    A beam stops at the first active disc it meets (occlusion) and reports that disc's
    world-frame velocity; a beam that hits nothing within ``max_range`` reports ``max_range`` and
    zero velocity; an origin inside a disc gives range 0 on every beam. Walls are invisible.

    Returns ``ranges`` (n_beams,) in m and ``hit_velocities`` (n_beams, 2) in m/s.
    """
    angles = beam_angles(heading, n_beams)
    rel_x = centres[:, 0] - origin[0]
    rel_y = centres[:, 1] - origin[1]
    # Projection of each centre on each beam, (B, N); components kept apart to vectorise on CPU.
    along = jnp.cos(angles)[:, None] * rel_x[None, :] + jnp.sin(angles)[:, None] * rel_y[None, :]
    inside = rel_x**2 + rel_y**2 - radius**2  # (N,), <= 0 when the origin is inside
    disc = along**2 - inside[None, :]
    entry = along - jnp.sqrt(jnp.maximum(disc, 0.0))
    hit = active[None, :] & (disc >= 0.0) & (entry >= 0.0)
    inside_any = active & (inside <= 0.0)
    dist = jnp.where(hit, entry, jnp.inf)
    dist = jnp.where(inside_any[None, :], 0.0, dist)
    nearest = jnp.argmin(dist, axis=-1)  # (B,)
    best = jnp.take_along_axis(dist, nearest[:, None], axis=-1)[:, 0]
    seen = best <= max_range
    ranges = jnp.where(seen, best, max_range)
    hit_velocities = jnp.where(seen[:, None], velocities[nearest], 0.0)
    return ranges, hit_velocities


def clearance(
    point: jax.Array, centres: jax.Array, active: jax.Array, radius: float | jax.Array
) -> jax.Array:
    """Exact distance from ``point`` (2,) to the nearest active disc surface (negative inside).

    Returns ``inf`` when no disc is active.
    """
    dist = jnp.linalg.norm(centres - point, axis=-1) - radius
    return jnp.min(jnp.where(active, dist, jnp.inf))
