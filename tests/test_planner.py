"""MPPI baseline behaviour (issue 3): determinism, the goal, obstacles, safety of bad input."""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from raytold_jax.env import EnvParams, EnvState, observe, step
from raytold_jax.planner import (
    PlannerConfig,
    hypotheses_from_observation,
    init_plan_state,
    make_plan,
    mppi_weights,
    rollout,
)
from raytold_jax.planner import observe as plan_observe
from raytold_jax.planner.mppi import physics_scores

CFG = PlannerConfig()
PARAMS = EnvParams()


@pytest.fixture(scope="module")
def plan():
    return jax.jit(make_plan(CFG, PARAMS))


def hand_made_state(
    obstacles, velocities=None, ego=(1.0, 0.0, 0.0, 0.0), params=PARAMS
) -> EnvState:
    """A state with the given obstacles active (the rest parked inactive), no crowd motion
    beyond their constant velocities when ``params`` has zero social forces."""
    n = params.n_slots
    pos = np.zeros((n, 2), np.float32)
    pos[:, 0] = np.linspace(2, 18, n)
    pos[:, 1] = 4.5
    vel = np.zeros((n, 2), np.float32)
    active = np.zeros(n, bool)
    k = len(obstacles)
    pos[:k] = np.reshape(obstacles, (k, 2))
    if velocities is not None:
        vel[:k] = velocities
    active[:k] = True
    return EnvState(
        ego=jnp.asarray(ego, jnp.float32),
        obstacle_pos=jnp.asarray(pos),
        obstacle_vel=jnp.asarray(vel),
        obstacle_pref_speed=jnp.asarray(np.linalg.norm(vel, axis=-1)),
        waypoints=jnp.asarray(pos + 100.0 * vel),
        active=jnp.asarray(active),
        step_count=jnp.int32(0),
        heading_turns=jnp.int32(0),
    )


# Obstacles that keep their velocity: no goal, wall or mutual forces, no random force.
INERT = EnvParams(
    n_obstacles_min=0,
    relaxation_time=1e6,
    wall_strength=0.0,
    repulsion_strength=0.0,
    random_force_std=0.0,
)


@pytest.fixture(scope="module")
def run_episode(plan, jit_run_bound):
    """``run_episode(state, params)``: 300 closed-loop steps of ``plan`` and ``step``; returns
    (ego trajectory (T, 4), success, collision). One compiled program for every state and every
    ``EnvParams`` with the same static fields, optimised since it runs 300 plans."""
    closed_loop = jit_run_bound(functools.partial(_closed_loop, plan))

    def run(state: EnvState, params: EnvParams):
        plan_state = init_plan_state(observe(state, params), CFG)
        ego, success, collision = closed_loop(state, plan_state, params)
        return np.asarray(ego), bool(success.any()), bool(collision.any())

    return run


def _closed_loop(plan, state: EnvState, plan_state, params: EnvParams, steps: int = 300):
    def body(carry, t):
        env_state, plan_state, done = carry
        action, plan_state = plan(None, plan_state, jax.random.PRNGKey(t))
        obs, new_state, _, finished, info = step(
            jax.random.PRNGKey(1000 + t), env_state, action, params
        )
        plan_state = plan_observe(plan_state, obs)
        env_state = jax.tree.map(lambda n, o: jnp.where(done, o, n), new_state, env_state)
        out = (env_state.ego, info["success"] & ~done, info["collision"] & ~done, done)
        return (env_state, plan_state, done | finished), out

    init = (state, plan_state, jnp.bool_(False))
    _, (ego, success, collision, _) = jax.lax.scan(body, init, jnp.arange(steps))
    return ego, success, collision


def test_same_key_same_action(plan):
    state = hand_made_state([[5.0, 0.0], [6.0, 1.5]])
    plan_state = init_plan_state(observe(state, PARAMS), CFG)
    a1, s1 = plan(None, plan_state, jax.random.PRNGKey(7))
    a2, s2 = plan(None, plan_state, jax.random.PRNGKey(7))
    a3, _ = plan(None, plan_state, jax.random.PRNGKey(8))
    np.testing.assert_array_equal(a1, a2)
    np.testing.assert_array_equal(s1.mean, s2.mean)
    assert not np.array_equal(a1, a3)


def test_empty_arena_reaches_goal(run_episode):
    state = hand_made_state([])
    ego, success, collision = run_episode(state, INERT)
    assert success and not collision
    assert ego[:, 0].max() > 18.0


def test_static_obstacle_dead_ahead_is_passed(run_episode):
    state = hand_made_state([[6.0, 0.0]])
    ego, success, collision = run_episode(state, INERT)
    assert not collision
    assert success
    # It went around: near x = 6 the ego was clear of the obstacle's disc.
    near = np.abs(ego[:, 0] - 6.0) < 0.5
    assert np.all(np.abs(ego[near, 1]) > 0.4)


def test_wall_moving_toward_ego_makes_it_brake_or_turn(plan):
    ys = np.linspace(-4.8, 4.8, 13)  # 0.8 m apart: closed from wall to wall
    wall = np.stack([np.full_like(ys, 4.0), ys], axis=-1)
    velocities = np.tile([[-1.0, 0.0]], (13, 1))
    state = hand_made_state(wall, velocities=velocities, ego=(1.0, 0.0, 0.0, 2.5))
    plan_state = init_plan_state(observe(state, INERT), CFG)
    action, _ = plan(None, plan_state, jax.random.PRNGKey(0))
    assert action[0] < -1.0 or abs(action[1]) > 0.3


def test_weights_finite_for_huge_returns():
    returns = jnp.array([1e4, -1e4, 9.9e3, 5e3, -3e4])
    w = mppi_weights(returns, 1.0)
    assert np.all(np.isfinite(w))
    np.testing.assert_allclose(float(w.sum()), 1.0, rtol=1e-6)
    assert int(jnp.argmax(w)) == 0
    w_small = mppi_weights(jnp.array([-2e4, -2e4]), 1.0)
    np.testing.assert_allclose(w_small, [0.5, 0.5])


def test_nan_observation_gives_safe_action_and_keeps_mean(plan):
    state = hand_made_state([[5.0, 0.0]], ego=(3.0, 0.0, 0.0, 2.0))
    obs = observe(state, PARAMS)
    plan_state = init_plan_state(obs, CFG)
    _, warm = plan(None, plan_state, jax.random.PRNGKey(0))
    for bad in (jnp.nan, jnp.inf):
        poisoned = plan_observe(warm, obs.at[10].set(bad))
        action, after = plan(None, poisoned, jax.random.PRNGKey(1))
        assert np.all(np.isfinite(action))
        assert action[0] < 0 and action[1] == 0.0  # brake, no steer
        np.testing.assert_array_equal(after.mean, warm.mean)
    all_nan = plan_observe(warm, jnp.full_like(obs, jnp.nan))
    action, after = plan(None, all_nan, jax.random.PRNGKey(2))
    assert np.all(np.isfinite(action)) and action[1] == 0.0
    assert np.all(np.isfinite(after.mean))


def test_vmap_over_state_and_key(plan):
    states = [hand_made_state([[5.0, y]]) for y in (-1.0, 0.0, 1.0)]
    obs = jnp.stack([observe(s, PARAMS) for s in states])
    plan_states = init_plan_state(obs, CFG)
    keys = jax.random.split(jax.random.PRNGKey(0), 3)
    actions, new_states = jax.jit(jax.vmap(make_plan(CFG, PARAMS), in_axes=(None, 0, 0)))(
        None, plan_states, keys
    )
    assert actions.shape == (3, 2) and new_states.mean.shape == (3, CFG.horizon, 2)
    single, _ = plan(None, jax.tree.map(lambda x: x[1], plan_states), keys[1])
    np.testing.assert_allclose(actions[1], single, rtol=1e-5, atol=1e-5)


def test_hypotheses_sit_behind_the_hit():
    state = hand_made_state([[5.0, 0.0]])
    hyp = hypotheses_from_observation(observe(state, PARAMS), PARAMS)
    assert bool(hyp.valid[0]) and int(hyp.valid.sum()) >= 1
    np.testing.assert_allclose(hyp.centres[0], [5.0, 0.0], atol=1e-5)  # beam 0 hits dead centre


def test_collisions_are_absorbing():
    state = hand_made_state([[4.0, 0.0]], ego=(1.0, 0.0, 0.0, 3.0))
    obs = observe(state, PARAMS)
    hyp = hypotheses_from_observation(obs, PARAMS)
    straight = jnp.zeros((1, CFG.horizon, 2))
    detour = jnp.zeros((1, CFG.horizon, 2)).at[:, :, 0].set(-3.0)  # brake before it
    ret, final, failed, failure_reward = rollout(
        obs[:4], jnp.array([19.0, 0.0]), hyp, jnp.concatenate([straight, detour]), CFG, PARAMS
    )
    assert bool(failed[0]) and not bool(failed[1])
    assert final[0, 0] <= 4.0 + 1e-4  # stopped at the collision (unobstructed: x = 9.9)
    assert float(ret[0]) < float(ret[1])


def test_crash_inside_goal_region_scores_below_stopping_there():
    # An obstacle sits inside the goal disc: driving on into it must score below stopping in the
    # disc before it, horizon tail included (the crash step used to keep its +300 goal term).
    state = hand_made_state([[19.5, 0.0]], ego=(17.8, 0.0, 0.0, 1.0))
    obs = observe(state, PARAMS)
    hyp = hypotheses_from_observation(obs, PARAMS)
    goal = jnp.array([19.0, 0.0])
    on = jnp.zeros((1, CFG.horizon, 2))  # 1 m/s on: in the disc after 0.5 s, crashes at 1.4 s
    stop = on.at[:, 8:12, 0].set(-2.5)  # on for 0.8 s, then stop in the disc, short of it
    actions = jnp.concatenate([on, stop])
    scores, parts = physics_scores(None, obs[:4], goal, hyp, actions, CFG, PARAMS, None)
    final = parts["final"]
    assert bool(parts["failed"][0]) and not bool(parts["failed"][1])
    for k in (0, 1):  # both end inside the goal disc
        assert float(jnp.linalg.norm(final[k, :2] - goal)) < PARAMS.goal_radius
    assert float(scores[0]) < float(scores[1])


def test_plan_refuses_states_it_was_not_built_for():
    tiny = PlannerConfig(num_samples=8, horizon=4, iterations=1)
    plan = make_plan(tiny, PARAMS)
    key = jax.random.PRNGKey(0)
    obs = jnp.zeros(PARAMS.obs_size)
    cases = (
        (init_plan_state(jnp.zeros(PARAMS.obs_size + 4), tiny), "has 190 floats"),
        (init_plan_state(jnp.zeros((3, PARAMS.obs_size)), tiny), "vmap the planner"),
        (init_plan_state(obs, PlannerConfig(horizon=7)), "horizon is 4"),
    )
    for state, message in cases:
        with pytest.raises(ValueError, match=message):
            jax.eval_shape(plan, None, state, key)
    with pytest.raises(TypeError, match="env_params must be an EnvParams"):
        make_plan(tiny, PlannerConfig())
    with pytest.raises(ValueError, match="needs the TOLD model's parameters"):
        jax.eval_shape(
            make_plan(PlannerConfig(method="raytold", alpha=0.5, num_samples=8, horizon=4)),
            None,
            init_plan_state(obs, PlannerConfig(horizon=4)),
            key,
        )


def test_config_validation_names_the_field():
    for kwargs, field in (
        ({"num_samples": 0}, "num_samples"),
        ({"horizon": -1}, "horizon"),
        ({"temperature": 0.0}, "temperature"),
        ({"gamma": 1.5}, "gamma"),
        ({"method": "cem"}, "method"),
        ({"alpha": 0.2}, "alpha"),
        ({"method": "raytold", "alpha": 1.5}, "alpha"),
        ({"noise_std": (1.0, -1.0)}, "noise_std"),
        ({"value_heads": "max"}, "value_heads"),
        ({"value_heads": "min"}, r"PlannerConfig\.value_heads: RAY-TOLD"),  # RAY-TOLD only
        ({"method": "raytold", "value_scale": 0.0}, "value_scale"),
        ({"method": "raytold", "value_scale": float("inf")}, "value_scale"),
        ({"value_scale": 2.0}, r"PlannerConfig\.value_scale: RAY-TOLD"),  # RAY-TOLD only
        ({"method": "raytold", "value_scale": True}, "value_scale"),
        # Settings of the value that use_terminal_value=False would silently drop.
        (
            {"method": "raytold", "value_scale": 2.0, "use_terminal_value": False},
            r"PlannerConfig\.value_scale: shapes",
        ),
        (
            {"method": "raytold", "value_heads": "min", "use_terminal_value": False},
            r"PlannerConfig\.value_heads: shapes",
        ),
        ({"method": "latent", "use_terminal_value": False}, "use_terminal_value"),
        ({"method": "raytold", "use_terminal_value": "false"}, "use_terminal_value"),
        ({"policy_anchor": 1}, "policy_anchor"),
        ({"method": "raytold", "alpha": True}, "alpha"),
        ({"method": "raytold", "alpha": "0.1"}, "alpha"),
        ({"gamma": "0.9"}, "gamma"),
        ({"temperature": None}, "temperature"),
        ({"noise_std": 1.0}, "noise_std"),
        ({"noise_std": (1.0, "0.4")}, "noise_std"),
        ({"inflation_rate": float("nan")}, "inflation_rate"),
    ):
        with pytest.raises(ValueError, match=field):
            PlannerConfig(**kwargs)
    # Any real number is a scale, numpy scalars included.
    assert PlannerConfig(method="raytold", value_scale=np.float32(1.5)).value_scale == 1.5


def test_planner_config_defaults_are_the_papers():
    """SPEC §2: the MPPI baseline is K = 256, H = 30, M = 3, lambda = 1.0, gamma = 0.99."""
    cfg = PlannerConfig()
    assert (cfg.num_samples, cfg.horizon, cfg.iterations) == (256, 30, 3)
    assert cfg.temperature == 1.0 and cfg.gamma == 0.99


def test_weights_are_the_softmax_of_returns_over_the_temperature():
    """SPEC §2: MPPI's weights are softmax(R / lambda)."""
    w = mppi_weights(jnp.array([0.0, -2.0]), 2.0)
    # R / lambda = (0, -1): weights 1 / (1 + e^-1) and e^-1 / (1 + e^-1).
    e = np.exp(-1.0)
    np.testing.assert_allclose(w, [1.0 / (1.0 + e), e / (1.0 + e)], rtol=1e-6)


def test_warm_start_is_last_plan_shifted_one_step_before_sampling():
    """SPEC §2: the mean is warm-started by a one-step shift (at the start of the call, the
    last action repeated), so a noise-free plan acts on the second row of the last mean."""
    cfg = PlannerConfig(
        num_samples=8, horizon=5, iterations=1, noise_std=(0.0, 0.0), anchor_samples=False
    )
    last = np.array([[-1.0, 0.1], [-0.5, 0.2], [0.0, 0.3], [0.5, 0.4], [1.0, 0.5]], np.float32)
    state = init_plan_state(observe(hand_made_state([]), PARAMS), cfg)
    state = state.replace(mean=jnp.asarray(last))
    action, after = jax.jit(make_plan(cfg, PARAMS))(None, state, jax.random.PRNGKey(0))
    # Every sample is the shifted mean itself: the weighted mean is that sequence again.
    shifted = np.concatenate([last[1:], last[-1:]])
    np.testing.assert_allclose(after.mean, shifted, rtol=1e-6, atol=1e-7)
    np.testing.assert_allclose(action, [-0.5, 0.2], rtol=1e-6)


def test_lidar_hypotheses_follow_the_heading():
    """SPEC §2: a lidar hypothesis sits at p + (range + 0.4) along its beam, beam 0 along the
    heading, with the beam's hit velocity."""
    state = hand_made_state([[10.0, 3.0]], velocities=[[0.5, -0.2]], ego=(10.0, 0.0, np.pi / 2, 0))
    hyp = hypotheses_from_observation(observe(state, PARAMS), PARAMS)
    # Heading +y: beam 0 meets the disc 3 - 0.4 = 2.6 m out; centre (10, 0) + 3.0 * (0, 1).
    assert bool(hyp.valid[0])
    np.testing.assert_allclose(hyp.centres[0], [10.0, 3.0], atol=1e-5)
    np.testing.assert_allclose(hyp.velocities[0], [0.5, -0.2], atol=1e-7)


def test_rollout_return_is_the_discounted_sum_of_the_envs_rewards():
    """SPEC §2: the running reward is the env's reward on predicted states, summed with
    gamma^tau from tau = 0; without obstacles d_obs is the LiDAR's maximum range."""
    obs = observe(hand_made_state([], ego=(1.0, 0.0, 0.0, 2.0)), PARAMS)
    hyp = hypotheses_from_observation(obs, PARAMS)
    assert not bool(hyp.valid.any())
    cfg = PlannerConfig(horizon=3)
    ret, final, failed, _ = rollout(
        obs[:4], jnp.array([19.0, 0.0]), hyp, jnp.zeros((1, 3, 2)), cfg, PARAMS
    )
    # At 2 m/s the ego reaches x = 1.2, 1.4, 1.6. Each step: -d_goal (17.8, 17.6, 17.4),
    # no collision, side -15 exp(-4 * 10) (~6e-17), speed 0.5 * 2 (d_goal >= 2),
    # progress 5 * 1 * 2, no goal bonus.
    side = -15.0 * np.exp(-40.0)
    rewards = np.array([-17.8, -17.6, -17.4]) + side + 1.0 + 10.0  # -6.8, -6.6, -6.4
    expected = rewards[0] + 0.99 * rewards[1] + 0.99**2 * rewards[2]
    assert expected == pytest.approx(-19.60664)
    np.testing.assert_allclose(ret, [expected], rtol=1e-6)
    np.testing.assert_allclose(final, [[1.6, 0.0, 0.0, 2.0]], atol=1e-6)
    assert not bool(failed[0])
