"""Is the env step's gap to its roofline the cost of launching kernels? (docs/roofline.md)

    python benchmarks/probe_kernel_launch.py

XLA:CPU runs a compiled program as a sequence of kernels (fusions, copies, sorts, calls), each
launched by its runtime at some fixed cost. This probe measures that cost as the slope of the
time of a chain of tiny sorts (8 floats; XLA fuses nothing across a sort) between two lengths,
at the top level of a program and inside a ``fori_loop``, and counts the top-level kernels of
the 256-env step and of the social-force step (every instruction of the entry computation but
parameters, constants, tuples and bitcasts; a loop or call is one kernel, its body compiled
into one function). Their kernels times the top-level cost is what launching costs them, next
to their measured time. Medians of 300 calls, all in one process. Prints; writes nothing.
"""

from __future__ import annotations

import sys
from collections.abc import Callable
from pathlib import Path

from raytold_jax.reproducibility import pin_xla_cpu

pin_xla_cpu()

import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parent))
from bench_env import batched_arenas, batched_crowd_step, full_step_fns  # noqa: E402
from common import entry_kernels, median_seconds  # noqa: E402

from raytold_jax.env import EnvParams  # noqa: E402

CHAINS = (64, 512)
CALLS = 300


def top_level_kernels(fn: Callable, *args: object) -> int:
    """Kernels the entry computation of ``jax.jit(fn)``'s compiled program launches."""
    return len(entry_kernels(jax.jit(fn).lower(*args).compile().as_text()))


def median_call_s(fn: Callable, *args: object) -> float:
    """Median seconds of ``CALLS`` calls of ``jax.jit(fn)``, after one that compiles it."""
    jitted = jax.jit(fn)
    call = lambda: jax.block_until_ready(jitted(*args))  # noqa: E731
    call()
    return median_seconds(call, CALLS)


def sort_chain(n: int) -> Callable:
    def chain(x):
        for _ in range(n):
            x = jnp.sort(x * 1.0001 + 1.0)
        return x

    return chain


def sort_loop(n: int) -> Callable:
    return lambda x: jax.lax.fori_loop(0, n, lambda i, x: jnp.sort(x * 1.0001 + 1.0), x)


def main() -> None:
    x = jnp.arange(8.0)
    short, long = (sort_chain(n) for n in CHAINS)
    k_short, k_long = top_level_kernels(short, x), top_level_kernels(long, x)
    per_kernel = (median_call_s(long, x) - median_call_s(short, x)) / (k_long - k_short)
    loops = [median_call_s(sort_loop(n), x) for n in CHAINS]
    per_iteration = (loops[1] - loops[0]) / (CHAINS[1] - CHAINS[0])
    print(
        f"top level: {CHAINS[0]} and {CHAINS[1]} sorts ({k_short} and {k_long} kernels): "
        f"{per_kernel * 1e6:.2f} µs per kernel, the sort's own work included"
    )
    print(
        f"in a fori_loop: {per_iteration * 1e6:.2f} µs per iteration (sort and its elementwise "
        "step: the loop body is compiled into one function, no launch per kernel)"
    )

    params = EnvParams()
    states, actions = batched_arenas(params, 256)
    step_raw, _ = full_step_fns(params, actions)
    pieces = {
        "env step, 256 envs": (step_raw, (jax.random.PRNGKey(0), states)),
        "social force, 256 envs": batched_crowd_step(params, states),
    }
    print()
    print("| piece | top-level kernels | their launch cost | measured time | share |")
    print("|---|---|---|---|---|")
    for name, (fn, args) in pieces.items():
        kernels = top_level_kernels(fn, *args)
        measured = median_call_s(fn, *args)
        launch = kernels * per_kernel
        print(
            f"| {name} | {kernels} | {launch * 1e3:.2f} ms | {measured * 1e3:.2f} ms | "
            f"{launch / measured:.0%} |"
        )


if __name__ == "__main__":
    main()
