"""Shared fixtures for the arena tests.

JAX compile time dominates a CPU test run, so every jitted entry point the env tests use is built
once per session here and reused (``EnvParams`` is a pytree, so passing another instance with the
same static fields reuses the compiled program).
"""

from __future__ import annotations

from collections.abc import Callable
from types import SimpleNamespace

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from raytold_jax.env import EnvParams, EnvState, reset, step, step_autoreset
from raytold_jax.reproducibility import pin_xla_cpu

# The suite runs under the XLA:CPU flags that results are made with (SPEC §5), so that the
# bit-for-bit fixture check compares like with like; XLA reads them when the backend starts.
pin_xla_cpu()


def pytest_addoption(parser: pytest.Parser) -> None:
    parser.addoption(
        "--xla-fast-compile",
        action="store_true",
        help="compile with XLA's optimisations off (jax_disable_most_optimizations): about 40%% "
        "less compile time for unit tests; the fixture check still runs optimised, in a "
        "subprocess (docs/testing.md)",
    )


def pytest_configure(config: pytest.Config) -> None:
    if config.getoption("--xla-fast-compile"):
        jax.config.update("jax_disable_most_optimizations", True)


@pytest.fixture(scope="session")
def params() -> EnvParams:
    """The paper's setting (SPEC §1)."""
    return EnvParams()


@pytest.fixture(scope="session")
def jit_reset() -> Callable:
    """``reset(key, params)`` for one env."""
    return jax.jit(reset)


@pytest.fixture(scope="session")
def jit_step() -> Callable:
    """``step(key, state, action, params)`` for one env."""
    return jax.jit(step)


@pytest.fixture(scope="session")
def jit_vautoreset() -> Callable:
    """``step_autoreset`` vmapped over keys, states and actions (params shared)."""
    return jax.jit(jax.vmap(step_autoreset, in_axes=(0, 0, 0, None)))


@pytest.fixture(scope="session")
def jit_vreset() -> Callable:
    """``reset`` vmapped over a (B,) batch of keys."""
    return jax.jit(jax.vmap(reset, in_axes=(0, None)))


ARENA_KEY = 2024
N_ARENAS = 256


@pytest.fixture(scope="session")
def arenas(params: EnvParams, jit_vreset: Callable) -> tuple[jax.Array, EnvState]:
    """``N_ARENAS`` fresh episodes from ``split(PRNGKey(ARENA_KEY), N_ARENAS)``: ``(obs (256, 186),
    state)``, batched. Shared so the vmapped reset compiles and runs once per session."""
    return jit_vreset(jax.random.split(jax.random.PRNGKey(ARENA_KEY), N_ARENAS), params)


def take(tree, i: int):
    """Element ``i`` of a batched pytree."""
    return jax.tree.map(lambda x: x[i], tree)


@pytest.fixture(scope="session")
def jit_vstep() -> Callable:
    """``step`` vmapped over keys, states and actions (params shared)."""
    return jax.jit(jax.vmap(step, in_axes=(0, 0, 0, None)))


def empty_state(params: EnvParams, ego: tuple[float, float, float, float]) -> EnvState:
    """A hand-built state with the ego at ``ego`` = (x, y, heading, speed) and no active obstacle.

    The slots are parked at the arena centre with zero preferred speed (so they cannot move even
    if a test activates them) and waypoints on top of themselves.
    """
    n = params.n_slots
    centre = jnp.array(
        [(params.x_min + params.x_max) / 2, (params.y_min + params.y_max) / 2], jnp.float32
    )
    pos = jnp.tile(centre, (n, 1))
    return EnvState(
        ego=jnp.array(ego, jnp.float32),
        obstacle_pos=pos,
        obstacle_vel=jnp.zeros((n, 2), jnp.float32),
        obstacle_pref_speed=jnp.zeros((n,), jnp.float32),
        waypoints=pos,
        active=jnp.zeros((n,), bool),
        step_count=jnp.int32(0),
        heading_turns=jnp.int32(0),
    )


def with_obstacle(state: EnvState, slot: int, xy: tuple[float, float]) -> EnvState:
    """``state`` with slot ``slot`` active, at rest at ``xy`` (zero preferred speed: it stays put
    up to the random force, which the zero speed cap removes)."""
    xy_arr = jnp.array(xy, jnp.float32)
    return state.replace(
        obstacle_pos=state.obstacle_pos.at[slot].set(xy_arr),
        waypoints=state.waypoints.at[slot].set(xy_arr),
        active=state.active.at[slot].set(True),
    )


def reference_scan(
    origin: np.ndarray,
    heading: float,
    centres: np.ndarray,
    velocities: np.ndarray,
    active: np.ndarray,
    radius: float,
    n_beams: int,
    max_range: float,
    march_step: float = 0.005,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Brute-force float64 LiDAR, written independently of ``cast_rays``.

    Each beam is marched in ``march_step`` steps; for every disc the first sample inside it is
    refined by bisection to its entry distance. The first disc entered gives the range and the
    velocity. Returns ``ranges`` (B,) m, ``hit_velocities`` (B, 2) m/s and ``ambiguous`` (B,):
    beams a float32 scan may legitimately disagree on (grazing a disc, two discs entered within
    1 mm of each other, a hit within 1 mm of ``max_range``, an origin inside two discs).
    """
    origin = np.asarray(origin, np.float64)
    keep = np.asarray(active, bool)
    c = np.asarray(centres, np.float64)[keep]
    v = np.asarray(velocities, np.float64)[keep]
    ranges = np.full(n_beams, float(max_range))
    hit_vel = np.zeros((n_beams, 2))
    ambiguous = np.zeros(n_beams, bool)
    if len(c) == 0:
        return ranges, hit_vel, ambiguous
    gap2 = np.sum((c - origin) ** 2, axis=-1) - radius**2
    # An origin on a disc's surface is inside or not at float32's whim.
    on_surface = bool(np.any(np.abs(gap2) < 1e-4))
    if np.any(gap2 <= 0.0):
        # Inside a disc: every beam stops at once, on that disc.
        ranges[:] = 0.0
        hit_vel[:] = v[np.argmin(gap2)]
        ambiguous[:] = on_surface or np.sum(gap2 <= 0.0) > 1
        return ranges, hit_vel, ambiguous
    t = np.append(np.arange(0.0, max_range, march_step), max_range)
    for i in range(n_beams):
        angle = heading + 2.0 * np.pi * i / n_beams
        d = np.array([np.cos(angle), np.sin(angle)])
        pts = origin + t[:, None] * d
        inside = np.sum((pts[:, None, :] - c[None]) ** 2, axis=-1) <= radius**2  # (S, N)
        entries = np.full(len(c), np.inf)
        for j in np.nonzero(inside.any(axis=0))[0]:
            k = int(np.argmax(inside[:, j]))
            lo, hi = t[k - 1], t[k]
            for _ in range(60):
                mid = 0.5 * (lo + hi)
                if np.sum((origin + mid * d - c[j]) ** 2) <= radius**2:
                    hi = mid
                else:
                    lo = mid
            entries[j] = hi
        # A chord shorter than the march step can be missed here and is at the mercy of float32
        # rounding in the scan under test: flag beams passing within 2 mm of tangency.
        rel = c - origin
        perp = np.abs(d[0] * rel[:, 1] - d[1] * rel[:, 0])
        along = rel @ d
        grazing = (np.abs(perp - radius) < 2e-3) & (along > -radius) & (along < max_range + radius)
        order = np.sort(entries)
        near_tie = len(order) > 1 and np.isfinite(order[1]) and order[1] - order[0] < 1e-3
        first = int(np.argmin(entries))
        if np.isfinite(entries[first]):
            ranges[i] = entries[first]
            hit_vel[i] = v[first]
        ambiguous[i] = (
            on_surface or grazing.any() or near_tie or abs(entries[first] - max_range) < 1e-3
        )
    return ranges, hit_vel, ambiguous


@pytest.fixture(scope="session")
def helpers() -> SimpleNamespace:
    """The plain helper functions above, as a fixture (tests import nothing from conftest)."""
    return SimpleNamespace(
        empty_state=empty_state,
        with_obstacle=with_obstacle,
        reference_scan=reference_scan,
        take=take,
    )
