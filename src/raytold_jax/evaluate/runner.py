"""Run planners through seeded scenarios, vmapped across scenarios (SPEC §5).

A scenario is fixed by its seed: the reset key and every env step key derive from it alone, and
obstacles ignore the ego, so every method meets the same crowd.
"""

from __future__ import annotations

import dataclasses
import functools
import glob
import os
import tempfile
import time
import zipfile
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
from jax.sharding import Mesh

from raytold_jax.distributed import check_divisible, replicate, shard_batch
from raytold_jax.env import OUTCOMES, EnvParams, EnvState, reset, step
from raytold_jax.planner import PlannerConfig, PlanState, init_plan_state, observe
from raytold_jax.progress import progress_bar

# Streams of the per-scenario key: reset, env steps, planner.
_RESET, _ENV, _PLAN = 0, 1, 2


def scenario_keys(seed: int | jax.Array) -> dict[str, jax.Array]:
    """The keys a scenario's seed fixes (SPEC §5), each folded from ``PRNGKey(seed)``: its
    reset, its env steps and its planner, the same for every method."""
    base = jax.random.PRNGKey(seed)
    return {
        "reset": jax.random.fold_in(base, _RESET),
        "env": jax.random.fold_in(base, _ENV),
        "plan": jax.random.fold_in(base, _PLAN),
    }


def env_step_key(seed_keys: dict[str, jax.Array], t: jax.Array) -> jax.Array:
    """The env key of step t of a scenario: the same for every method."""
    return jax.random.fold_in(seed_keys["env"], t)


def plan_step_key(seed_keys: dict[str, jax.Array], t: jax.Array) -> jax.Array:
    """The planner's key at step t of a scenario."""
    return jax.random.fold_in(seed_keys["plan"], t)


def start_scenarios(
    seeds: Sequence[int], env_params: EnvParams, horizon: int, perception: str = "lidar"
) -> tuple[dict[str, jax.Array], Any, PlanState]:
    """Per-scenario keys, reset env states and fresh planner states (zero warm start over
    ``horizon`` steps, in the ``perception`` regime) for ``seeds``, batched along the first
    axis."""
    keys = jax.vmap(scenario_keys)(jnp.asarray(np.asarray(seeds, np.int64), jnp.uint32))
    obs, env_state = jax.vmap(reset, in_axes=(0, None))(keys["reset"], env_params)
    cfg = PlannerConfig(horizon=horizon, perception=perception)
    snapshot_from = env_state if perception == "simulator" else None
    return keys, env_state, init_plan_state(obs, cfg, snapshot_from)


def closed_loop_step(
    plan: Callable,
    model_params: Any,
    env_state: EnvState,
    plan_state: PlanState,
    seed_keys: dict[str, jax.Array],
    t: jax.Array,
    env_params: EnvParams,
) -> tuple[EnvState, PlanState, jax.Array, jax.Array, dict[str, jax.Array]]:
    """Step t of one scenario: ``plan`` acts with the planner key of step t, the env steps with
    its env key, and the planner observes the result. Returns the new env and planner states,
    the reward, whether the episode ended, and the env's step info."""
    action, new_plan = plan(model_params, plan_state, plan_step_key(seed_keys, t))
    obs, new_env, reward, finished, info = step(
        env_step_key(seed_keys, t), env_state, action, env_params
    )
    return new_env, observe(new_plan, obs, new_env), reward, finished, info


# Kept per (plan, env_params, chunk, record) so that runs with the same planner reuse its
# compiled chunks (one per batch size) instead of compiling them again.
@functools.lru_cache(maxsize=32)
def make_episode_chunk(plan: Callable, env_params: EnvParams, chunk: int, record: bool) -> Callable:
    """A jitted function advancing every unfinished scenario by ``chunk`` steps."""

    def one_env_step(model_params, carry, keys, t):
        env_state, plan_state, done, outcome, stats = carry
        new_env, new_plan, _, finished, info = closed_loop_step(
            plan, model_params, env_state, plan_state, keys, t, env_params
        )
        live = ~done
        keep = lambda new, old: jax.tree.map(  # noqa: E731
            lambda n, o: jnp.where(live, n, o), new, old
        )
        ended = jnp.stack([info[name] for name in OUTCOMES])
        gap = info["clearance"]
        moved = jnp.linalg.norm(new_env.ego[:2] - env_state.ego[:2])
        stats = {
            "steps": stats["steps"] + live,
            "min_clearance": jnp.where(
                live, jnp.minimum(stats["min_clearance"], gap), stats["min_clearance"]
            ),
            "sum_clearance": stats["sum_clearance"] + jnp.where(live, gap, 0.0),
            "path_length": stats["path_length"] + jnp.where(live, moved, 0.0),
        }
        carry = (
            keep(new_env, env_state),
            keep(new_plan, plan_state),
            done | finished,
            jnp.where(live, ended, outcome),
            stats,
        )
        trace = (new_env.ego, new_env.obstacle_pos, live) if record else None
        return carry, trace

    batched = jax.vmap(one_env_step, in_axes=(None, 0, 0, None))

    @jax.jit
    def run_chunk(model_params, carry, keys, t0):
        def body(carry, t):
            return batched(model_params, carry, keys, t)

        return jax.lax.scan(body, carry, t0 + jnp.arange(chunk))

    return run_chunk


@dataclasses.dataclass
class RunProgress:
    """The host-side bookkeeping of ``run_episodes``: what is saved beside the device arrays.

    ``t``: env steps run; ``elapsed``: seconds of wall time before this process; ``index``:
    batch position -> episode index (B,); ``flags``: each episode's outcome one-hot (N, outcomes);
    ``stats``: each episode's statistics (N,) by name; ``recorded``: which episodes have ended (N,).
    """

    t: int
    elapsed: float
    index: np.ndarray
    flags: np.ndarray
    stats: dict[str, np.ndarray]
    recorded: np.ndarray


def _save_run_state(path: Path, seeds: Sequence[int], arrays: Any, tally: RunProgress) -> None:
    """Write the device arrays ``arrays`` (a pytree) and the host bookkeeping ``tally`` of a
    run over ``seeds`` to ``path`` (.npz), whole or not at all. A temporary file that an earlier
    save of this state left behind (killed while writing) is removed once this one is in place:
    one process writes a run's state (``evaluate`` resumes single-process runs only)."""
    named = {f"leaf_{i}": np.asarray(x) for i, x in enumerate(jax.tree.leaves(arrays))}
    named["seeds"] = np.asarray(seeds, np.int64)
    named |= {f"stat_{key}": value for key, value in tally.stats.items()}
    named |= {
        "t": tally.t,
        "elapsed": tally.elapsed,
        "index": tally.index,
        "flags": tally.flags,
        "recorded": tally.recorded,
    }
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    handle, partial = tempfile.mkstemp(dir=path.parent, prefix=path.name, suffix=".tmp")
    with os.fdopen(handle, "wb") as f:
        np.savez(f, **named)
        f.flush()
        os.fsync(f.fileno())
    os.replace(partial, path)
    for stale in path.parent.glob(f"{glob.escape(path.name)}*.tmp"):
        stale.unlink(missing_ok=True)


def _load_run_state(
    path: Path, seeds: Sequence[int], arrays: Any, stats: dict[str, np.ndarray]
) -> tuple[Any, RunProgress]:
    """The saved ``(arrays, tally)`` of ``_save_run_state``, the arrays in the structure of the
    fresh run's ``arrays`` (their batch may since have been compacted); a file that does not
    fit this run, or was saved by a run over other seeds, is refused."""
    leaves, treedef = jax.tree.flatten(arrays)
    names = [f"leaf_{i}" for i in range(len(leaves))]
    expected = {"seeds", "t", "elapsed", "index", "flags", "recorded", *names}
    expected |= {f"stat_{key}" for key in stats}
    refused = ValueError(f"{path} holds no state of this run; remove it to start afresh")
    try:
        saved = np.load(path)
    except (OSError, ValueError, EOFError, zipfile.BadZipFile) as err:  # cut short, or not ours
        raise refused from err
    with saved:
        n = len(stats["steps"])
        fits = set(saved.files) == expected and saved["flags"].shape[0] == n
        fits = fits and np.array_equal(saved["seeds"], np.asarray(seeds, np.int64))
        fits = (
            fits
            and all(saved[f"stat_{key}"].shape == (n,) for key in stats)
            and saved["recorded"].shape == (n,)
        )
        batch = len(saved["index"]) if fits else -1
        fits = fits and all(
            saved[name].dtype == leaf.dtype
            and saved[name].shape[1:] == leaf.shape[1:]
            and saved[name].shape[:1] == (batch,)
            for name, leaf in zip(names, leaves, strict=True)
        )
        if not fits:
            raise refused
        restored = treedef.unflatten([jnp.asarray(saved[name]) for name in names])
        tally = RunProgress(
            t=int(saved["t"]),
            elapsed=float(saved["elapsed"]),
            index=saved["index"],
            flags=saved["flags"],
            stats={key: saved[f"stat_{key}"] for key in stats},
            recorded=saved["recorded"],
        )
    return restored, tally


def run_episodes(
    plan: Callable,
    model_params: Any,
    seeds: Sequence[int],
    env_params: EnvParams | None = None,
    horizon: int = 30,
    chunk: int = 10,
    record: bool = False,
    progress: bool = True,
    desc: str = "episodes",
    perception: str = "lidar",
    mesh: Mesh | None = None,
    resume_file: Path | None = None,
    save_every_s: float = 60.0,
) -> dict[str, Any]:
    """Run one episode per seed with ``plan`` (built for the ``perception`` regime, with
    ``horizon`` steps) until every episode has ended; with ``mesh``, the scenarios are split
    over its devices (their number must divide over them) and the jitted chunk runs
    partitioned, each scenario's numbers as on one device.

    With ``resume_file`` (not with ``record``), the whole run's state is saved there every
    ``save_every_s`` seconds and once more when every episode has ended; a run that finds the
    file goes on from it (and returns at once from a finished one, so that a caller stopped
    before it stored the result loses nothing). The caller removes the file once the result is
    safe (``evaluate`` does, after writing its JSON). The resumed run computes what the stopped
    one would have computed next (the same programs on the same batches), so its result is the
    uninterrupted run's, bit for bit; its ``wall_s`` also counts the work redone since the last
    save and the recompilation. The caller keys the file to everything that decides the
    episodes (``evaluate``).

    Returns numpy arrays keyed ``seed``, ``outcome`` (names from OUTCOMES), ``steps``,
    ``min_clearance``, ``mean_clearance``, ``path_length`` (each (N,)), ``wall_s`` (s),
    ``env_steps`` (all episodes' steps together) and, with
    ``record``, ``ego`` (T, N, 4), ``obstacles`` (T, N, slots, 2), ``active`` (N, slots),
    ``start_obstacles`` (N, slots, 2) and ``live`` (T, N). The clearances (m, to the nearest
    active obstacle's surface) are taken after each step, not at the start state (at least
    1.5 m away by construction); they are signed, so a collision step that ends inside a disc
    gives a negative minimum, and +inf in an episode without obstacles.
    """
    env_params = env_params or EnvParams()
    keys, env_state, plan_state = start_scenarios(seeds, env_params, horizon, perception)
    n = len(seeds)
    carry = (
        env_state,
        plan_state,
        jnp.zeros(n, bool),
        jnp.zeros((n, len(OUTCOMES)), bool),
        {
            "steps": jnp.zeros(n, jnp.int32),
            "min_clearance": jnp.full(n, jnp.inf, jnp.float32),
            "sum_clearance": jnp.zeros(n),
            "path_length": jnp.zeros(n),
        },
    )
    devices = 1 if mesh is None else mesh.size
    if mesh is not None:
        check_divisible("the number of seeds", n, mesh)
        model_params = replicate(model_params, mesh)

    def placed(tree: Any) -> Any:
        return tree if mesh is None else shard_batch(tree, mesh)

    carry, keys = placed((carry, keys))
    start_obstacles = np.asarray(env_state.obstacle_pos)
    active = np.asarray(env_state.active)
    run_chunk = make_episode_chunk(plan, env_params, chunk, record)
    # Batch position -> episode index. Once three quarters of a batch have finished, the live
    # episodes are gathered into a smaller batch (a power of two, padded with copies of a live
    # one, rounded up to a multiple of the devices) so that stragglers do not keep every finished
    # episode computing; each new size compiles once. Recording keeps the full batch so that
    # traces stay aligned.
    tally = RunProgress(
        t=0,
        elapsed=0.0,
        index=np.arange(n),
        flags=np.zeros((n, len(OUTCOMES)), bool),
        stats={key: np.zeros(n, np.asarray(value).dtype) for key, value in carry[4].items()},
        recorded=np.zeros(n, bool),
    )
    traces = []
    if record and resume_file is not None:
        raise ValueError("run_episodes: a recording run cannot be resumed (resume_file)")
    if resume_file is not None and Path(resume_file).exists():
        (carry, keys), tally = _load_run_state(resume_file, seeds, (carry, keys), tally.stats)
        carry, keys = placed((carry, keys))
    t, index = tally.t, tally.index
    final_flags, final_stats, recorded = tally.flags, tally.stats, tally.recorded
    start = last_save = time.perf_counter()
    with progress_bar(n, desc=desc, unit="ep", disable=not progress, leave=False) as bar:
        bar.n = int(recorded.sum())
        while t < env_params.max_steps and not recorded.all():
            carry, trace = run_chunk(model_params, carry, keys, jnp.int32(t))
            t += chunk
            done = np.asarray(carry[2])
            fresh = done & ~recorded[index]
            if fresh.any():
                ids = index[fresh]
                final_flags[ids] = np.asarray(carry[3])[fresh]
                for key, value in carry[4].items():
                    final_stats[key][ids] = np.asarray(value)[fresh]
                recorded[ids] = True
            bar.n = int(recorded.sum())
            bar.set_postfix(step=t, success=int(final_flags[:, 0].sum()))
            bar.refresh()
            if record:
                traces.append(jax.tree.map(np.asarray, trace))
            if recorded.all():
                break
            live = np.flatnonzero(~done)  # not empty: some episode is still unrecorded
            size = max(8, 1 << int(np.ceil(np.log2(len(live)))))
            size = -(-size // devices) * devices
            if not record and len(live) <= len(done) // 4 and size < len(done):
                positions = np.concatenate([live, np.full(size - len(live), live[0])])
                carry, keys = placed(jax.tree.map(lambda x, p=positions: x[p], (carry, keys)))
                index = index[positions]
            now = time.perf_counter()
            if resume_file is not None and now - last_save >= save_every_s:
                saved = RunProgress(
                    t, tally.elapsed + now - start, index, final_flags, final_stats, recorded
                )
                _save_run_state(resume_file, seeds, (carry, keys), saved)
                last_save = now
    wall = tally.elapsed + time.perf_counter() - start
    if not (final_flags.sum(axis=1) == 1).all():
        raise RuntimeError("run_episodes: an episode ended without exactly one outcome")
    if resume_file is not None:
        done_state = RunProgress(t, wall, index, final_flags, final_stats, recorded)
        _save_run_state(resume_file, seeds, (carry, keys), done_state)
    result = {
        "seed": np.asarray(seeds, dtype=np.int64),
        "outcome": np.asarray(OUTCOMES)[final_flags.argmax(axis=1)],
        "steps": final_stats["steps"],
        "min_clearance": final_stats["min_clearance"],
        "mean_clearance": final_stats["sum_clearance"] / np.maximum(final_stats["steps"], 1),
        "path_length": final_stats["path_length"],
        "wall_s": wall,
        "env_steps": int(final_stats["steps"].sum()),
    }
    if record:
        ego, obstacles, live = (np.concatenate(parts) for parts in zip(*traces, strict=True))
        result.update(
            ego=ego, obstacles=obstacles, live=live, active=active, start_obstacles=start_obstacles
        )
    return result


def closed_loop_trace(
    plan: Callable,
    model_params: Any,
    seeds: Sequence[int],
    env_params: EnvParams | None = None,
    horizon: int = 30,
    steps: int | None = None,
    perception: str = "lidar",
) -> dict[str, np.ndarray]:
    """Step-by-step record of ``plan`` (built for the ``perception`` regime) driving the
    scenarios ``seeds`` for ``steps`` env steps (default: the episode limit), all in one jitted
    ``lax.scan``. A finished episode's env and planner keep stepping to the end of the scan;
    ``live`` marks the steps before its end.

    Returns (T, N, ...) numpy arrays: ``obs`` (the observation the planner saw before each step,
    (T, N, 186)), ``mean`` (its warm-start mean before that call, (T, N, H, 2)), ``obstacles``
    (the ``Hypotheses`` snapshot seen with ``obs``, fields (T, N, S, ...); None in the ``lidar``
    regime), ``reward``,
    ``terminated``, ``collision``, ``clearance`` (m, after the step) and ``live`` (the episode
    had not ended before that step).
    """
    env_params = env_params or EnvParams()
    steps = env_params.max_steps if steps is None else steps
    keys, env_state, plan_state = start_scenarios(seeds, env_params, horizon, perception)
    batched_step = jax.vmap(
        functools.partial(closed_loop_step, plan, model_params), in_axes=(0, 0, 0, None, None)
    )

    def one(carry, t):
        env_state, plan_state, done = carry
        env_state, plan_state_next, reward, finished, info = batched_step(
            env_state, plan_state, keys, t, env_params
        )
        record = {
            "obs": plan_state.obs,
            "mean": plan_state.mean,
            # The simulator regime's obstacle snapshot seen with ``obs`` (None in the lidar one).
            "obstacles": plan_state.obstacles,
            "reward": reward,
            "terminated": info["terminated"],
            "collision": info["collision"],
            "clearance": info["clearance"],
            "live": ~done,
        }
        return (env_state, plan_state_next, done | finished), record

    init = (env_state, plan_state, jnp.zeros(len(seeds), bool))
    run = jax.jit(lambda c: jax.lax.scan(one, c, jnp.arange(steps))[1])
    return jax.tree.map(np.asarray, run(init))
