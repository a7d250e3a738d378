"""Symlog / two-hot numerics and SimNorm (raytold_jax.told.math)."""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from raytold_jax.told import TOLDConfig
from raytold_jax.told.math import (
    bin_centres,
    logits_to_value,
    simnorm,
    soft_cross_entropy,
    symexp,
    symlog,
    two_hot,
    two_hot_decode,
)

CFG = TOLDConfig()  # 101 bins on [-10, 10] in symlog space


def test_symlog_symexp_are_inverse():
    x = jnp.array([-2e4, -3000.0, -120.0, -1.0, -1e-3, 0.0, 1e-3, 0.5, 7.0, 300.0, 2e4])
    np.testing.assert_allclose(symexp(symlog(x)), x, rtol=1e-5, atol=1e-6)
    y = jnp.linspace(-10.0, 10.0, 41)
    np.testing.assert_allclose(symlog(symexp(y)), y, rtol=1e-5, atol=1e-6)
    assert float(symlog(jnp.array(-5.0))) == -float(symlog(jnp.array(5.0)))


def test_two_hot_round_trip_and_shape():
    # Values across the whole support (|x| up to symexp(10) ~ 22 000), the env's reward terms
    # (-120, +300) and returns in the thousands included.
    x = jnp.concatenate(
        [
            symexp(jnp.linspace(CFG.vmin, CFG.vmax, 997)),
            jnp.array([-120.0, 300.0, -1800.0, 0.0, 1.0]),
        ]
    )
    code = two_hot(x, CFG)
    assert code.shape == (x.shape[0], CFG.num_bins)
    np.testing.assert_allclose(jnp.sum(code, axis=-1), 1.0, atol=1e-6)
    assert bool(jnp.all(code >= 0.0))
    assert int(jnp.max(jnp.sum(code > 0, axis=-1))) <= 2
    # Exact in symlog space; relative error in value space from float32 only.
    np.testing.assert_allclose(
        jnp.sum(code * jnp.linspace(CFG.vmin, CFG.vmax, CFG.num_bins), -1),
        symlog(x),
        atol=2e-5,
    )
    np.testing.assert_allclose(two_hot_decode(code, CFG), x, rtol=2e-4, atol=1e-4)
    # Logits log(p) decode to the same value (what the heads output).
    np.testing.assert_allclose(logits_to_value(jnp.log(code + 1e-30), CFG), x, rtol=2e-4, atol=1e-4)


def test_two_hot_clips_outside_support():
    big = jnp.array([1e6, -1e6])
    np.testing.assert_allclose(
        two_hot_decode(two_hot(big, CFG), CFG), symexp(jnp.array([10.0, -10.0])), rtol=1e-5
    )


def test_soft_cross_entropy_is_minimal_at_the_target():
    # Cross-entropy against a two-hot target is smallest (= the code's entropy) for logits that
    # put exactly that distribution out, and larger for any other.
    target = jnp.array(250.0)
    code = two_hot(target, CFG)
    own = soft_cross_entropy(jnp.log(code + 1e-30), target, CFG)
    entropy = -jnp.sum(jnp.where(code > 0, code * jnp.log(code), 0.0))
    np.testing.assert_allclose(own, entropy, atol=1e-5)
    others = jnp.log(code + 1e-30) + 0.5 * jax.random.normal(jax.random.key(0), (64, CFG.num_bins))
    assert bool(jnp.all(soft_cross_entropy(others, target, CFG) > own))


@pytest.mark.parametrize("group", [4, 8])
def test_simnorm_groups_sum_to_one(group):
    x = 5.0 * jax.random.normal(jax.random.key(0), (3, 7, 64))
    y = simnorm(x, group)
    assert y.shape == x.shape
    sums = y.reshape(3, 7, 64 // group, group).sum(-1)
    np.testing.assert_allclose(sums, 1.0, atol=1e-5)
    assert bool(jnp.all(y >= 0.0))


def test_mean_of_symexp_decodes_a_two_peaked_distribution_to_its_mean():
    """Half the mass on a crash bin, half on a goal bin: "mean_of_symexp" gives the mean
    return in reward units, TD-MPC2's "symexp_of_mean" the symexp of the mean bin, which is
    nearer 0; on one bin (or on a two-hot code's neighbours, nearly) the two agree."""
    mean_cfg = dataclasses.replace(CFG, value_decoding="mean_of_symexp")
    centres = np.asarray(bin_centres(CFG))
    crash, goal = (
        int(np.argmin(np.abs(centres - symlog(-100.0)))),
        int(np.argmin(np.abs(centres - symlog(300.0)))),
    )
    probs = np.zeros(CFG.num_bins, np.float32)
    probs[[crash, goal]] = 0.5
    expected = 0.5 * (symexp(centres[crash]) + symexp(centres[goal]))
    np.testing.assert_allclose(two_hot_decode(jnp.asarray(probs), mean_cfg), expected, rtol=1e-5)
    shrunk = float(two_hot_decode(jnp.asarray(probs), CFG))
    assert abs(shrunk) < 0.2 * abs(float(expected))
    one_bin = jnp.zeros(CFG.num_bins).at[goal].set(1.0)
    np.testing.assert_allclose(
        two_hot_decode(one_bin, mean_cfg), two_hot_decode(one_bin, CFG), rtol=1e-5
    )
    with pytest.raises(ValueError, match="value_decoding"):
        dataclasses.replace(CFG, value_decoding="median")
