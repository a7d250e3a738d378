"""TOLD networks, normalisation, TD targets and the jitted update (raytold_jax.told)."""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from raytold_jax.env import EnvParams, reset, step
from raytold_jax.planner.config import VALUE_HEADS
from raytold_jax.told import (
    MODEL_PRESETS,
    TOLDConfig,
    encode,
    init_agent,
    init_params,
    latent_step,
    load_params,
    model_config_of,
    policy_mean,
    policy_sample,
    predict_reward,
    q_value,
    td_target,
    update,
)
from raytold_jax.told.agent import MODEL_KEYS, _model_loss
from raytold_jax.told.math import logits_to_value, soft_cross_entropy
from raytold_jax.told.networks import (
    Q_HEAD_REDUCTIONS,
    normalize_action,
    q_logits_n,
    select_heads,
)
from raytold_jax.told.normalize import feature_dim, normalize_observation

# Tiny networks keep compile and run time low; the shapes of the real ones are tested the same.
TINY = TOLDConfig(latent_dim=32, hidden_dim=64, encoder_dim=64, num_q=3, activation="silu", lr=3e-3)
BOUND = np.array([3.0, math.pi / 4])
# One compiled update for every (agent, batch, key) of the same shapes below: the overfitting
# loop and the view tests' batches without views share one program, those with views another.
jit_update = jax.jit(update)


@pytest.fixture(scope="module")
def env_obs() -> jax.Array:
    """(8, 186) real observations a few steps into 8 episodes."""
    params = EnvParams()

    @jax.jit
    def rollout(key):
        _, state = jax.vmap(reset, in_axes=(0, None))(jax.random.split(key, 8), params)

        def one(state, step_key):  # a scan: one env step to compile, not five
            keys = jax.random.split(step_key, 8)
            obs, state, *_ = jax.vmap(step, in_axes=(0, 0, None, None))(
                keys, state, jnp.array([3.0, 0.2]), params
            )
            return state, obs

        _, obs = jax.lax.scan(one, state, jax.random.split(key, 5))
        return obs[-1]

    return rollout(jax.random.key(1))


@pytest.mark.parametrize(
    "field, value",
    [("latent_dim", 30), ("lr", -1.0), ("gamma", 1.0), ("num_q", 1), ("activation", "relu6")],
)
def test_config_rejects_bad_values_naming_the_field(field, value):
    with pytest.raises(ValueError, match=field):
        TOLDConfig(**{field: value})


def test_normalised_features_are_order_one_and_ego_frame(env_obs):
    feats = normalize_observation(env_obs, TINY)
    assert feats.shape == (8, feature_dim(TINY))
    assert bool(jnp.all(jnp.isfinite(feats))) and float(jnp.max(jnp.abs(feats))) <= 2.0
    # Rotating heading and every world-frame vector by the same angle leaves the ego-frame goal
    # and hit-velocity features unchanged (the ranges are heading-relative already).
    angle = 0.7
    c, s = math.cos(angle), math.sin(angle)

    def rotate(v):
        return jnp.stack([c * v[..., 0] - s * v[..., 1], s * v[..., 0] + c * v[..., 1]], -1)

    o = env_obs
    vel = rotate(o[:, 66:].reshape(8, 60, 2)).reshape(8, 120)
    turned = jnp.concatenate(
        [o[:, :2], o[:, 2:3] + angle, o[:, 3:4], rotate(o[:, 4:6]), o[:, 6:66], vel], -1
    )
    f2 = normalize_observation(turned, TINY)
    np.testing.assert_allclose(f2[:, 5:], feats[:, 5:], atol=1e-5)


def test_public_api_shapes_units_and_simnorm(env_obs):
    params = init_params(jax.random.key(0), TINY)

    @jax.jit
    def api(params, obs):
        z = encode(params, obs, TINY)
        a = policy_mean(params, z, TINY)
        return {
            "z": z,
            "a": a,
            "samples": policy_sample(params, z, jax.random.key(3), TINY),
            "z2": latent_step(params, z, a, TINY),
            "r": predict_reward(params, z, a, TINY),
            "q": q_value(params, z, a, TINY),
        }

    out = api(params, env_obs)
    z, a, samples, z2 = out["z"], out["a"], out["samples"], out["z2"]
    assert z.shape == (8, TINY.latent_dim)
    groups = z.reshape(8, -1, TINY.simnorm_dim).sum(-1)
    np.testing.assert_allclose(groups, 1.0, atol=1e-5)
    assert a.shape == (8, 2) and bool(jnp.all(jnp.abs(a) <= BOUND + 1e-6))
    assert samples.shape == (8, 2) and bool(jnp.all(jnp.abs(samples) <= BOUND + 1e-6))
    np.testing.assert_allclose(z2.reshape(8, -1, TINY.simnorm_dim).sum(-1), 1.0, atol=1e-5)
    assert out["r"].shape == out["q"].shape == (8,)


@pytest.fixture(scope="module")
def noisy_heads_params(helpers) -> dict:
    """TINY's init with weights in the Q and target heads (their output layer starts at
    exactly 0), perturbed on the host."""
    params = init_params(jax.random.key(0), TINY)
    q = helpers.perturbed(params["q"], scale=0.3, seed=1)
    return {**params, "q": q, "target_q": helpers.perturbed(params["target_q"], 0.3, seed=2)}


def test_q_value_reduces_heads_by_mean_or_min(env_obs, noisy_heads_params):
    params = noisy_heads_params
    z = encode(params, env_obs, TINY)
    a = policy_mean(params, z, TINY)
    per_head = logits_to_value(q_logits_n(params["q"], z, normalize_action(a, TINY), TINY), TINY)
    assert per_head.shape == (TINY.num_q, 8)
    assert float(jnp.max(per_head.max(0) - per_head.min(0))) > 1e-3  # the heads disagree
    np.testing.assert_allclose(q_value(params, z, a, TINY), per_head.mean(0), rtol=1e-6)
    np.testing.assert_allclose(q_value(params, z, a, TINY, heads="min"), per_head.min(0))
    with pytest.raises(ValueError, match="heads must be one of"):
        q_value(params, z, a, TINY, heads="max")
    assert tuple(Q_HEAD_REDUCTIONS) == VALUE_HEADS  # what the planner's config accepts


def test_td_target_is_not_bootstrapped_across_termination(noisy_heads_params):
    params = noisy_heads_params
    next_z = jax.jit(encode, static_argnums=2)(
        params, jax.random.uniform(jax.random.key(2), (16, 186)) * 5.0, TINY
    )
    reward = jnp.linspace(-130.0, 300.0, 16)
    key = jax.random.key(5)
    target = jax.jit(td_target, static_argnums=5)
    ended = target(params, next_z, reward, jnp.ones(16), key, TINY)
    np.testing.assert_array_equal(ended, reward)
    going = target(params, next_z, reward, jnp.zeros(16), key, TINY)
    assert float(jnp.min(jnp.abs(going - reward))) > 1e-3
    # Mixed: only the terminated entries drop the bootstrap.
    mask = (jnp.arange(16) % 2).astype(jnp.float32)
    mixed = target(params, next_z, reward, mask, key, TINY)
    np.testing.assert_array_equal(mixed, jnp.where(mask > 0, reward, going))


def test_td_target_bootstraps_from_the_stored_next_action_where_there_is_one(noisy_heads_params):
    """td_bootstrap "behaviour" (SARSA): a' is the buffer's next action where it exists, so the
    target is r + γ min_heads Q(z', a') for that a'; elsewhere it is the policy's target."""
    params = noisy_heads_params
    next_z = jax.jit(encode, static_argnums=2)(
        params, jax.random.uniform(jax.random.key(2), (16, 186)) * 5.0, TINY
    )
    reward, alive, key = jnp.linspace(-130.0, 300.0, 16), jnp.zeros(16), jax.random.key(5)
    next_action = jax.random.uniform(jax.random.key(3), (16, 2), minval=-1.0, maxval=1.0) * BOUND
    has = (jnp.arange(16) % 2).astype(jnp.float32)
    target = jax.jit(td_target, static_argnums=5)
    policy_target = target(params, next_z, reward, alive, key, TINY)
    sarsa = target(params, next_z, reward, alive, key, TINY, next_action, has)
    # The same two target heads (same key), evaluated at the stored action.
    heads = select_heads(params["target_q"], jax.random.split(key)[1], TINY)
    logits = q_logits_n(heads, next_z, normalize_action(next_action, TINY), TINY)
    expected = reward + TINY.gamma * jnp.min(logits_to_value(logits, TINY), axis=0)
    np.testing.assert_allclose(sarsa[has > 0], expected[has > 0], rtol=1e-5, atol=1e-4)
    np.testing.assert_array_equal(sarsa[has == 0], policy_target[has == 0])
    assert float(jnp.max(jnp.abs(sarsa - policy_target))) > 1e-3


def test_update_overfits_a_fixed_small_batch(env_obs):
    """On one fixed batch whose transitions all terminate (so the TD targets are the fixed
    rewards), 100 updates cut the reward and value losses by >= 5x and the consistency loss
    by >= 2x (about 8x and 100x, measured)."""
    batch = _window_batch(env_obs, TINY.horizon, terminated=1.0, seed=7)
    agent = init_agent(jax.random.key(0), TINY)
    history = []
    for k in jax.random.split(jax.random.key(1), 100):
        agent, step_metrics = jit_update(agent, batch, k)
        history.append(step_metrics)
    metrics = jax.tree.map(lambda *v: jnp.stack(v), *history)
    first = {k: float(v[0]) for k, v in metrics.items()}
    last = {k: float(jnp.mean(v[-5:])) for k, v in metrics.items()}
    assert all(np.all(np.isfinite(v)) for v in metrics.values())
    assert last["reward_loss"] < first["reward_loss"] / 5, (first, last)
    assert last["value_loss"] < first["value_loss"] / 5, (first, last)
    assert last["consistency_loss"] < first["consistency_loss"] / 2, (first, last)
    assert int(agent.updates) == 100


def _window_batch(env_obs: jax.Array, h: int, terminated: float = 0.0, seed: int = 2) -> dict:
    """A training batch of windows over the B observations ``env_obs``, rolled in time, with
    uniform random actions; built with NumPy on the host (op by op, JAX would compile each)."""
    obs = np.asarray(env_obs)
    b = obs.shape[0]
    action = np.random.default_rng(seed).uniform(-1.0, 1.0, (h, b, 2)) * BOUND
    batch = {
        "obs": np.stack([np.roll(obs, t, axis=0) for t in range(h + 1)]),
        "action": action,
        "reward": np.linspace(-100.0, 300.0, h * b).reshape(h, b),
        "terminated": np.full((h, b), terminated),
        "valid": np.ones((h, b)),
    }
    return {name: jnp.asarray(x, jnp.float32) for name, x in batch.items()}


def test_view_observations_add_a_value_term_only_where_weighted(env_obs):
    """``view_obs``: weight 0 leaves every loss as without it; weight 1 adds to the value loss
    exactly the views' mean Q cross-entropy against the first TD targets, divided by H (step
    0's weight), and leaves the consistency and reward losses as they are."""
    h, b = TINY.horizon, 8
    batch = _window_batch(env_obs, h)
    views = jnp.asarray(np.asarray(env_obs)[::-1])  # reversed on the host: no program
    agent = init_agent(jax.random.key(0), TINY)
    key = jax.random.key(3)

    def run(batch):
        return jit_update(agent, batch, key)[1]

    plain = run(batch)
    unweighted = run({**batch, "view_obs": views, "view_weight": jnp.zeros(b)})
    weighted = run({**batch, "view_obs": views, "view_weight": jnp.ones(b)})
    for name in ("consistency_loss", "reward_loss", "value_loss", "policy_loss"):
        np.testing.assert_allclose(unweighted[name], plain[name], rtol=1e-6)
    for name in ("consistency_loss", "reward_loss"):
        np.testing.assert_allclose(weighted[name], plain[name], rtol=1e-6)

    # The expected extra term, from the public pieces (update's model-loss key is its first
    # split), in one program: run op by op it would compile every primitive on its own.
    @jax.jit
    def views_cross_entropy(params, batch, views, key):
        k_model, _ = jax.random.split(key)
        next_z = encode(params, batch["obs"][1:], TINY)
        targets = td_target(params, next_z, batch["reward"], batch["terminated"], k_model, TINY)
        action = normalize_action(batch["action"][0], TINY)
        logits = q_logits_n(params["q"], encode(params, views, TINY), action, TINY)
        return jnp.mean(soft_cross_entropy(logits, targets[0], TINY))

    view_ce = views_cross_entropy(agent.params, batch, views, key)
    extra = weighted["value_loss"] - plain["value_loss"]
    np.testing.assert_allclose(extra, view_ce / h, rtol=1e-4)


def test_view_loss_reaches_the_encoder_only_when_asked(env_obs, helpers):
    """``view_loss_trains_encoder``: the views change the model loss's encoder gradient when
    True and leave it as without views when False; the Q heads learn from them both ways."""
    h, b = TINY.horizon, 8
    batch = _window_batch(env_obs, h)
    viewed = {**batch, "view_obs": np.asarray(env_obs)[::-1].copy(), "view_weight": jnp.ones(b)}
    params = init_agent(jax.random.key(0), TINY).params
    # The Q heads' output layers start at zero, which would block any gradient to the encoder.
    params = {**params, "q": helpers.perturbed(params["q"], scale=0.1, seed=4)}
    model_params = {k: params[k] for k in MODEL_KEYS}
    frozen = dataclasses.replace(TINY, view_loss_trains_encoder=False)

    @jax.jit
    def grads():
        def grad(batch, cfg):
            loss = lambda m: _model_loss(m, params, batch, jax.random.key(3), cfg)[0]  # noqa: E731
            return jax.grad(loss)(model_params)

        return grad(batch, TINY), grad(viewed, TINY), grad(viewed, frozen)

    def change(a, b, name):
        """Largest relative change of module ``name``'s gradient from a to b."""
        return max(
            float(jnp.max(jnp.abs(x - y)) / (jnp.max(jnp.abs(x)) + 1e-12))
            for x, y in zip(jax.tree.leaves(a[name]), jax.tree.leaves(b[name]), strict=True)
        )

    plain, trained, kept_out = grads()
    # Separate programs may round differently in the last bits: hence tolerances, not equality.
    assert change(plain, trained, "encoder") > 1e-2
    assert change(plain, kept_out, "encoder") < 1e-5
    assert change(plain, trained, "q") > 1e-2 and change(plain, kept_out, "q") > 1e-2


def test_the_preset_is_found_from_shapes_with_the_head_count_of_the_parameters():
    """model_config_of reads num_q from the stacked Q heads: a ``cpu`` model trained with
    Table I's 5 heads (the shipped simulator model) is the ``cpu`` preset with num_q = 5."""
    for name, preset in MODEL_PRESETS.items():
        for heads in (preset.num_q, 5, 3):
            cfg = dataclasses.replace(preset, num_q=heads)
            shapes = jax.eval_shape(init_params, jax.random.PRNGKey(0), cfg)
            assert model_config_of(shapes) == cfg, (name, heads)
    shipped, stored = load_params(Path(__file__).parents[1] / "checkpoints" / "raytold_cpu_sim")
    assert model_config_of(shipped) == stored
    assert stored.num_q == 5 and stored.hidden_dim == MODEL_PRESETS["cpu"].hidden_dim
