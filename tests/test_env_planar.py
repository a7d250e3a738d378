"""Planar arithmetic that rounds as NumPy does (env/planar.py), and the env code built on it.

XLA:CPU lets LLVM fuse a multiply into the add it feeds (one rounding instead of two), so a
plain ``jnp.sqrt(x * x + y * y)`` differs from NumPy's float32 result in the last bit on ~8% of
random vectors when compiled with XLA's optimisations. These checks therefore compile with them
(``jit_run_bound``), also under ``--xla-fast-compile``.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from raytold_jax.env import crowd_step, reset
from raytold_jax.env.lidar import clearance
from raytold_jax.env.planar import length, rounded

N = 100_000


def _vectors(rng: np.random.Generator, n: int = N) -> np.ndarray:
    """(n, 2) float32 vectors over several orders of magnitude."""
    scale = np.exp(rng.uniform(-4.0, 4.0, (n, 1)))
    return (rng.standard_normal((n, 2)) * scale).astype(np.float32)


def _skip_unless_xla_fuses(plain: np.ndarray, numpy_result: np.ndarray) -> None:
    """These checks show something only where XLA fuses the plain form into FMAs."""
    if np.array_equal(plain, numpy_result):
        pytest.skip("XLA did not fuse the plain form here, so it rounds as NumPy anyway")


def test_length_rounds_each_square_like_numpy(jit_run_bound):
    v = _vectors(np.random.default_rng(0))
    x, y = v[:, 0], v[:, 1]
    want = np.sqrt(x * x + y * y)  # NumPy rounds every operation
    plain = jit_run_bound(lambda v: jnp.sqrt(v[:, 0] * v[:, 0] + v[:, 1] * v[:, 1]))(v)
    _skip_unless_xla_fuses(np.asarray(plain), want)
    got = np.asarray(jit_run_bound(length)(v))
    np.testing.assert_array_equal(got, want)
    np.testing.assert_array_equal(np.asarray(jit_run_bound(length)(v[None]))[0], got)  # (..., 2)


def test_rounded_product_is_rounded_before_the_sum_it_feeds(jit_run_bound):
    rng = np.random.default_rng(1)
    a, b, c = (rng.standard_normal(N).astype(np.float32) for _ in range(3))
    plain = jit_run_bound(lambda a, b, c: a * b + c)(a, b, c)
    _skip_unless_xla_fuses(np.asarray(plain), a * b + c)
    got = np.asarray(jit_run_bound(lambda a, b, c: rounded(a * b, a) + c)(a, b, c))
    np.testing.assert_array_equal(got, a * b + c)


def test_rounded_is_an_identity_on_nan_and_inf(jit_run_bound):
    a = np.array([np.nan, np.inf, -np.inf, 0.0, -0.0, 2.0], np.float32)
    b = np.array([1.0, 2.0, 0.5, -3.0, 5.0, np.nan], np.float32)
    got = np.asarray(jit_run_bound(lambda a, b: rounded(a * b, a))(a, b))
    np.testing.assert_array_equal(got, a * b)  # NaNs compare equal by position
    assert np.array_equal(np.signbit(got), np.signbit(a * b))


def test_clearance_matches_a_numpy_reference(jit_run_bound):
    rng = np.random.default_rng(2)
    radius = np.float32(0.4)
    centres = rng.uniform([0.0, -5.0], [20.0, 5.0], (256, 60, 2)).astype(np.float32)
    points = rng.uniform([0.0, -5.0], [20.0, 5.0], (256, 2)).astype(np.float32)
    active = rng.random((256, 60)) < 0.8
    active[0] = False  # no active disc: inf
    batched = jax.vmap(clearance, in_axes=(0, 0, 0, None))
    got = np.asarray(jit_run_bound(batched)(points, centres, active, radius))
    d = centres - points[:, None, :]
    dist = np.sqrt(d[..., 0] * d[..., 0] + d[..., 1] * d[..., 1]) - radius
    want = np.where(active, dist, np.inf).min(axis=1)
    np.testing.assert_array_equal(got, want)
    assert got[0] == np.inf


@pytest.mark.parametrize("shape", [(2,), (7, 3, 2)])
def test_length_keeps_leading_shape(jit_run_bound, shape):
    v = np.random.default_rng(3).standard_normal(shape).astype(np.float32)
    got = np.asarray(jit_run_bound(length)(v))
    assert got.shape == shape[:-1]
    np.testing.assert_allclose(got, np.hypot(v[..., 0], v[..., 1]), rtol=1e-6)


def test_crowd_rounds_the_same_alone_and_in_a_large_batch(jit_run_bound, params):
    """An arena's crowd is bit for bit the same stepped alone and among 128 (a batch large
    enough for XLA:CPU to hand planar norms to YNNPACK, which rounds unlike its own kernels:
    the crowd before ``env/planar.py`` differed within 20 steps)."""
    keys = jax.random.split(jax.random.PRNGKey(3), 128)
    _, states = jax.vmap(reset, in_axes=(0, None))(keys, params)
    step = jax.vmap(crowd_step, in_axes=(0, 0, 0, 0, 0, 0, None))

    def run(keys, pos, vel, pref, wp, active):
        def body(carry, t):
            ks = jax.vmap(lambda k: jax.random.fold_in(k, t))(keys)
            return step(ks, carry[0], carry[1], pref, carry[2], active, params), None

        return jax.lax.scan(body, (pos, vel, wp), jnp.arange(20))[0]

    args = (
        keys,
        states.obstacle_pos,
        states.obstacle_vel,
        states.obstacle_pref_speed,
        states.waypoints,
        states.active,
    )
    batch = jit_run_bound(run)(*args)
    alone = jit_run_bound(run)(*(a[:1] for a in args))
    for got, want in zip(alone, batch, strict=True):
        np.testing.assert_array_equal(np.asarray(got)[0], np.asarray(want)[0])
