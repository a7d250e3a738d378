"""Symlog, two-hot discrete regression and SimNorm (TD-MPC2's numerics)."""

from __future__ import annotations

import jax
import jax.numpy as jnp

from raytold_jax.told.config import TOLDConfig


def symlog(x: jax.Array) -> jax.Array:
    """sign(x) log(1 + |x|): compresses rewards/returns of any scale to a few units."""
    return jnp.sign(x) * jnp.log1p(jnp.abs(x))


def symexp(x: jax.Array) -> jax.Array:
    """Inverse of ``symlog``: sign(x) (exp|x| - 1)."""
    return jnp.sign(x) * jnp.expm1(jnp.abs(x))


def bin_centres(cfg: TOLDConfig) -> jax.Array:
    """(num_bins,) support of the two-hot distribution, in symlog space."""
    return jnp.linspace(cfg.vmin, cfg.vmax, cfg.num_bins)


def two_hot(x: jax.Array, cfg: TOLDConfig) -> jax.Array:
    """Encode values x (...) as (..., num_bins) two-hot probabilities over symlog(x).

    The mass is split between the two bins around symlog(x) (clipped to [vmin, vmax]) so that
    the expectation over ``bin_centres`` is exactly symlog(x).
    """
    y = jnp.clip(symlog(x), cfg.vmin, cfg.vmax)
    pos = (y - cfg.vmin) / cfg.bin_size
    # The lower bin stops at num_bins - 2 so that vmax itself puts all its mass on the last bin.
    lower = jnp.clip(jnp.floor(pos), 0, cfg.num_bins - 2)
    upper_weight = pos - lower
    idx = jnp.arange(cfg.num_bins)
    lower_i = lower[..., None].astype(jnp.int32)
    return jnp.where(idx == lower_i, 1.0 - upper_weight[..., None], 0.0) + jnp.where(
        idx == lower_i + 1, upper_weight[..., None], 0.0
    )


def two_hot_decode(probs: jax.Array, cfg: TOLDConfig) -> jax.Array:
    """(..., num_bins) probabilities -> (...) values in reward units: symexp of the expected bin
    centre, or with ``cfg.value_decoding == "mean_of_symexp"`` the expected symexp(bin centre)."""
    if cfg.value_decoding == "mean_of_symexp":
        return jnp.sum(probs * symexp(bin_centres(cfg)), axis=-1)
    return symexp(jnp.sum(probs * bin_centres(cfg), axis=-1))


def logits_to_value(logits: jax.Array, cfg: TOLDConfig) -> jax.Array:
    """(..., num_bins) logits of a reward or Q head -> (...) value in reward units."""
    return two_hot_decode(jax.nn.softmax(logits, axis=-1), cfg)


def soft_cross_entropy(logits: jax.Array, target: jax.Array, cfg: TOLDConfig) -> jax.Array:
    """Cross-entropy (...) of (..., num_bins) logits against the two-hot code of target (...)."""
    return -jnp.sum(two_hot(target, cfg) * jax.nn.log_softmax(logits, axis=-1), axis=-1)


def simnorm(x: jax.Array, group: int) -> jax.Array:
    """SimNorm: softmax within consecutive groups of ``group`` features of x (..., D).

    Each group lies on a simplex, which bounds the latent and keeps it from collapsing.
    """
    shape = x.shape
    x = x.reshape(shape[:-1] + (shape[-1] // group, group))
    return jax.nn.softmax(x, axis=-1).reshape(shape)
