"""``run_episodes`` over every local device and every process (issue 22).

The seeds are cut into one contiguous share per process (``jax.process_index()`` order), each
padded to a multiple of the process's devices with copies of the last seed; each process runs
its share split over its own devices, and the per-episode results are gathered from every
process and trimmed back to ``seeds``. A scenario is fixed by its seed alone, so every split
runs the same scenarios; the batch each share runs in can still round an episode's last bits
apart from a one-device run (docs/known_limits.md).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import jax
import numpy as np

from raytold_jax.distributed import gather_from_processes, is_main_process, local_mesh
from raytold_jax.env import OUTCOMES, EnvParams
from raytold_jax.evaluate.runner import run_episodes

# The per-episode arrays of ``run_episodes``'s result, each (N,).
EPISODE_KEYS = ("seed", "outcome", "steps", "min_clearance", "mean_clearance", "path_length")


def process_shares(seeds: Sequence[int], processes: int, devices: int) -> list[list[int]]:
    """``seeds`` cut into ``processes`` contiguous shares of equal length, a multiple of
    ``devices``; the last seed is repeated to fill them."""
    if not seeds:
        raise ValueError("seeds must not be empty")
    share = -(-len(seeds) // processes)
    share = -(-share // devices) * devices
    padded = list(seeds) + [seeds[-1]] * (share * processes - len(seeds))
    return [padded[i * share : (i + 1) * share] for i in range(processes)]


def run_episodes_everywhere(
    plan: Callable,
    model_params: Any,
    seeds: Sequence[int],
    env_params: EnvParams | None = None,
    horizon: int = 30,
    progress: bool = True,
    desc: str = "episodes",
    perception: str = "lidar",
    resume_file: Path | None = None,
    save_every_s: float = 60.0,
) -> dict[str, Any]:
    """``run_episodes(plan, model_params, seeds, env_params, horizon, perception=...)`` spread
    over every device
    of every process; every process calls it with the same arguments and gets the whole result
    (the ``EPISODE_KEYS`` arrays (N,) in ``seeds`` order, ``wall_s``: the slowest process's
    time, ``env_steps``). Progress is shown by process 0 only. ``resume_file`` (saved every
    ``save_every_s``) makes a single-process run resumable (``run_episodes``); a multi-process
    run cannot be resumed."""
    if resume_file is not None and jax.process_count() > 1:
        raise ValueError("run_episodes_everywhere: a multi-process run cannot be resumed")
    mesh = local_mesh()
    shares = process_shares(seeds, jax.process_count(), mesh.size)
    mine = run_episodes(
        plan,
        model_params,
        shares[jax.process_index()],
        env_params,
        horizon,
        progress=progress and is_main_process(),
        desc=desc,
        perception=perception,
        mesh=mesh,
        resume_file=resume_file,
        save_every_s=save_every_s,
    )
    local = {key: np.asarray(mine[key]) for key in EPISODE_KEYS}
    local["outcome"] = np.asarray([OUTCOMES.index(name) for name in local["outcome"]])
    local["wall_s"] = np.asarray(mine["wall_s"], np.float64)
    every = gather_from_processes(local)
    n = len(seeds)
    result = {key: every[key].reshape(-1)[:n] for key in EPISODE_KEYS}
    result["outcome"] = np.asarray(OUTCOMES)[result["outcome"]]
    result["wall_s"] = float(every["wall_s"].max())
    result["env_steps"] = int(result["steps"].sum())
    return result
