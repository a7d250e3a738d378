"""Scenario generation and the first observation (SPEC §1)."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from raytold_jax.env import EnvParams, cast_rays, reset, split_observation

N_KEYS = 256


@pytest.fixture(scope="module")
def batch(arenas):
    """Observations and states of ``N_KEYS`` fresh episodes, as NumPy arrays."""
    obs, state = arenas
    assert obs.shape[0] == N_KEYS
    return np.asarray(obs), jax.tree.map(np.asarray, state)


def test_active_count_in_range_and_mask_is_a_prefix(batch, params):
    _, s = batch
    count = s.active.sum(axis=1)
    assert count.min() >= params.n_obstacles_min and count.max() <= params.n_obstacles_max
    # U{40..60}: with 256 draws both ends and nearly every value in between show up.
    assert count.min() == 40 and count.max() == 60
    assert len(np.unique(count)) == 21
    np.testing.assert_array_equal(s.active, np.arange(params.n_slots)[None] < count[:, None])
    assert s.active.shape == (N_KEYS, 60)  # fixed shape whatever the count


def test_active_obstacles_do_not_overlap(batch, params):
    _, s = batch
    d = np.linalg.norm(s.obstacle_pos[:, :, None] - s.obstacle_pos[:, None, :], axis=-1)
    pair = s.active[:, :, None] & s.active[:, None, :] & ~np.eye(params.n_slots, dtype=bool)
    min_gap = np.min(np.where(pair, d, np.inf)) - 2 * params.obstacle_radius
    assert min_gap >= params.spawn_gap - 1e-5, min_gap


def test_start_is_clear(batch, params):
    _, s = batch
    start = np.array([params.start_x, params.start_y])
    surface = np.linalg.norm(s.obstacle_pos - start, axis=-1) - params.obstacle_radius
    assert np.min(np.where(s.active, surface, np.inf)) >= params.start_clearance - 1e-5


def test_everything_starts_inside_the_arena(batch, params):
    _, s = batch
    r = params.obstacle_radius
    for xy in (s.obstacle_pos, s.waypoints):
        assert np.all((xy[..., 0] >= params.x_min + r) & (xy[..., 0] <= params.x_max - r))
        assert np.all((xy[..., 1] >= params.y_min + r) & (xy[..., 1] <= params.y_max - r))


def test_speeds_and_ego_start(batch, params):
    _, s = batch
    assert np.all(s.obstacle_pref_speed >= params.pref_speed_min - 1e-6)
    assert np.all(s.obstacle_pref_speed <= params.pref_speed_max + 1e-6)
    speed = np.linalg.norm(s.obstacle_vel, axis=-1)
    assert np.all(speed <= s.obstacle_pref_speed + 1e-5)
    np.testing.assert_array_equal(s.obstacle_vel[~s.active], 0.0)
    # They start moving (speed U(0, 1) x preferred), in all directions.
    assert speed[s.active].mean() > 0.3 * s.obstacle_pref_speed[s.active].mean()
    heading = np.arctan2(s.obstacle_vel[..., 1], s.obstacle_vel[..., 0])[s.active]
    assert np.histogram(heading, bins=8, range=(-np.pi, np.pi))[0].min() > 0.08 * heading.size
    np.testing.assert_array_equal(
        s.ego, np.tile([params.start_x, params.start_y, 0, 0], (N_KEYS, 1))
    )
    np.testing.assert_array_equal(s.step_count, 0)


def test_positions_are_spread_over_the_arena(batch, params):
    _, s = batch
    xy = s.obstacle_pos[s.active]
    hist = np.histogram2d(xy[:, 0], xy[:, 1], bins=(4, 2), range=((0, 20), (-5, 5)))[0]
    assert hist.min() > 0.5 * hist.mean()


def test_observation_shape_and_layout(batch, params):
    obs, s = batch
    assert obs.shape == (N_KEYS, 186) and obs.dtype == np.float32
    assert np.all(np.isfinite(obs))
    np.testing.assert_array_equal(obs[:, 0:4], s.ego)
    np.testing.assert_array_equal(
        obs[:, 4:6], np.array([params.goal_x, params.goal_y]) - s.ego[:, :2]
    )
    i = 5  # any one episode: the rest of the vector is its scan, beams in order
    ranges, vel = cast_rays(
        jnp.asarray(s.ego[i, :2]),
        jnp.asarray(s.ego[i, 2]),
        jnp.asarray(s.obstacle_pos[i]),
        jnp.asarray(s.obstacle_vel[i]),
        jnp.asarray(s.active[i]),
        params.obstacle_radius,
        params.n_beams,
        params.lidar_range,
    )
    np.testing.assert_allclose(obs[i, 6:66], np.asarray(ranges), atol=1e-4)  # jit vs eager
    # Velocities interleaved: vx0, vy0, vx1, vy1, ...
    np.testing.assert_allclose(obs[i, 66::2], np.asarray(vel[:, 0]), atol=1e-6)
    np.testing.assert_allclose(obs[i, 67::2], np.asarray(vel[:, 1]), atol=1e-6)
    parts = split_observation(jnp.asarray(obs), params.n_beams)
    assert parts["hit_velocities"].shape == (N_KEYS, 60, 2)
    np.testing.assert_array_equal(np.asarray(parts["ranges"]), obs[:, 6:66])
    np.testing.assert_array_equal(np.asarray(parts["ego"]), s.ego)
    # Ranges are within [0, R_max]; beams that see nothing report zero velocity.
    r = obs[:, 6:66]
    assert np.all((r > 0.0) & (r <= params.lidar_range))
    v = obs[:, 66:].reshape(N_KEYS, 60, 2)
    np.testing.assert_array_equal(v[r == params.lidar_range], 0.0)
    assert np.any(r < params.lidar_range, axis=1).all()  # 40+ obstacles: always something seen


def test_tiny_config_resets():
    """Small slot counts and an empty arena work too (shapes follow the static fields)."""
    p = EnvParams(n_slots=4, n_obstacles_min=0, n_obstacles_max=4, n_beams=8)
    keys = jax.random.split(jax.random.PRNGKey(0), 32)
    obs, s = jax.jit(jax.vmap(reset, in_axes=(0, None)))(keys, p)
    assert obs.shape == (32, 6 + 3 * 8) and s.obstacle_pos.shape == (32, 4, 2)
    count = np.asarray(s.active.sum(1))
    assert count.min() == 0 and count.max() == 4
    empty = count == 0
    np.testing.assert_array_equal(np.asarray(obs)[empty, 6:14], p.lidar_range)
