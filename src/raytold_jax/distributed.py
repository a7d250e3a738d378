"""Every device and every host through ``jax.sharding`` and ``jax.distributed`` (issue 22).

One mesh axis, ``DATA_AXIS``, runs over the devices. Batched arrays (parallel envs, replay
columns, update batches, evaluation scenarios) are split along it and everything else
(parameters, optimiser state, RNG keys, counters) is replicated, so a jitted program keeps its
single-device meaning and XLA partitions it.

Multi-host: every process calls ``initialize_from_env()`` before it touches a device. It reads

- ``RAYTOLD_COORDINATOR``: ``host:port`` of process 0's coordinator service;
- ``RAYTOLD_NUM_PROCESSES``: how many processes take part;
- ``RAYTOLD_PROCESS_ID``: this process's index, 0 .. num_processes - 1;

and passes them to ``jax.distributed.initialize``. With none of them set it does nothing: a
single host needs no setting.
"""

from __future__ import annotations

import os
from collections.abc import Mapping, Sequence
from typing import Any

import jax
import numpy as np
from jax.experimental import multihost_utils
from jax.sharding import Mesh, NamedSharding, PartitionSpec

DATA_AXIS = "data"
ENV_COORDINATOR = "RAYTOLD_COORDINATOR"
ENV_NUM_PROCESSES = "RAYTOLD_NUM_PROCESSES"
ENV_PROCESS_ID = "RAYTOLD_PROCESS_ID"
MULTI_HOST_VARIABLES = (ENV_COORDINATOR, ENV_NUM_PROCESSES, ENV_PROCESS_ID)


def initialize_from_env(environ: Mapping[str, str] | None = None) -> bool:
    """Join a multi-host run as the ``RAYTOLD_*`` variables of ``environ`` (default
    ``os.environ``) say; returns whether it did. None of them set: single host, nothing done.
    Some but not all of them set, or a count or id that is not an int in range: ``ValueError``
    naming the variable. Calling it again after a successful start does nothing."""
    environ = os.environ if environ is None else environ
    given = {name: environ[name] for name in MULTI_HOST_VARIABLES if environ.get(name)}
    if not given:
        return False
    missing = [name for name in MULTI_HOST_VARIABLES if name not in given]
    if missing:
        raise ValueError(
            f"a multi-host start needs all of {', '.join(MULTI_HOST_VARIABLES)}; "
            f"{', '.join(missing)} not set"
        )
    count = _int_variable(ENV_NUM_PROCESSES, given[ENV_NUM_PROCESSES], low=1)
    index = _int_variable(ENV_PROCESS_ID, given[ENV_PROCESS_ID], low=0)
    if index >= count:
        raise ValueError(f"{ENV_PROCESS_ID} ({index}) must be below {ENV_NUM_PROCESSES} ({count})")
    if jax.distributed.is_initialized():
        return True
    jax.distributed.initialize(
        coordinator_address=given[ENV_COORDINATOR], num_processes=count, process_id=index
    )
    return True


def _int_variable(name: str, text: str, low: int) -> int:
    try:
        value = int(text)
    except ValueError:
        raise ValueError(f"{name} must be an int, got {text!r}") from None
    if value < low:
        raise ValueError(f"{name} must be >= {low}, got {value}")
    return value


def data_mesh(devices: Sequence[jax.Device] | None = None) -> Mesh:
    """A 1-axis mesh (``DATA_AXIS``) over ``devices``; default every device of every process."""
    return Mesh(np.asarray(jax.devices() if devices is None else devices), (DATA_AXIS,))


def local_mesh() -> Mesh:
    """A 1-axis mesh over this process's own devices."""
    return data_mesh(jax.local_devices())


def check_divisible(field: str, value: int, mesh: Mesh) -> None:
    """``ValueError`` naming ``field`` unless ``value`` splits evenly over ``mesh``'s devices."""
    if value % mesh.size:
        raise ValueError(
            f"{field} ({value}) must be a multiple of the device count ({mesh.size}): it is split "
            f"evenly over the devices; choose a multiple of {mesh.size} or fewer devices"
        )


def replicated(mesh: Mesh) -> NamedSharding:
    """The sharding of an array every device holds whole."""
    return NamedSharding(mesh, PartitionSpec())


def split_along(mesh: Mesh, axis: int, ndim: int) -> NamedSharding:
    """The sharding of an ``ndim``-dimensional array split along ``axis`` over the mesh;
    replicated where the array has no such axis (a scalar counter beside batched arrays)."""
    if ndim <= axis:
        return replicated(mesh)
    return NamedSharding(mesh, PartitionSpec(*([None] * axis), DATA_AXIS))


def shard_batch(tree: Any, mesh: Mesh) -> Any:
    """``tree``'s arrays placed on ``mesh``, split along their leading (batch) axis, which must
    divide evenly."""
    return jax.device_put(tree, jax.tree.map(lambda x: split_along(mesh, 0, np.ndim(x)), tree))


def replicate(tree: Any, mesh: Mesh) -> Any:
    """``tree``'s arrays placed whole on every device of ``mesh``."""
    return jax.device_put(tree, replicated(mesh))


def is_main_process() -> bool:
    """True in the one process (index 0) that writes result files, logs and prints."""
    return jax.process_index() == 0


def main_print(*args: Any, **kwargs: Any) -> None:
    """``print`` in process 0, nothing in the others."""
    if is_main_process():
        print(*args, **kwargs)


def agree_with_main(value: Any) -> Any:
    """Process 0's ``value`` (a numpy-compatible array or scalar) in every process, so that all
    take the same branch; ``value`` itself on a single host."""
    if jax.process_count() == 1:
        return value
    return multihost_utils.broadcast_one_to_all(np.asarray(value))


def gather_from_processes(tree: Any) -> Any:
    """Every process's ``tree`` of equally shaped numpy arrays, stacked along a new first axis
    (one row per process, in process order); a single host gets a row of its own."""
    if jax.process_count() == 1:
        return jax.tree.map(lambda x: np.asarray(x)[None], tree)
    return jax.tree.map(np.asarray, multihost_utils.process_allgather(tree, tiled=False))
