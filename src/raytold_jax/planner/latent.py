"""The two places RAY-TOLD's planner consults the learned model (paper Algorithm 1)."""

from __future__ import annotations

from typing import Any

import jax

from raytold_jax import told


def policy_sequence(params: Any, obs: jax.Array, horizon: int, model_cfg: Any) -> jax.Array:
    """u^pi (H, 2): the policy's mean actions unrolled in latent space from h(x_t) with d."""
    z = told.encode(params, obs, model_cfg)

    def one_step(z, _):
        action = told.policy_mean(params, z, model_cfg)
        return told.latent_step(params, z, action, model_cfg), action

    _, actions = jax.lax.scan(one_step, z, None, length=horizon)
    return actions


def terminal_value(params: Any, terminal_obs: jax.Array, model_cfg: Any) -> jax.Array:
    """Phi = C(z, pi(z)) with z = h(x_{k,H}), for terminal observations (K, obs_size) -> (K,)."""
    z = told.encode(params, terminal_obs, model_cfg)
    return told.q_value(params, z, told.policy_mean(params, z, model_cfg), model_cfg)
