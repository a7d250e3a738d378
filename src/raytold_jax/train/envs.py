"""The parallel training envs: ``env.step`` with auto-reset from a pool of fresh episodes.

``env.step_autoreset`` generates a fresh episode for every env at every step and keeps it only
where the episode ended; under ``vmap`` nothing can skip that work, and a reset (rejection-
sampling 60 obstacles) costs ~80 env steps, so it would dominate collection. Here finished
episodes instead take the next fresh episode from a ring of ``pool_size`` pre-generated ones, and
each step generates ``refills`` new ones to replace those taken. Outputs match
``step_autoreset``: the returned observation is the next episode's first where one ended, and
``info["terminal_obs"]`` is what the step reached. When episodes end faster than ``refills`` per
step, a pooled start may be used twice (with different crowd noise); the pool holds
``pool_size`` distinct starts between refills, so this only repeats scenarios, never breaks one.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
from flax import struct

from raytold_jax.env import EnvParams, EnvState, reset, step


@struct.dataclass
class ResetPool:
    """``pool_size`` fresh episodes and two cursors: ``taken`` counts episodes handed out,
    ``filled`` counts slots regenerated (slot = count mod pool_size)."""

    obs: jax.Array  # (P, obs_dim)
    state: EnvState  # batched (P, ...)
    taken: jax.Array  # () int32
    filled: jax.Array  # () int32


def init_envs(
    key: jax.Array, n_envs: int, pool_size: int, params: EnvParams
) -> tuple[jax.Array, EnvState, ResetPool]:
    """Reset ``n_envs`` envs and a pool of ``pool_size``: (obs (n_envs, 186), states, pool)."""
    k_envs, k_pool = jax.random.split(key)
    vreset = jax.vmap(reset, in_axes=(0, None))
    obs, state = vreset(jax.random.split(k_envs, n_envs), params)
    pool_obs, pool_state = vreset(jax.random.split(k_pool, pool_size), params)
    zero = jnp.zeros((), jnp.int32)
    return obs, state, ResetPool(pool_obs, pool_state, zero, zero)


def step_envs(
    key: jax.Array,
    state: EnvState,
    action: jax.Array,
    pool: ResetPool,
    params: EnvParams,
    refills: int,
) -> tuple[jax.Array, EnvState, jax.Array, jax.Array, dict, ResetPool]:
    """Step every env (batched ``state``, ``action`` (n, 2) env units) and auto-reset.

    Returns ``(obs, state, reward (n,), done (n,), info, pool)`` with ``info`` as ``env.step``'s
    plus ``terminal_obs`` (n, 186). Needs ``refills <= pool_size``.
    """
    n = action.shape[0]
    size = pool.obs.shape[0]
    k_step, k_fill = jax.random.split(key)
    obs, state, reward, done, info = jax.vmap(step, in_axes=(0, 0, 0, None))(
        jax.random.split(k_step, n), state, action, params
    )
    info = {**info, "terminal_obs": obs}
    # The i-th env to finish this step takes the i-th next pooled episode.
    slot = (pool.taken + jnp.cumsum(done) - 1) % size
    fresh_state = jax.tree.map(lambda x: x[slot], pool.state)
    state = jax.tree.map(
        lambda f, s: jnp.where(done.reshape((n,) + (1,) * (s.ndim - 1)), f, s), fresh_state, state
    )
    obs = jnp.where(done[:, None], pool.obs[slot], obs)
    taken = pool.taken + jnp.sum(done, dtype=jnp.int32)

    # Regenerate up to ``refills`` taken slots, oldest first (a fixed amount of work per step).
    new_obs, new_state = jax.vmap(reset, in_axes=(0, None))(
        jax.random.split(k_fill, refills), params
    )
    todo = jnp.arange(refills) < taken - pool.filled
    fill_slot = (pool.filled + jnp.arange(refills)) % size

    def refill(pooled: jax.Array, new: jax.Array) -> jax.Array:
        # Slots with nothing to refill are written with their own contents (a no-op).
        mask = todo.reshape((refills,) + (1,) * (new.ndim - 1))
        return pooled.at[fill_slot].set(jnp.where(mask, new, pooled[fill_slot]))

    pool_state = jax.tree.map(refill, pool.state, new_state)
    pool_obs = refill(pool.obs, new_obs)
    filled = pool.filled + jnp.minimum(refills, taken - pool.filled)
    # Once more than a pool's worth is pending, the oldest pending slots are reused as they are.
    filled = jnp.maximum(filled, taken - size)
    return obs, state, reward, done, info, ResetPool(pool_obs, pool_state, taken, filled)
