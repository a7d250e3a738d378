"""RAY-TOLD planning (issue 5): the policy mixture, the terminal value and its observation."""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from raytold_jax import told
from raytold_jax.env import EnvParams, observe, reset, split_observation
from raytold_jax.planner import (
    Hypotheses,
    PlannerConfig,
    hypotheses_from_observation,
    init_plan_state,
    make_plan,
    terminal_observations,
)
from raytold_jax.planner.latent import policy_sequence
from raytold_jax.planner.mppi import optimise, physics_scores
from raytold_jax.told import TOLDConfig, init_params
from raytold_jax.told.normalize import normalize_observation
from raytold_jax.train.config import preset

PARAMS = EnvParams()
MODEL_CFG = preset("smoke").told  # the model of the `smoke_model_params` fixture (conftest.py)
SMALL = dict(num_samples=64, horizon=10, iterations=2)


@pytest.fixture(scope="module")
def scene():
    obs, state = jax.jit(reset)(jax.random.PRNGKey(11), PARAMS)
    return obs, state


def test_zero_value_alpha_zero_gives_the_baseline_action(scene, smoke_model_params, helpers):
    obs, _ = scene
    zero = jax.tree.map(np.zeros_like, smoke_model_params)  # numpy: no program to compile
    baseline = make_plan(PlannerConfig(**SMALL), PARAMS)
    value_only = make_plan(PlannerConfig(method="raytold", alpha=0.0, **SMALL), PARAMS, MODEL_CFG)
    state = init_plan_state(obs, PlannerConfig(**SMALL))
    for seed in range(3):
        key = jax.random.PRNGKey(seed)
        a_base, s_base = jax.jit(baseline)(None, state, key)
        a_value, s_value = jax.jit(value_only)(zero, state, key)
        np.testing.assert_allclose(a_value, a_base, rtol=1e-6, atol=1e-6)
        np.testing.assert_allclose(s_value.mean, s_base.mean, rtol=1e-6, atol=1e-6)

    # A non-zero value function changes the choice (TD-MPC2 zero-initialises the value heads'
    # last layer, so perturb every weight to get one).
    noisy = helpers.perturbed(smoke_model_params, scale=0.3, seed=5)
    a_random, _ = jax.jit(value_only)(noisy, state, jax.random.PRNGKey(0))
    a_base = jax.jit(baseline)(None, state, jax.random.PRNGKey(0))[0]
    assert not np.allclose(a_random, a_base)
    # Without the terminal value (the ablation) the same model is the baseline again.
    no_value = PlannerConfig(method="raytold", alpha=0.0, use_terminal_value=False, **SMALL)
    a_ablation, _ = jax.jit(make_plan(no_value, PARAMS, MODEL_CFG))(
        noisy, state, jax.random.PRNGKey(0)
    )
    np.testing.assert_allclose(a_ablation, a_base, rtol=1e-6, atol=1e-6)
    # With the policy samples in play, the ablation is RAY-TOLD with a zero value: the same
    # samples around u^pi, scored without the value (the Q heads alone zeroed, so u^pi is the
    # noisy model's), and unlike the baseline.
    zero_q = {**noisy, "q": jax.tree.map(np.zeros_like, noisy["q"])}
    seeded_cfg = PlannerConfig(method="raytold", alpha=0.25, use_terminal_value=False, **SMALL)
    key0 = jax.random.PRNGKey(0)
    a_seeded, _ = jax.jit(make_plan(seeded_cfg, PARAMS, MODEL_CFG))(noisy, state, key0)
    raytold_cfg = seeded_cfg.replace(use_terminal_value=True)
    a_zero_q, _ = jax.jit(make_plan(raytold_cfg, PARAMS, MODEL_CFG))(zero_q, state, key0)
    np.testing.assert_allclose(a_seeded, a_zero_q, rtol=1e-6, atol=1e-6)
    assert not np.allclose(a_seeded, a_base)
    # The pessimistic reduction of the Q heads reaches the plan.
    pessimistic = PlannerConfig(method="raytold", alpha=0.0, value_heads="min", **SMALL)
    a_min, _ = jax.jit(make_plan(pessimistic, PARAMS, MODEL_CFG))(
        noisy, state, jax.random.PRNGKey(0)
    )
    assert not np.allclose(a_min, a_random)
    # So does a rescaled value.
    rescaled = PlannerConfig(method="raytold", alpha=0.0, value_scale=3.0, **SMALL)
    a_scaled, _ = jax.jit(make_plan(rescaled, PARAMS, MODEL_CFG))(
        noisy, state, jax.random.PRNGKey(0)
    )
    assert not np.allclose(a_scaled, a_random)


@pytest.mark.parametrize("alpha", [0.1, 0.2, 0.5])
def test_floor_alpha_k_samples_are_centred_on_u_pi(alpha):
    cfg = PlannerConfig(
        method="raytold", alpha=alpha, noise_std=(0.0, 0.0), anchor_samples=False, **SMALL
    )
    mean = jnp.full((cfg.horizon, 2), 0.5)
    u_pi = jnp.full((cfg.horizon, 2), -0.7)
    bounds = jnp.array([3.0, 0.785])
    # Uniform weights over noise-free samples: new mean = (n u_pi + (K - n) mean) / K exactly.
    n = int(np.floor(alpha * cfg.num_samples))
    assert cfg.num_policy_samples == n
    result = optimise(
        mean,
        u_pi,
        jnp.zeros((0, cfg.horizon, 2)),
        lambda a: jnp.zeros(a.shape[0]),
        jax.random.PRNGKey(0),
        cfg.replace(iterations=1),
        bounds,
    )
    expected = (n * -0.7 + (cfg.num_samples - n) * 0.5) / cfg.num_samples
    np.testing.assert_allclose(result, expected, rtol=1e-5)


def test_noisy_policy_samples_scatter_around_u_pi():
    cfg = PlannerConfig(
        method="raytold",
        alpha=0.25,
        anchor_samples=False,
        iterations=1,
        num_samples=512,
        horizon=10,
        noise_correlation=0.0,
    )
    mean = jnp.full((cfg.horizon, 2), 1.0)
    u_pi = jnp.full((cfg.horizon, 2), -1.0).at[:, 1].set(-0.2)
    bounds = jnp.array([3.0, 0.785])
    n = cfg.num_policy_samples
    # Weight only the policy group: the new mean is the average of its samples.
    picks = jnp.arange(cfg.num_samples) < n
    result = optimise(
        mean,
        u_pi,
        jnp.zeros((0, cfg.horizon, 2)),
        lambda a: jnp.where(picks, 0.0, -1e9),
        jax.random.PRNGKey(3),
        cfg,
        bounds,
    )
    # Mean of n clipped Gaussians around u_pi: within a few standard errors of u_pi.
    np.testing.assert_allclose(result[:, 0], -1.0, atol=4 * 1.5 / np.sqrt(n) + 0.05)
    np.testing.assert_allclose(result[:, 1], -0.2, atol=4 * 0.4 / np.sqrt(n) + 0.05)


def test_terminal_observation_has_the_training_layout(scene):
    obs, state = scene
    still = state.replace(obstacle_vel=jnp.zeros_like(state.obstacle_vel))
    obs = observe(still, PARAMS)
    cfg = PlannerConfig(**SMALL)
    hyp = hypotheses_from_observation(obs, PARAMS)
    goal = obs[:2] + obs[4:6]
    terminal = terminal_observations(obs[None, :4], goal, hyp, cfg, PARAMS)[0]
    assert terminal.shape == obs.shape == (PARAMS.obs_size,)
    got, want = split_observation(terminal, PARAMS.n_beams), split_observation(obs, PARAMS.n_beams)
    np.testing.assert_allclose(got["ego"], want["ego"])
    np.testing.assert_allclose(got["goal_delta"], want["goal_delta"], atol=1e-6)
    # Re-scanning the hypotheses from the same pose sees every obstacle the beam saw, at most a
    # little nearer (a neighbour's hypothesis can cross the beam), never farther.
    seen = want["ranges"] < PARAMS.lidar_range
    assert np.all(got["ranges"][seen] <= want["ranges"][seen] + 1e-4)
    assert np.median(np.abs(got["ranges"][seen] - want["ranges"][seen])) < 0.05
    assert np.mean(got["ranges"][~seen] == PARAMS.lidar_range) > 0.5
    features = normalize_observation(terminal, MODEL_CFG)
    reference = normalize_observation(obs, MODEL_CFG)
    assert features.shape == reference.shape and np.all(np.isfinite(features))
    np.testing.assert_allclose(features[:8], reference[:8], atol=1e-6)


def test_raytold_plan_is_finite_on_nan_observations(scene, smoke_model_params):
    obs, _ = scene
    cfg = PlannerConfig(method="raytold", alpha=0.1, **SMALL)
    plan = jax.jit(make_plan(cfg, PARAMS, MODEL_CFG))
    state = init_plan_state(obs, cfg)
    action, warm = plan(smoke_model_params, state, jax.random.PRNGKey(0))
    assert np.all(np.isfinite(action))
    bad = warm.replace(obs=obs.at[20].set(jnp.nan))
    action, after = plan(smoke_model_params, bad, jax.random.PRNGKey(1))
    assert np.all(np.isfinite(action)) and action[1] == 0.0
    np.testing.assert_array_equal(after.mean, warm.mean)


@pytest.mark.parametrize("method", ["policy", "latent"])
def test_model_only_methods_run_and_vmap(scene, smoke_model_params, method):
    obs, _ = scene
    cfg = PlannerConfig(method=method, alpha=0.1 if method == "latent" else 0.0, **SMALL)
    plan = make_plan(cfg, PARAMS, MODEL_CFG)
    states = init_plan_state(jnp.stack([obs, obs]), cfg)
    keys = jax.random.split(jax.random.PRNGKey(0), 2)
    actions, new = jax.jit(jax.vmap(plan, in_axes=(None, 0, 0)))(smoke_model_params, states, keys)
    assert actions.shape == (2, 2) and np.all(np.isfinite(actions))
    assert np.all(np.abs(actions) <= np.array([PARAMS.accel_max, PARAMS.steer_max]) + 1e-6)


def test_raytold_refuses_parameters_that_do_not_fit_its_model_config(smoke_model_params):
    # Given the paper preset's config, the small test model is refused with a message that
    # names the mismatched layer, before any Dense layer fails.
    plan = make_plan(PlannerConfig(method="raytold", alpha=0.1, **SMALL), PARAMS, TOLDConfig())
    state = init_plan_state(jnp.zeros(186), PlannerConfig(**SMALL))
    with pytest.raises(ValueError, match=r"TOLD parameter .* has shape .*load_params"):
        jax.eval_shape(plan, smoke_model_params, state, jax.random.PRNGKey(0))
    with pytest.raises(TypeError, match="TOLDConfig"):
        make_plan(PlannerConfig(method="raytold", alpha=0.1), PARAMS, {"latent_dim": 128})


def test_policy_anchor_scores_u_pi_itself():
    cfg = PlannerConfig(method="raytold", alpha=0.25, anchor_samples=False, **SMALL).replace(
        iterations=1
    )
    mean = jnp.full((cfg.horizon, 2), 1.0)
    u_pi = jnp.full((cfg.horizon, 2), -1.0).at[:, 1].set(-0.2)
    bounds = jnp.array([3.0, 0.785])

    def closest_to_u_pi(actions):  # all the weight on the sample nearest u_pi
        return -1e6 * jnp.sum((actions - u_pi) ** 2, axis=(1, 2))

    args = (mean, u_pi, jnp.zeros((0, cfg.horizon, 2)), closest_to_u_pi, jax.random.PRNGKey(0))
    anchored = optimise(*args, cfg.replace(policy_anchor=True), bounds)
    np.testing.assert_allclose(anchored, u_pi, atol=1e-6)
    assert not np.allclose(optimise(*args, cfg, bounds), u_pi, atol=1e-2)
    # Only the first policy sample is noise-free: all the weight on the second gives a noisy one.
    second = (mean, u_pi, args[2], lambda a: jnp.where(jnp.arange(a.shape[0]) == 1, 0.0, -1e9))
    noisy = optimise(*second, jax.random.PRNGKey(0), cfg.replace(policy_anchor=True), bounds)
    assert not np.allclose(noisy, u_pi, atol=1e-2)


@pytest.mark.parametrize(
    ("num_samples", "alpha", "anchors"),
    [(256, 0.1, 7), (256, 1.0, 0), (10, 0.3, 6), (4, 0.0, 3), (1, 0.0, 0), (8, 0.9, 0)],
)
def test_anchors_fit_whatever_room_the_mean_leaves(
    num_samples, alpha, anchors, scene, smoke_model_params
):
    """Every K and alpha in [0, 1] is a valid config: the noise-free anchors shrink to leave one
    noisy sample around the mean (none at alpha = 1), and the first floor(alpha K) samples stay
    the policy's."""
    cfg = PlannerConfig(method="raytold", alpha=alpha, num_samples=num_samples, horizon=5)
    assert cfg.num_anchor_samples == anchors
    assert cfg.num_policy_samples + anchors <= num_samples
    obs, _ = scene
    plan = jax.jit(make_plan(cfg, PARAMS, MODEL_CFG))
    action, _ = plan(smoke_model_params, init_plan_state(obs, cfg), jax.random.PRNGKey(0))
    assert np.all(np.isfinite(np.asarray(action)))


def test_make_plan_finds_the_preset_of_its_parameters(scene, smoke_model_params):
    """make_plan(cfg) alone (SPEC §2's signature) serves a preset's model: the config is the
    preset whose parameter shapes fit, and it plans exactly as with the config given."""
    obs, _ = scene
    cfg = PlannerConfig(method="raytold", alpha=0.25, **SMALL)
    state = init_plan_state(obs, cfg)
    key = jax.random.PRNGKey(3)
    found = jax.jit(make_plan(cfg, PARAMS))(smoke_model_params, state, key)
    given = jax.jit(make_plan(cfg, PARAMS, MODEL_CFG))(smoke_model_params, state, key)
    np.testing.assert_array_equal(np.asarray(found[0]), np.asarray(given[0]))
    custom = dataclasses.replace(MODEL_CFG, hidden_dim=24)
    with pytest.raises(ValueError, match="fit none of the model presets"):
        jax.jit(make_plan(cfg, PARAMS))(init_params(jax.random.PRNGKey(0), custom), state, key)


def test_a_nan_warm_start_restarts_from_zeros(scene, smoke_model_params):
    obs, _ = scene
    cfg = PlannerConfig(**SMALL)
    plan = jax.jit(make_plan(cfg, PARAMS))
    state = init_plan_state(obs, cfg)
    key = jax.random.PRNGKey(0)
    clean_action, clean_state = plan(None, state, key)
    poisoned = state.replace(mean=state.mean.at[3].set(jnp.nan))
    action, next_state = plan(None, poisoned, key)
    np.testing.assert_array_equal(np.asarray(action), np.asarray(clean_action))
    assert np.all(np.isfinite(np.asarray(next_state.mean)))


def test_policy_sequence_unrolls_the_policy_in_latent_space(scene, smoke_model_params, helpers):
    """SPEC §2: u^pi is a_k = pi(z_k), z_{k+1} = d(z_k, a_k) from z_0 = h(x_t), H steps."""
    obs, _ = scene
    noisy = helpers.perturbed(smoke_model_params, scale=0.3, seed=5)
    horizon = 6
    z = told.encode(noisy, obs, MODEL_CFG)
    expected = []
    for _ in range(horizon):
        action = told.policy_mean(noisy, z, MODEL_CFG)
        expected.append(np.asarray(action))
        z = told.latent_step(noisy, z, action, MODEL_CFG)
    expected = np.stack(expected)
    u_pi = policy_sequence(noisy, obs, horizon, MODEL_CFG)
    assert u_pi.shape == (horizon, 2)
    np.testing.assert_allclose(u_pi, expected, rtol=1e-6, atol=1e-6)
    assert not np.allclose(expected, expected[0], atol=1e-4)  # the latent state moves on


def test_terminal_scan_sees_the_hypotheses_predicted_to_t_plus_h_at_true_radius():
    """SPEC §2: x_{k,H} is a scan from s_{k,H} against the obstacles predicted to t + H, with
    the true radius (not the rollouts' inflation)."""
    cfg = PlannerConfig(num_samples=1, horizon=10)  # lidar regime: rollouts inflate by -0.2
    assert cfg.inflation != 0.0
    hyp = Hypotheses(
        centres=jnp.array([[8.0, 0.0], [3.0, 0.0]]),
        velocities=jnp.array([[-1.0, 0.0], [0.0, 0.0]]),
        valid=jnp.array([True, False]),  # the second, in beam 0's way, is no hypothesis
    )
    final = jnp.array([[1.0, 0.0, 0.0, 0.0]])
    terminal = terminal_observations(final, jnp.array([19.0, 0.0]), hyp, cfg, PARAMS)[0]
    parts = split_observation(terminal, PARAMS.n_beams)
    # After H dt = 1 s the disc is at (7, 0): beam 0 meets it 7 - 1 - 0.4 = 5.6 m out.
    np.testing.assert_allclose(parts["ranges"][0], 5.6, atol=1e-5)
    np.testing.assert_allclose(parts["hit_velocities"][0], [-1.0, 0.0])
    # Straight behind sees nothing.
    back = PARAMS.n_beams // 2
    assert parts["ranges"][back] == PARAMS.lidar_range
    np.testing.assert_array_equal(parts["hit_velocities"][back], [0.0, 0.0])
    np.testing.assert_allclose(parts["ego"], final[0])
    np.testing.assert_allclose(parts["goal_delta"], [18.0, 0.0])


def test_terminal_value_adds_gamma_h_phi_to_live_rollouts_only(monkeypatch):
    """SPEC §2: R_k += gamma^H Phi for a live rollout; a collided one (as the code documents)
    keeps scoring its crash step forever, gamma^H r_crash / (1 - gamma), with no Phi."""

    def phi(params, terminal_obs, model_cfg, heads="mean"):
        return jnp.full(terminal_obs.shape[0], 100.0)

    monkeypatch.setattr("raytold_jax.planner.latent.terminal_value", phi)
    horizon, gamma = 10, 0.99
    mppi = PlannerConfig(num_samples=2, horizon=horizon, inflation=0.0)
    raytold = mppi.replace(method="raytold")
    ego = jnp.array([1.0, 0.0, 0.0, 3.0])
    goal = jnp.array([19.0, 0.0])
    hyp = Hypotheses(
        centres=jnp.array([[4.0, 0.0]]), velocities=jnp.zeros((1, 2)), valid=jnp.array([True])
    )
    straight = jnp.zeros((1, horizon, 2))
    braking = straight.at[:, :, 0].set(-3.0)  # stops at x = 2.65, 0.95 m short of the disc
    actions = jnp.concatenate([straight, braking])
    base, _ = physics_scores(None, ego, goal, hyp, actions, mppi, PARAMS, None)
    valued, parts = physics_scores(None, ego, goal, hyp, actions, raytold, PARAMS, None)
    np.testing.assert_array_equal(parts["failed"], [True, False])
    np.testing.assert_allclose(valued - base, [0.0, gamma**horizon * 100.0], atol=1e-3)
    assert gamma**horizon * 100.0 == pytest.approx(90.438, abs=1e-3)

    # The crash by hand: at 3 m/s x_n = 1 + 0.3 n; the clearance 2.6 - 0.3 n first drops
    # below 0.1 at n = 9 (x = 3.7, -0.1 m inside), scored stopped: -d_goal - 120 - 15 e^0.4
    # (a rollout's clearance goes negative inside a disc, the env's never: known_limits.md).
    n = np.arange(1, horizon + 1)
    x = 1.0 + 0.3 * n
    clearance = np.abs(4.0 - x) - 0.4
    crash = int(np.argmax(clearance < 0.1))
    assert n[crash] == 9
    live = -(19.0 - x[:crash]) - 15.0 * np.exp(-4.0 * clearance[:crash]) + 0.5 * 3.0 + 5.0 * 3.0
    crashed = -(19.0 - x[crash]) - 120.0 - 15.0 * np.exp(-4.0 * clearance[crash])
    rewards = np.concatenate([live, np.full(horizon - crash, crashed)])
    expected = np.sum(gamma ** (n - 1) * rewards) + gamma**horizon * crashed / (1.0 - gamma)
    np.testing.assert_allclose(base[0], expected, rtol=1e-5)
    np.testing.assert_allclose(valued[0], expected, rtol=1e-5)
