"""TOLD networks (TD-MPC2 architecture) as Flax modules used functionally.

Parameters are a plain dict pytree::

    {"encoder", "dynamics", "reward", "policy", "q", "target_q"}

each holding one module's ``params`` collection (``q``/``target_q`` stack ``num_q`` heads on a
leading axis). ``target_q`` is the EMA copy of ``q`` used for TD targets.

Units: the public functions take observations in SI units (the env's 186 floats) and actions in
env units [accel m/s^2, steer rad]; inside, actions are divided by ``cfg.action_scale`` to lie in
[-1, 1] and observations go through ``normalize.normalize_observation``. Functions whose name
ends in ``_n`` take normalised actions and are what the training losses use.
"""

from __future__ import annotations

import dataclasses
import functools
from collections.abc import Callable

import flax.linen as nn
import jax
import jax.numpy as jnp

from raytold_jax.told.config import MODEL_PRESETS, TOLDConfig
from raytold_jax.told.math import logits_to_value, simnorm
from raytold_jax.told.normalize import feature_dim, normalize_observation

Params = dict


class MLP(nn.Module):
    """TD-MPC2's ``mlp``: (Dense -> LayerNorm -> ``act``) per hidden layer, then a head.

    The head is Dense -> LayerNorm -> ``head_act`` when ``head_act`` is given (SimNorm for the
    encoder and dynamics), else a plain Dense, zero-initialised when ``zero_head`` (reward and Q
    start out predicting 0, TD-MPC2's choice, so early bootstraps are not noise).
    """

    hidden: tuple[int, ...]
    out: int
    act: Callable[[jax.Array], jax.Array] = jax.nn.mish
    head_act: Callable[[jax.Array], jax.Array] | None = None
    zero_head: bool = False

    @nn.compact
    def __call__(self, x: jax.Array) -> jax.Array:
        for width in self.hidden:
            x = self.act(nn.LayerNorm()(nn.Dense(width)(x)))
        if self.head_act is not None:
            return self.head_act(nn.LayerNorm()(nn.Dense(self.out)(x)))
        init = nn.initializers.zeros if self.zero_head else nn.initializers.lecun_normal()
        return nn.Dense(self.out, kernel_init=init)(x)


def _simnorm(cfg: TOLDConfig) -> Callable[[jax.Array], jax.Array]:
    return lambda x: simnorm(x, cfg.simnorm_dim)


def _modules(cfg: TOLDConfig) -> dict[str, nn.Module]:
    two = (cfg.hidden_dim, cfg.hidden_dim)
    act = {"mish": jax.nn.mish, "silu": jax.nn.silu}[cfg.activation]
    latent = _simnorm(cfg)
    return {
        "encoder": MLP((cfg.encoder_dim,), cfg.latent_dim, act, head_act=latent),
        "dynamics": MLP(two, cfg.latent_dim, act, head_act=latent),
        "reward": MLP(two, cfg.num_bins, act, zero_head=True),
        "policy": MLP(two, 2 * cfg.action_dim, act),
        "q": MLP(two, cfg.num_bins, act, zero_head=True),  # one head; params stack num_q of them
    }


@functools.partial(jax.jit, static_argnums=1)
def init_params(key: jax.Array, cfg: TOLDConfig) -> Params:
    """Fresh parameters; ``target_q`` starts equal to ``q``. Jitted: eager Flax init dispatches
    hundreds of small ops, which takes seconds on a busy CPU."""
    mods = _modules(cfg)
    k_enc, k_dyn, k_rew, k_pi, k_q = jax.random.split(key, 5)
    za = jnp.zeros((1, cfg.latent_dim + cfg.action_dim))
    z = jnp.zeros((1, cfg.latent_dim))
    params = {
        "encoder": mods["encoder"].init(k_enc, jnp.zeros((1, feature_dim(cfg))))["params"],
        "dynamics": mods["dynamics"].init(k_dyn, za)["params"],
        "reward": mods["reward"].init(k_rew, za)["params"],
        "policy": mods["policy"].init(k_pi, z)["params"],
        "q": jax.vmap(lambda k: mods["q"].init(k, za)["params"])(jax.random.split(k_q, cfg.num_q)),
    }
    params["target_q"] = jax.tree.map(jnp.copy, params["q"])
    return params


@functools.cache
def _expected_shapes(cfg: TOLDConfig) -> Params:
    """The parameter pytree ``cfg`` builds, as shapes (built once per config: ~1 ms a trace)."""
    return jax.eval_shape(init_params, jax.random.PRNGKey(0), cfg)


def check_params(params: Params, cfg: TOLDConfig) -> None:
    """Raise ``ValueError`` unless ``params`` has the structure and shapes ``cfg`` builds.

    Works on arrays and on tracers (shapes are static), so a jitted planner can check its
    parameters while it traces, before a Dense layer fails on a matrix of the wrong size.
    """
    expected = _expected_shapes(cfg)
    got_leaves, got_tree = jax.tree_util.tree_flatten_with_path(params)
    want_leaves, want_tree = jax.tree_util.tree_flatten_with_path(expected)
    hint = (
        "pass the TOLDConfig the parameters were made with, e.g. "
        "`params, model_cfg = raytold_jax.told.load_params(path)`"
    )
    if got_tree != want_tree:
        got_paths = {jax.tree_util.keystr(path) for path, _ in got_leaves}
        want_paths = {jax.tree_util.keystr(path) for path, _ in want_leaves}
        missing, extra = sorted(want_paths - got_paths)[:3], sorted(got_paths - want_paths)[:3]
        raise ValueError(
            "TOLD parameters do not match the model config's structure: missing "
            f"{missing or 'none'}, unexpected {extra or 'none'} (first 3 of each; plain dicts "
            f"as init_params and load_params make); {hint}"
        )
    for (path, got), (_, want) in zip(got_leaves, want_leaves, strict=True):
        if tuple(jnp.shape(got)) != tuple(want.shape):
            raise ValueError(
                f"TOLD parameter {jax.tree_util.keystr(path)} has shape {tuple(jnp.shape(got))}, "
                f"but the model config (hidden_dim={cfg.hidden_dim}, "
                f"encoder_dim={cfg.encoder_dim}, latent_dim={cfg.latent_dim}, num_q={cfg.num_q}, "
                f"num_bins={cfg.num_bins}) gives "
                f"{tuple(want.shape)}; {hint}"
            )


def model_config_of(params: Params) -> TOLDConfig:
    """The model preset (``MODEL_PRESETS``: paper, cpu, smoke) whose structure and shapes
    ``params`` has, with ``num_q`` taken from the number of stacked Q heads (so a ``cpu`` model
    trained with Table I's 5 heads is found too). Raises ``ValueError`` when none fits (a custom
    config has to be passed explicitly). Works on tracers too. Shapes cannot tell activations
    apart, but the presets differ in their sizes, so each preset's parameters match only their
    own preset; ``load_params`` returns the config a checkpoint was trained with."""
    q_leaves = jax.tree.leaves(params.get("q", {})) if isinstance(params, dict) else []
    heads = jnp.shape(q_leaves[0])[0] if q_leaves and jnp.ndim(q_leaves[0]) > 0 else None
    for preset in MODEL_PRESETS.values():
        cfg = preset
        if heads is not None and heads != preset.num_q and heads >= 2:
            cfg = dataclasses.replace(preset, num_q=heads)
        try:
            check_params(params, cfg)
        except ValueError:
            continue
        return cfg
    raise ValueError(
        f"TOLD parameters fit none of the model presets {sorted(MODEL_PRESETS)}: pass the "
        "TOLDConfig they were made with, e.g. `params, model_cfg = "
        "raytold_jax.told.load_params(path)`"
    )


def _apply(cfg: TOLDConfig, name: str, module_params: Params, x: jax.Array) -> jax.Array:
    return _modules(cfg)[name].apply({"params": module_params}, x)


def normalize_action(a: jax.Array, cfg: TOLDConfig) -> jax.Array:
    """Env units (..., 2) -> [-1, 1] (..., 2)."""
    return a / jnp.asarray(cfg.action_scale)


def denormalize_action(a: jax.Array, cfg: TOLDConfig) -> jax.Array:
    """[-1, 1] (..., 2) -> env units (..., 2)."""
    return a * jnp.asarray(cfg.action_scale)


# --- Functions on normalised actions (the losses use these). ---


def next_latent_n(params: Params, z: jax.Array, a_n: jax.Array, cfg: TOLDConfig) -> jax.Array:
    """d(z, a): z (..., latent), a_n (..., 2) in [-1, 1] -> z' (..., latent), SimNorm'd."""
    return _apply(cfg, "dynamics", params["dynamics"], jnp.concatenate([z, a_n], axis=-1))


def reward_logits_n(params: Params, z: jax.Array, a_n: jax.Array, cfg: TOLDConfig) -> jax.Array:
    """R(z, a) as (..., num_bins) two-hot logits over symlog(reward)."""
    return _apply(cfg, "reward", params["reward"], jnp.concatenate([z, a_n], axis=-1))


def q_logits_n(q_params: Params, z: jax.Array, a_n: jax.Array, cfg: TOLDConfig) -> jax.Array:
    """Stacked Q heads: (n, ..., num_bins) logits over symlog(return) for ``q_params`` with a
    leading head axis of size n: ``params["q"]``, ``params["target_q"]`` or a subset of heads
    (``select_heads``)."""
    za = jnp.concatenate([z, a_n], axis=-1)
    return jax.vmap(lambda head: _apply(cfg, "q", head, za))(q_params)


def q_values_n(q_params: Params, z: jax.Array, a_n: jax.Array, cfg: TOLDConfig) -> jax.Array:
    """Each stacked head's C(z, a) (n, ...) in reward units, for a_n in [-1, 1] (the heads of
    ``q_params`` as in ``q_logits_n``)."""
    return logits_to_value(q_logits_n(q_params, z, a_n, cfg), cfg)


def select_heads(q_params: Params, key: jax.Array, cfg: TOLDConfig, n: int = 2) -> Params:
    """n distinct random heads of a stacked Q ensemble (TD-MPC2 uses 2 for targets and the
    policy loss); only those are evaluated, which saves the compute of the others."""
    heads = jax.random.choice(key, cfg.num_q, (n,), replace=False)
    return jax.tree.map(lambda leaf: leaf[heads], q_params)


def _policy_head(params: Params, z: jax.Array, cfg: TOLDConfig) -> tuple[jax.Array, jax.Array]:
    """Pre-squash mean and log-std (..., 2) of π(z)."""
    mu, raw_log_std = jnp.split(_apply(cfg, "policy", params["policy"], z), 2, axis=-1)
    # TD-MPC2: log_std squashed smoothly into [log_std_min, log_std_max].
    log_std = cfg.log_std_min + 0.5 * (cfg.log_std_max - cfg.log_std_min) * (
        jnp.tanh(raw_log_std) + 1.0
    )
    return mu, log_std


def policy_n(
    params: Params, z: jax.Array, key: jax.Array, cfg: TOLDConfig
) -> tuple[jax.Array, jax.Array, jax.Array]:
    """Tanh-squashed Gaussian π(z). Returns (mean, sample, log_prob): mean and sample (..., 2)
    in [-1, 1], log_prob (...) of the squashed sample (nats, change of variables included)."""
    mu, log_std = _policy_head(params, z, cfg)
    eps = jax.random.normal(key, mu.shape)
    log_prob = jnp.sum(-0.5 * eps**2 - log_std - 0.5 * jnp.log(2.0 * jnp.pi), axis=-1)
    sample = jnp.tanh(mu + eps * jnp.exp(log_std))
    log_prob = log_prob - jnp.sum(jnp.log(jax.nn.relu(1.0 - sample**2) + 1e-6), axis=-1)
    return jnp.tanh(mu), sample, log_prob


# --- Public API (env units), what the planner calls. ---


def encode(params: Params, obs: jax.Array, cfg: TOLDConfig) -> jax.Array:
    """h(x): raw observations (..., 186) -> latents z (..., latent_dim), SimNorm'd."""
    return _apply(cfg, "encoder", params["encoder"], normalize_observation(obs, cfg))


def latent_step(params: Params, z: jax.Array, a: jax.Array, cfg: TOLDConfig) -> jax.Array:
    """d(z, a): z (..., latent), a (..., 2) in env units -> next latent (..., latent)."""
    return next_latent_n(params, z, normalize_action(a, cfg), cfg)


def predict_reward(params: Params, z: jax.Array, a: jax.Array, cfg: TOLDConfig) -> jax.Array:
    """R(z, a): expected one-step reward (...) in the env's reward units; a in env units."""
    return logits_to_value(reward_logits_n(params, z, normalize_action(a, cfg), cfg), cfg)


# How ``q_value`` reduces its heads (the planner's ``PlannerConfig.value_heads``).
Q_HEAD_REDUCTIONS = {"mean": jnp.mean, "min": jnp.min}


def q_value(
    params: Params,
    z: jax.Array,
    a: jax.Array,
    cfg: TOLDConfig,
    heads: str = "mean",
) -> jax.Array:
    """C(z, a): discounted-return estimate (...) in reward units; a (..., 2) in env units.

    All ``num_q`` online heads, deterministic, so a planner's terminal value does not flicker
    between calls (TD-MPC2 plans with 2 random heads). ``heads`` reduces them: "mean" or "min"
    (the pessimistic value TD targets use, lower where the heads disagree).
    """
    if heads not in Q_HEAD_REDUCTIONS:
        raise ValueError(f"heads must be one of {tuple(Q_HEAD_REDUCTIONS)}, got {heads!r}")
    values = q_values_n(params["q"], z, normalize_action(a, cfg), cfg)
    return Q_HEAD_REDUCTIONS[heads](values, axis=0)


def policy_mean(params: Params, z: jax.Array, cfg: TOLDConfig) -> jax.Array:
    """Deterministic action tanh(μ(z)) in env units (..., 2), within [±3, ±π/4]."""
    mu, _ = _policy_head(params, z, cfg)
    return denormalize_action(jnp.tanh(mu), cfg)


def policy_sample(params: Params, z: jax.Array, key: jax.Array, cfg: TOLDConfig) -> jax.Array:
    """A sample of π(·|z) in env units (..., 2)."""
    _, sample, _ = policy_n(params, z, key, cfg)
    return denormalize_action(sample, cfg)
