"""Planar-vector arithmetic that rounds as NumPy does, and stays fast on XLA:CPU.

Each product handed to these functions is rounded on its own: it is not fused into the add it
feeds. The crowd's velocity update and the env's clearance use them, so they round the same at
every batch size, as a NumPy reference does and as the YNNPACK kernel that computed them before
did. XLA:CPU chose that kernel only for batches of somewhere between 64 and 100 arenas and more;
smaller ones rounded differently (docs/roofline.md).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp


def rounded(value: jax.Array, operand: jax.Array) -> jax.Array:
    """``value``, a product or quotient of ``operand``, rounded before any sum it feeds.

    XLA:CPU lets LLVM contract a multiply and the add it feeds into one fused multiply-add, which
    rounds once instead of twice. The select on ``operand == operand`` is an identity, since a
    NaN operand makes ``value`` NaN too, but LLVM does not fold it, and it stands between the
    multiply and the sum. Two of them on the same condition would be merged into one select after
    the sum, so each call needs its own ``operand``. A NaN comes out as the canonical NaN (its
    sign and payload are not kept).
    """
    return jnp.where(operand == operand, value, jnp.nan)


def length(v: jax.Array) -> jax.Array:
    """Euclidean length of planar vectors (..., 2) -> (...), each square rounded on its own.

    Elementwise, not ``jnp.linalg.norm``: XLA:CPU hands a reduction over a length-2 axis, and the
    elementwise work feeding it, to a YNNPACK kernel that runs it several times slower.
    """
    x, y = v[..., 0], v[..., 1]
    return jnp.sqrt(rounded(x * x, x) + rounded(y * y, y))
