"""TD-MPC2's losses and one jitted gradient update of the TOLD model.

Batch layout (time-major, H = cfg.horizon, B = batch size), as ``train.buffer`` samples it:

    obs         (H + 1, B, 186)  x_t .. x_{t+H}; x_{k+1} is the observation the k-th transition
                                 reached (the terminal one where an episode ended)
    action      (H, B, 2)        env units
    reward      (H, B)
    terminated  (H, B)  float    1 where the transition ended the episode for real (success,
                                 collision, out of bounds): the TD target does not bootstrap there;
                                 a timeout is truncation and bootstraps
    valid       (H, B)  float    1 where transition k is in the same episode as transition 0;
                                 every per-step loss term is masked with it
    next_action (H, B, 2)        the action taken after transition k, and has_next_action (H, B)
                                 where it exists: read only when ``cfg.td_bootstrap`` is
                                 "behaviour"
    view_obs    (B, 186)         optional: another observation of x_t's situation (the planner's
                                 view of it, ``train.loop``), and view_weight (B,) float where it
                                 exists; the value loss also fits Q(h(view), a_t) to the window's
                                 first TD target there (its mean over the views counts as much
                                 as step 0), and no other loss sees it; it trains the encoder
                                 too unless ``cfg.view_loss_trains_encoder`` is False
"""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp
import optax
from flax import struct

from raytold_jax.told.config import TOLDConfig
from raytold_jax.told.math import soft_cross_entropy
from raytold_jax.told.networks import (
    Params,
    encode,
    init_params,
    next_latent_n,
    normalize_action,
    policy_n,
    q_logits_n,
    q_values_n,
    reward_logits_n,
    select_heads,
)

MODEL_KEYS = ("encoder", "dynamics", "reward", "q")


@struct.dataclass
class AgentState:
    """Everything the update changes. A pytree; ``cfg`` is static."""

    params: Params
    model_opt: optax.OptState
    policy_opt: optax.OptState
    q_scale: jax.Array  # () running 5-95 percentile range of Q, normalises the policy loss
    updates: jax.Array  # () int32, gradient updates done
    cfg: TOLDConfig = struct.field(pytree_node=False)


def make_optimizers(cfg: TOLDConfig) -> tuple[optax.GradientTransformation, ...]:
    """(model optimiser, policy optimiser): Adam after global-norm clipping; the encoder learns
    at ``encoder_lr_scale`` times the rate (TD-MPC2: a slower encoder keeps targets steady)."""
    model = optax.chain(
        optax.clip_by_global_norm(cfg.grad_clip_norm),
        optax.multi_transform(
            {"encoder": optax.adam(cfg.lr * cfg.encoder_lr_scale), "rest": optax.adam(cfg.lr)},
            {k: "encoder" if k == "encoder" else "rest" for k in MODEL_KEYS},
        ),
    )
    policy = optax.chain(
        optax.clip_by_global_norm(cfg.grad_clip_norm), optax.adam(cfg.lr, eps=1e-5)
    )
    return model, policy


@functools.partial(jax.jit, static_argnums=1)
def init_agent(key: jax.Array, cfg: TOLDConfig) -> AgentState:
    """Fresh parameters, optimiser states and a unit Q scale (jitted, like ``init_params``)."""
    params = init_params(key, cfg)
    model_tx, policy_tx = make_optimizers(cfg)
    return AgentState(
        params=params,
        model_opt=model_tx.init({k: params[k] for k in MODEL_KEYS}),
        policy_opt=policy_tx.init(params["policy"]),
        q_scale=jnp.ones((), jnp.float32),
        updates=jnp.zeros((), jnp.int32),
        cfg=cfg,
    )


def td_target(
    params: Params,
    next_z: jax.Array,
    reward: jax.Array,
    terminated: jax.Array,
    key: jax.Array,
    cfg: TOLDConfig,
    next_action: jax.Array | None = None,
    has_next_action: jax.Array | None = None,
) -> jax.Array:
    """r + γ (1 - terminated) min of 2 random target heads at (z', a'), a' ~ π(z').

    next_z (..., latent), reward and terminated (...) -> target (...) in reward units. A
    terminated transition's target is its reward alone: nothing after a true end is bootstrapped.
    With ``next_action`` (..., 2, env units) and ``has_next_action`` (...), a' is that action
    wherever ``has_next_action`` is 1 (``cfg.td_bootstrap == "behaviour"``, SARSA).
    """
    k_pi, k_heads = jax.random.split(key)
    _, next_a, _ = policy_n(params, next_z, k_pi, cfg)
    if next_action is not None:
        taken = normalize_action(next_action, cfg)
        next_a = jnp.where(has_next_action[..., None] > 0, taken, next_a)
    values = q_values_n(select_heads(params["target_q"], k_heads, cfg), next_z, next_a, cfg)
    return reward + cfg.gamma * (1.0 - terminated) * jnp.min(values, axis=0)


def _masked_mean(x: jax.Array, weight: jax.Array, axis: int | None = None) -> jax.Array:
    """Σ weight·x / Σ weight over ``axis`` (all axes by default); 0 where every weight is 0."""
    return jnp.sum(x * weight, axis=axis) / jnp.maximum(jnp.sum(weight, axis=axis), 1.0)


def _weighted(per_step: jax.Array, valid: jax.Array, rho: float) -> jax.Array:
    """Σ_t ρ^t · masked-mean_b(per_step[t]) / T for per_step, valid (T, B)."""
    t = per_step.shape[0]
    means = _masked_mean(per_step, valid, axis=1)
    return jnp.sum(rho ** jnp.arange(t) * means) / t


def _model_loss(
    model_params: Params, params: Params, batch: dict, key: jax.Array, cfg: TOLDConfig
) -> tuple[jax.Array, dict]:
    p = {**params, **model_params}
    valid = batch["valid"]
    a_n = normalize_action(batch["action"], cfg)
    # Targets from the online encoder without gradient (TD-MPC2).
    next_z = jax.lax.stop_gradient(encode(p, batch["obs"][1:], cfg))
    behaviour = cfg.td_bootstrap == "behaviour"
    targets = jax.lax.stop_gradient(
        td_target(
            p,
            next_z,
            batch["reward"],
            batch["terminated"],
            key,
            cfg,
            batch["next_action"] if behaviour else None,
            batch["has_next_action"] if behaviour else None,
        )
    )

    def rollout(z: jax.Array, a: jax.Array) -> tuple[jax.Array, jax.Array]:
        z = next_latent_n(p, z, a, cfg)
        return z, z

    z0 = encode(p, batch["obs"][0], cfg)
    _, z_pred = jax.lax.scan(rollout, z0, a_n)  # (H, B, latent)
    zs = jnp.concatenate([z0[None], z_pred])  # (H + 1, B, latent)

    consistency = _weighted(jnp.mean((z_pred - next_z) ** 2, axis=-1), valid, cfg.rho)
    reward_ce = soft_cross_entropy(reward_logits_n(p, zs[:-1], a_n, cfg), batch["reward"], cfg)
    q_ce = soft_cross_entropy(q_logits_n(p["q"], zs[:-1], a_n, cfg), targets[None], cfg)
    reward_loss = _weighted(reward_ce, valid, cfg.rho)
    value_loss = _weighted(jnp.mean(q_ce, axis=0), valid, cfg.rho)
    if "view_obs" in batch:
        z_view = encode(p, batch["view_obs"], cfg)
        if not cfg.view_loss_trains_encoder:
            z_view = jax.lax.stop_gradient(z_view)
        view_q = q_logits_n(p["q"], z_view, a_n[0], cfg)
        view_ce = jnp.mean(soft_cross_entropy(view_q, targets[0], cfg), axis=0)  # (B,)
        weight = batch["view_weight"] * valid[0]
        # The views' mean loss is a second step-0 term (weight rho^0 / H, like step 0's own),
        # whatever share of the windows has a view.
        view_mean = _masked_mean(view_ce, weight)
        value_loss = value_loss + view_mean / valid.shape[0]
    total = (
        cfg.consistency_coef * consistency
        + cfg.reward_coef * reward_loss
        + cfg.value_coef * value_loss
    )
    aux = {
        "zs": zs,
        "consistency_loss": consistency,
        "reward_loss": reward_loss,
        "value_loss": value_loss,
        "model_loss": total,
        "td_target_mean": _masked_mean(targets, valid),
    }
    return total, aux


def _policy_loss(
    policy_params: Params,
    params: Params,
    zs: jax.Array,
    valid: jax.Array,
    q_scale: jax.Array,
    key: jax.Array,
    cfg: TOLDConfig,
) -> tuple[jax.Array, dict]:
    """-(Q / scale + entropy_coef · entropy), ρ-weighted over the H + 1 latents; Q heads frozen."""
    k_pi, k_heads = jax.random.split(key)
    p = {**params, "policy": policy_params}
    _, a, log_prob = policy_n(p, zs, k_pi, cfg)
    heads = jax.lax.stop_gradient(select_heads(p["q"], k_heads, cfg))
    q = jnp.mean(q_values_n(heads, zs, a, cfg), axis=0)  # (H + 1, B)
    # TD-MPC2's RunningScale: EMA of the 5-95 percentile range of Q on the first latent, so the
    # policy's step size does not depend on the reward scale (returns here reach thousands).
    spread = jnp.percentile(q[0], 95) - jnp.percentile(q[0], 5)
    scale = jax.lax.stop_gradient(q_scale + cfg.tau * (spread - q_scale))
    # TD-MPC2 scales the entropy by the action dimension.
    entropy = -log_prob * cfg.action_dim
    per_step = -(cfg.entropy_coef * entropy + q / jnp.maximum(scale, 1.0))
    step_valid = jnp.concatenate([valid, valid[-1:]])  # z_{t+H} belongs with transition H - 1
    loss = _weighted(per_step, step_valid, cfg.rho)
    aux = {
        "q_scale": scale,
        "q_mean": jnp.mean(q[0]),
        "entropy": jnp.mean(entropy[0]),
        "policy_loss": loss,
    }
    return loss, aux


def update(state: AgentState, batch: dict, key: jax.Array) -> tuple[AgentState, dict]:
    """One gradient step on the model (consistency + reward + value), one on the policy prior,
    then the EMA of the target Q heads. Returns the new state and scalar metrics."""
    cfg = state.cfg
    params = state.params
    k_model, k_pi = jax.random.split(key)
    model_params = {k: params[k] for k in MODEL_KEYS}
    (_, aux), grads = jax.value_and_grad(_model_loss, has_aux=True)(
        model_params, params, batch, k_model, cfg
    )
    model_tx, policy_tx = make_optimizers(cfg)
    updates, model_opt = model_tx.update(grads, state.model_opt, model_params)
    model_params = optax.apply_updates(model_params, updates)
    params = {**params, **model_params}

    zs = jax.lax.stop_gradient(aux.pop("zs"))
    (_, pi_aux), pi_grads = jax.value_and_grad(_policy_loss, has_aux=True)(
        params["policy"], params, zs, batch["valid"], state.q_scale, k_pi, cfg
    )
    pi_updates, policy_opt = policy_tx.update(pi_grads, state.policy_opt, params["policy"])
    params["policy"] = optax.apply_updates(params["policy"], pi_updates)
    params["target_q"] = jax.tree.map(
        lambda t, q: t + cfg.tau * (q - t), params["target_q"], params["q"]
    )
    metrics = {
        **aux,
        **pi_aux,
        "model_grad_norm": optax.tree.norm(grads),
        "policy_grad_norm": optax.tree.norm(pi_grads),
    }
    new_state = state.replace(
        params=params,
        model_opt=model_opt,
        policy_opt=policy_opt,
        q_scale=pi_aux["q_scale"],
        updates=state.updates + 1,
    )
    return new_state, metrics
