"""Ego kinematics, action sanitising and the social-force crowd (SPEC §1)."""

from __future__ import annotations

import functools
import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from raytold_jax.env import EnvParams, bicycle_step, crowd_step, sanitize_action, social_force
from raytold_jax.env.dynamics import reflect, wrap_angle

P = EnvParams()

# Jitted once each: eager dispatch compiles every primitive separately, which is slower here.
social_force = jax.jit(social_force)
crowd_step = jax.jit(crowd_step)
reflect = jax.jit(reflect)
sanitize_action = jax.jit(sanitize_action)


@functools.partial(jax.jit, static_argnums=2)
def _bicycle_scan(ego0: jax.Array, action: jax.Array, n: int) -> jax.Array:
    def body(ego, _):
        ego = bicycle_step(ego, action, P)
        return ego, ego

    return jax.lax.scan(body, ego0, None, length=n)[1]


def rollout_bicycle(ego0, action, n: int) -> np.ndarray:
    """(n + 1, 4) states of ``n`` bicycle steps under a constant, already clipped action."""
    traj = _bicycle_scan(jnp.asarray(ego0, jnp.float32), jnp.asarray(action, jnp.float32), n)
    return np.concatenate([np.asarray(ego0, np.float64)[None], np.asarray(traj, np.float64)])


def test_straight_line_advances_v_dt_per_step():
    n, v = 100, 2.0
    traj = rollout_bicycle([1.0, 0.0, 0.0, v], jnp.array([0.0, 0.0]), n)
    np.testing.assert_allclose(traj[:, 0], 1.0 + v * P.dt * np.arange(n + 1), rtol=1e-5)
    np.testing.assert_array_equal(traj[:, 1], 0.0)
    np.testing.assert_array_equal(traj[:, 2], 0.0)
    np.testing.assert_array_equal(traj[:, 3], np.float32(v))


def test_straight_line_along_any_heading():
    heading, v, n = 2.2, 1.5, 40
    traj = rollout_bicycle([0.0, 0.0, heading, v], jnp.array([0.0, 0.0]), n)
    s = v * P.dt * n
    np.testing.assert_allclose(traj[-1, :2], [s * np.cos(heading), s * np.sin(heading)], atol=1e-5)


@pytest.mark.parametrize("steer", [0.3, -0.6, math.pi / 4])
def test_constant_turn_closed_form(steer):
    """Euler steps at constant (v, delta): the heading grows by v/L tan(delta) dt per step and the
    positions are the vertices of a regular polygon, i.e. lie on one circle of radius
    v dt / (2 sin(omega dt / 2)) -> L / tan(delta) as dt -> 0."""
    v, n = 2.0, 120
    traj = rollout_bicycle([0.0, 0.0, 0.0, v], jnp.array([0.0, steer]), n)
    dtheta = v / P.wheelbase * math.tan(steer) * P.dt
    steps = np.asarray(wrap_angle(jnp.asarray(np.diff(traj[:, 2]))))
    np.testing.assert_allclose(steps, dtheta, atol=2e-6)
    radius = v * P.dt / (2.0 * math.sin(dtheta / 2.0))  # signed: negative for right turns
    centre = np.array([v * P.dt / 2.0, radius * math.cos(dtheta / 2.0)])
    dist = np.linalg.norm(traj[:, :2] - centre, axis=-1)
    np.testing.assert_allclose(dist, abs(radius), atol=1e-4)
    assert abs(radius) == pytest.approx(P.wheelbase / abs(math.tan(steer)), rel=0.01)
    np.testing.assert_array_equal(traj[:, 3], np.float32(v))


def test_speed_clips_at_v_max_and_v_min():
    up = rollout_bicycle([0.0, 0.0, 0.0, 0.0], jnp.array([P.accel_max, 0.0]), 30)
    np.testing.assert_allclose(up[1:11, 3], P.accel_max * P.dt * np.arange(1, 11), atol=1e-5)
    assert np.max(up[:, 3]) == pytest.approx(P.v_max)
    np.testing.assert_allclose(up[-5:, 3], P.v_max)
    down = rollout_bicycle([0.0, 0.0, 0.0, 2.0], jnp.array([-P.accel_max, 0.0]), 30)
    assert np.min(down[:, 3]) == pytest.approx(P.v_min)
    np.testing.assert_allclose(down[-5:, 3], P.v_min)
    assert P.v_min < 0  # reversing is allowed (SPEC §1)
    # A negative speed drives the car backwards.
    assert down[-1, 0] < down[np.argmin(np.abs(down[:, 3])), 0]


def test_position_uses_the_old_speed():
    ego = jnp.array([1.0, 0.0, 0.0, 0.0])
    a = jnp.array([3.0, 0.5])
    one = bicycle_step(ego, a, P)
    # From rest nothing moves or turns on the first step; only the speed changes.
    np.testing.assert_allclose(np.asarray(one), [1.0, 0.0, 0.0, 0.3], atol=1e-7)
    two = np.asarray(bicycle_step(one, a, P))
    assert two[0] == pytest.approx(1.0 + 0.3 * P.dt)
    # (abs 1e-6: wrapping to [-pi, pi) rounds the heading to float32 steps of ulp(pi).)
    assert two[2] == pytest.approx(0.3 / P.wheelbase * math.tan(0.5) * P.dt, abs=1e-6)
    assert two[3] == pytest.approx(0.6)


def test_heading_stays_wrapped():
    traj = rollout_bicycle([0.0, 0.0, 3.0, 3.0], jnp.array([0.0, P.steer_max]), 200)
    assert np.all((traj[1:, 2] >= -np.pi) & (traj[1:, 2] < np.pi))


def test_bicycle_broadcasts_over_batches():
    egos = jnp.zeros((5, 3, 4)).at[..., 3].set(1.0)
    out = bicycle_step(egos, jnp.zeros((5, 3, 2)), P)
    assert out.shape == (5, 3, 4)
    np.testing.assert_allclose(np.asarray(out[..., 0]), P.dt)


# -- sanitize_action ------------------------------------------------------------------------


@pytest.mark.parametrize(
    "bad", [[np.nan, 0.0], [0.0, np.nan], [np.nan, np.inf], [-np.inf, np.nan], [np.nan, np.nan]]
)
@pytest.mark.parametrize("speed", [2.0, 0.1, 0.0, -1.0])
def test_nan_action_brakes_with_zero_steer(bad, speed):
    ego = jnp.array([5.0, 0.0, 0.3, speed])
    clean, invalid = sanitize_action(jnp.array(bad, jnp.float32), ego, P)
    clean = np.asarray(clean)
    assert bool(invalid)
    assert clean[1] == 0.0
    assert abs(clean[0]) <= P.accel_max + 1e-6
    # Braking goes towards standstill and never past it.
    new_speed = speed + clean[0] * P.dt
    assert abs(new_speed) <= abs(speed) + 1e-6
    assert np.sign(new_speed) * np.sign(speed) >= 0 or abs(new_speed) < 1e-6
    if abs(speed) >= P.accel_max * P.dt:
        assert clean[0] == pytest.approx(-np.sign(speed) * P.accel_max)
    else:
        assert clean[0] == pytest.approx(-speed / P.dt, abs=1e-5)


@pytest.mark.parametrize(
    ("raw", "want"),
    [
        ([10.0, 2.0], [P.accel_max, P.steer_max]),
        ([-10.0, -2.0], [-P.accel_max, -P.steer_max]),
        ([1.5, -0.2], [1.5, -0.2]),
        ([3.0, math.pi / 4], [3.0, math.pi / 4]),
    ],
)
def test_finite_action_is_clipped_to_the_box(raw, want):
    clean, invalid = sanitize_action(jnp.array(raw), jnp.array([1.0, 0.0, 0.0, 1.0]), P)
    assert not bool(invalid)
    np.testing.assert_allclose(np.asarray(clean), want, rtol=1e-6)


@pytest.mark.parametrize(
    ("raw", "want"),
    [
        ([np.inf, 0.1], [P.accel_max, 0.1]),
        ([1.0, -np.inf], [1.0, -P.steer_max]),
        ([-np.inf, np.inf], [-P.accel_max, P.steer_max]),
    ],
)
def test_infinite_action_is_clipped_like_any_other(raw, want):
    """SPEC §1: the env clips what it is given; only a NaN, which has no clipped value, brakes."""
    clean, invalid = sanitize_action(jnp.array(raw, jnp.float32), jnp.array([1.0, 0, 0, 2.0]), P)
    assert not bool(invalid)
    np.testing.assert_allclose(np.asarray(clean), want, rtol=1e-6)


def test_list_action_is_accepted(params, arenas, jit_step, helpers):
    state = helpers.take(arenas[1], 0)
    from_list = jit_step(jax.random.PRNGKey(0), state, [1.0, 0.2], params)
    from_array = jit_step(jax.random.PRNGKey(0), state, jnp.array([1.0, 0.2]), params)
    np.testing.assert_array_equal(np.asarray(from_list[0]), np.asarray(from_array[0]))


def test_nan_actions_never_poison_the_state(params, arenas, jit_step, helpers):
    """A rollout of NaN actions from full speed brakes to rest, stays finite, flags every step."""
    state = helpers.take(arenas[1], 3)
    state = state.replace(ego=jnp.array([3.0, 0.0, 0.2, params.v_max]))
    speeds = []
    for t in range(20):
        _, state, reward, _, info = jit_step(
            jax.random.PRNGKey(t), state, jnp.array([jnp.nan, jnp.nan]), params
        )
        assert bool(info["invalid_action"])
        assert all(
            bool(jnp.all(jnp.isfinite(x)))
            for x in jax.tree.leaves(state)
            if jnp.issubdtype(x.dtype, jnp.floating)
        )
        assert bool(jnp.isfinite(reward))
        speeds.append(float(state.ego[3]))
    assert speeds[-1] == 0.0
    assert np.all(np.diff(speeds) <= 1e-6)
    assert float(state.ego[2]) == pytest.approx(0.2)  # zero steer: the heading never changed


# -- social force, reflection, crowd step -----------------------------------------------------


def _crowd(pos, vel=None, pref=None, wp=None, active=None):
    n = len(pos)
    pos = jnp.asarray(pos, jnp.float32)
    vel = jnp.zeros((n, 2)) if vel is None else jnp.asarray(vel, jnp.float32)
    pref = jnp.full((n,), 0.5) if pref is None else jnp.asarray(pref, jnp.float32)
    wp = pos if wp is None else jnp.asarray(wp, jnp.float32)
    active = jnp.ones((n,), bool) if active is None else jnp.asarray(active)
    return pos, vel, pref, wp, active


def test_goal_force_relaxes_towards_preferred_velocity():
    pos, vel, pref, wp, active = _crowd([[10.0, 0.0]], vel=[[0.0, 0.2]], wp=[[15.0, 0.0]])
    f = np.asarray(social_force(pos, vel, pref, wp, active, P))
    np.testing.assert_allclose(f[0], [0.5 / P.relaxation_time, -0.2 / P.relaxation_time], atol=1e-4)


def test_walls_push_inward():
    pos, vel, pref, wp, active = _crowd(
        [[0.5, 0.0], [19.5, 0.0], [10.0, -4.5], [10.0, 4.5]], pref=np.zeros(4)
    )
    f = np.asarray(social_force(pos, vel, pref, wp, active, P))
    assert f[0, 0] > 0 and f[1, 0] < 0 and f[2, 1] > 0 and f[3, 1] < 0
    np.testing.assert_allclose(f[0, 0], -f[1, 0], rtol=1e-5)
    # Exponential in the distance: one range further in is e times weaker.
    far, *_ = _crowd([[0.5 + P.wall_range, 0.0]])
    f_far = np.asarray(social_force(far, vel[:1], pref[:1], far, active[:1], P))
    assert f[0, 0] / f_far[0, 0] == pytest.approx(math.e, rel=1e-3)


def test_pair_repulsion_is_symmetric_and_ignores_inactive():
    pos, vel, pref, wp, active = _crowd([[10.0, 0.0], [10.9, 0.0], [10.0, 0.7]], pref=np.zeros(3))
    f = np.asarray(social_force(pos, vel, pref, wp, active.at[2].set(False), P))
    assert f[0, 0] < 0 < f[1, 0]  # pushed apart
    np.testing.assert_allclose(f[0], -f[1], atol=1e-6)  # Newton's third law
    np.testing.assert_allclose(f[:2, 1], 0.0, atol=1e-9)  # the inactive third disc exerts nothing
    gap = 0.9 - 2 * P.obstacle_radius
    want = P.repulsion_strength * math.exp(-gap / P.repulsion_range)
    assert f[1, 0] == pytest.approx(want, rel=1e-4)


def test_reflect_mirrors_and_points_velocity_inward():
    r = P.obstacle_radius
    pos = jnp.array([[r - 0.1, 0.0], [20.0 - r + 0.2, 0.0], [5.0, -5.0 + r - 0.05], [5, 1.0]])
    vel = jnp.array([[-1.0, 0.3], [1.0, 0.0], [0.2, -0.5], [0.1, 0.1]])
    p2, v2 = reflect(pos, vel, P)
    np.testing.assert_allclose(
        np.asarray(p2),
        [[r + 0.1, 0.0], [20.0 - r - 0.2, 0.0], [5.0, -5.0 + r + 0.05], [5, 1.0]],
        atol=1e-5,
    )
    np.testing.assert_allclose(np.asarray(v2), [[1.0, 0.3], [-1.0, 0.0], [0.2, 0.5], [0.1, 0.1]])


def test_crowd_step_inactive_slots_frozen_and_waypoints_redrawn():
    pos, vel, pref, wp, active = _crowd(
        [[5.0, 0.0], [12.0, 2.0], [8.0, -3.0]],
        vel=[[0.3, 0.0], [0.0, 0.0], [0.5, 0.5]],
        wp=[[5.1, 0.0], [2.0, 2.0], [0.0, 0.0]],
        active=[True, True, False],
    )
    new_pos, new_vel, new_wp = crowd_step(jax.random.PRNGKey(0), pos, vel, pref, wp, active, P)
    np.testing.assert_array_equal(np.asarray(new_pos[2]), [8.0, -3.0])
    np.testing.assert_array_equal(np.asarray(new_vel[2]), [0.0, 0.0])
    assert not np.allclose(np.asarray(new_wp[0]), [5.1, 0.0])  # reached: a fresh waypoint
    np.testing.assert_array_equal(np.asarray(new_wp[1]), [2.0, 2.0])  # far: kept
    assert np.linalg.norm(np.asarray(new_vel[:2]), axis=-1).max() <= 1.5 * 0.5 + 1e-6  # speed cap


N_ENVS, N_STEPS, CHUNK = 256, 3000, 1000


@pytest.fixture(scope="module")
def long_crowd(params, arenas):
    """256 arenas x 3000 crowd steps (the crowd ignores the ego, so the ego is left out)."""
    s = arenas[1]
    assert s.active.shape[0] == N_ENVS
    vstep = jax.vmap(crowd_step, in_axes=(0, 0, 0, 0, 0, 0, None))

    @jax.jit
    def chunk(carry, key):
        def body(c, k):
            pos, vel, wp, stats = c
            new_pos, new_vel, new_wp = vstep(
                jax.random.split(k, N_ENVS), pos, vel, s.obstacle_pref_speed, wp, s.active, params
            )
            r = params.obstacle_radius
            inside = (
                (new_pos[..., 0] >= params.x_min + r - 1e-5)
                & (new_pos[..., 0] <= params.x_max - r + 1e-5)
                & (new_pos[..., 1] >= params.y_min + r - 1e-5)
                & (new_pos[..., 1] <= params.y_max - r + 1e-5)
            )
            finite = jnp.isfinite(new_pos).all(-1) & jnp.isfinite(new_vel).all(-1)
            redrawn = jnp.any(new_wp != wp, axis=-1) & s.active
            stats = {
                "outside": stats["outside"] + jnp.sum(~inside & s.active),
                "nonfinite": stats["nonfinite"] + jnp.sum(~finite),
                "redrawn": stats["redrawn"] + jnp.sum(redrawn),
            }
            return (new_pos, new_vel, new_wp, stats), None

        return jax.lax.scan(body, carry, jax.random.split(key, CHUNK))[0]

    zero = jnp.int32(0)
    carry = (
        s.obstacle_pos,
        s.obstacle_vel,
        s.waypoints,
        {"outside": zero, "nonfinite": zero, "redrawn": zero},
    )
    for i in range(N_STEPS // CHUNK):
        carry = chunk(carry, jax.random.PRNGKey(1000 + i))
    return s, jax.block_until_ready(carry)


@pytest.mark.slow  # a 300 s soak of 256 full crowds: run time, not compile time
def test_long_crowd_run_stays_inside_finite_and_moving(long_crowd, params):
    # Its speed is measured by `make bench-env`, never asserted here (wall clocks vary).
    s, (pos, vel, wp, stats) = long_crowd
    assert int(stats["nonfinite"]) == 0
    assert int(stats["outside"]) == 0
    active = np.asarray(s.active)
    speed = np.linalg.norm(np.asarray(vel), axis=-1)[active]
    # Still a moving crowd after 300 s: the goal force keeps speeds near the preferred ones.
    pref = np.asarray(s.obstacle_pref_speed)[active]
    assert speed.mean() > 0.4 * pref.mean(), (speed.mean(), pref.mean())
    assert speed.max() <= params.speed_cap_factor * pref.max() + 1e-5
    # Waypoints get reached and redrawn, several times per obstacle over 300 s.
    assert int(stats["redrawn"]) > 2 * active.sum(), int(stats["redrawn"]) / active.sum()
    # Inactive slots never moved.
    np.testing.assert_array_equal(np.asarray(pos)[~active], np.asarray(s.obstacle_pos)[~active])
