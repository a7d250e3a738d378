"""Orbax checkpoints of a training run and ``load_params`` for planning (SPEC §4).

Layout: ``RUN_DIR/checkpoints/<step>/{state,config}``. ``state`` holds the agent (model
parameters, both optimiser states, the Q scale and the update counter), the step counters and
the RNG key; ``config`` is the ``TrainConfig`` as JSON. The replay buffer and the envs are not
saved (SPEC: buffer-free): a resumed run refills the buffer before it updates again.
"""

from __future__ import annotations

import contextlib
import json
from pathlib import Path

import jax
import jax.numpy as jnp
import orbax.checkpoint as ocp

from raytold_jax.told.agent import AgentState, init_agent
from raytold_jax.told.config import TOLDConfig
from raytold_jax.train.config import SCHEDULE_FIELDS, TrainConfig

CHECKPOINT_DIR = "checkpoints"
MAX_TO_KEEP = 3


class ConfigMismatchError(ValueError):
    """A checkpoint was written under a different configuration."""


def checkpoint_manager(run_dir: str | Path) -> ocp.CheckpointManager:
    """The run's manager (creates ``RUN_DIR/checkpoints``); keeps the last ``MAX_TO_KEEP``."""
    directory = Path(run_dir).absolute() / CHECKPOINT_DIR
    options = ocp.CheckpointManagerOptions(max_to_keep=MAX_TO_KEEP, create=True)
    return ocp.CheckpointManager(directory, options=options, item_names=("state", "config"))


def _state_tree(agent: AgentState, step: int, env_steps: int, key: jax.Array) -> dict:
    return {
        "agent": agent,
        "step": jnp.asarray(step, jnp.int32),
        "env_steps": jnp.asarray(env_steps, jnp.int32),
        "key": jax.random.key_data(key),
    }


def save_checkpoint(
    manager: ocp.CheckpointManager,
    cfg: TrainConfig,
    agent: AgentState,
    step: int,
    env_steps: int,
    key: jax.Array,
) -> None:
    """Write the checkpoint of train step ``step`` (asynchronously; ``manager.wait_until_finished``
    blocks until it is on disk). The arrays are copied to host first: the training loop donates
    the device buffers to its next step while the write is still going on. They are replicated
    over the devices, so the host copy is the whole state; in a multi-host run every process
    calls this and orbax writes the host arrays from process 0 alone."""
    state = jax.device_get(_state_tree(agent, step, env_steps, key))
    manager.save(
        step,
        args=ocp.args.Composite(
            state=ocp.args.StandardSave(state),
            config=ocp.args.JsonSave(_json(cfg.to_dict())),
        ),
        force=True,
    )


def _json(data: dict) -> dict:
    """Round-trip through JSON so that tuples compare equal to the lists read back."""
    return json.loads(json.dumps(data))


def check_config(stored: dict, cfg: TrainConfig) -> None:
    """Raise ``ConfigMismatchError`` naming every field (outside ``SCHEDULE_FIELDS``) in which
    the stored config differs from ``cfg``. A field the stored config lacks (it was written
    before the field existed) counts as that field's default, which is the behaviour the older
    code had."""
    current = _json(cfg.to_dict())
    # Unknown or invalid stored fields: compare the stored dict as it is, so they are reported.
    with contextlib.suppress(TypeError, ValueError):
        stored = _json(TrainConfig.from_dict(stored).to_dict())

    def diff(a: dict, b: dict, prefix: str) -> list[str]:
        out = []
        for name in sorted(set(a) | set(b)):
            if prefix == "" and name in SCHEDULE_FIELDS:
                continue
            x, y = a.get(name), b.get(name)
            if isinstance(x, dict) and isinstance(y, dict):
                out += diff(x, y, f"{prefix}{name}.")
            elif x != y:
                out.append(f"{prefix}{name}: checkpoint {x!r} != now {y!r}")
        return out

    differences = diff(stored, current, "")
    if differences:
        raise ConfigMismatchError(
            "the checkpoint was written under another configuration; use another RUN_DIR or the "
            "same preset and options. Differences: " + "; ".join(differences)
        )


def _restore_state(
    manager: ocp.CheckpointManager,
    step: int,
    told: TOLDConfig,
    sharding: jax.sharding.Sharding | None = None,
) -> tuple[AgentState, int, int, jax.Array]:
    template = jax.eval_shape(
        lambda: _state_tree(init_agent(jax.random.key(0), told), 0, 0, jax.random.key(0))
    )
    if sharding is not None:  # orbax lays the stored arrays out anew, whatever wrote them
        template = jax.tree.map(
            lambda s: jax.ShapeDtypeStruct(s.shape, s.dtype, sharding=sharding), template
        )
    restored = manager.restore(
        step, args=ocp.args.Composite(state=ocp.args.StandardRestore(template))
    )["state"]
    key = jax.random.wrap_key_data(restored["key"])
    return restored["agent"], int(restored["step"]), int(restored["env_steps"]), key


def _stored_config(manager: ocp.CheckpointManager, step: int | None) -> tuple[int, dict]:
    """(step, the config dict written with it); ``step`` None: the latest one."""
    step = manager.latest_step() if step is None else step
    if step is None:
        raise FileNotFoundError(f"no checkpoint in {manager.directory}")
    stored = manager.restore(step, args=ocp.args.Composite(config=ocp.args.JsonRestore()))
    return step, stored["config"]


def restore_checkpoint(
    manager: ocp.CheckpointManager,
    cfg: TrainConfig,
    sharding: jax.sharding.Sharding | None = None,
) -> tuple[AgentState, int, int, jax.Array]:
    """Restore (agent, step, env_steps, key) from the latest step, after checking that it was
    written under ``cfg``. With ``sharding`` (e.g. replicated over the training mesh) every
    array is restored onto those devices, whatever device count wrote it."""
    step, stored = _stored_config(manager, None)
    check_config(stored, cfg)
    return _restore_state(manager, step, cfg.told, sharding)


def load_params(path: str | Path) -> tuple[dict, TOLDConfig]:
    """Model parameters and their ``TOLDConfig`` from a run directory (latest checkpoint), its
    ``checkpoints`` folder, or one step's folder (``RUN_DIR/checkpoints/<step>``). Only the
    model part of the stored config is read, so runs of any behaviour load alike."""
    path = Path(path).absolute()
    step = None
    if path.name.isdigit() and path.parent.name == CHECKPOINT_DIR:
        path, step = path.parent.parent, int(path.name)
    elif path.name == CHECKPOINT_DIR:
        path = path.parent
    if not (path / CHECKPOINT_DIR).is_dir():
        raise FileNotFoundError(f"no checkpoints under {path}")
    manager = checkpoint_manager(path)
    step, stored = _stored_config(manager, step)
    told = TOLDConfig.from_dict(stored["told"])
    agent, _, _, _ = _restore_state(manager, step, told)
    manager.close()
    return agent.params, told
