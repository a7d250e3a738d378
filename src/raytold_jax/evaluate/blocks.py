"""Evaluations that survive being stopped: the seeds run in blocks, and each finished block is
saved, so that a rerun of the same command picks up where the last one stopped.

A scenario is fixed by its seed, and a block by its seeds and the compiled programs, so an
interrupted run in blocks ends with the row an uninterrupted run in the same blocks writes. It
need not be the row of one batch of every seed: XLA:CPU rounds some operations differently at
other batch sizes, and the closed loop can turn the last bits into another outcome
(docs/known_limits.md). A block is reused only by a run that matches it in everything that
could change an episode: the planner and env settings, the seeds and block size, the model's
files, this package's source, the XLA flags and the JAX versions (``run_fingerprint``). The
saved blocks are removed once the whole run is done.
"""

from __future__ import annotations

import hashlib
import json
import os
import shutil
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import numpy as np

# One block by default: the committed rows were each made in one batch of their seeds.
DEFAULT_BLOCK_SIZE = 0
PACKAGE_DIR = Path(__file__).resolve().parents[1]


def _hash_files(digest: Any, root: Path, pattern: str) -> None:
    for path in sorted(p for p in root.rglob(pattern) if p.is_file()):
        digest.update(str(path.relative_to(root)).encode())
        digest.update(path.read_bytes())


def run_fingerprint(record: dict[str, Any], ckpt: str | Path | None) -> str:
    """A hex digest of ``record`` (JSON-able: the run's settings and seeds), the files of the
    checkpoint folder ``ckpt`` (if any) and every ``.py`` file of this package."""
    digest = hashlib.sha256(json.dumps(record, sort_keys=True, default=str).encode())
    if ckpt is not None:
        _hash_files(digest, Path(ckpt), "*")
    _hash_files(digest, PACKAGE_DIR, "*.py")
    return digest.hexdigest()


def split_blocks(seeds: Sequence[int], block_size: int) -> list[list[int]]:
    """``seeds`` in consecutive blocks of ``block_size`` (the last may be shorter); one block of
    every seed for ``block_size`` 0."""
    if block_size < 0:
        raise ValueError(f"block_size must be >= 0 (0: one block), got {block_size}")
    seeds = list(seeds)
    if not seeds:
        raise ValueError("seeds must not be empty")
    size = block_size or len(seeds)
    return [seeds[i : i + size] for i in range(0, len(seeds), size)]


def run_in_blocks(
    run_block: Callable[[list[int], str], dict[str, Any]],
    seeds: Sequence[int],
    episode_keys: Sequence[str],
    block_size: int = DEFAULT_BLOCK_SIZE,
    save_dir: Path | None = None,
) -> dict[str, Any]:
    """Run ``run_block(block_seeds, label)`` (``label``: "block i/n") block by block and join
    the results: the ``episode_keys`` arrays (N,) in ``seeds`` order, ``wall_s`` and
    ``env_steps`` summed over the blocks. With ``save_dir``, each finished block is written
    there and a block already there is loaded instead of run; the folder is removed at the end.
    """
    blocks = split_blocks(seeds, block_size)
    parts = []
    for i, block in enumerate(blocks):
        saved = None if save_dir is None else save_dir / f"block_{i:04d}.json"
        if saved is not None and saved.exists():
            part = json.loads(saved.read_text())
            if part["seed"] != block:
                raise RuntimeError(f"{saved} holds other seeds than block {i}; remove {save_dir}")
        else:
            result = run_block(block, f"block {i + 1}/{len(blocks)}")
            arrays = {key: np.asarray(result[key]) for key in episode_keys}
            part = {key: value.tolist() for key, value in arrays.items()}
            part["dtypes"] = {key: str(value.dtype) for key, value in arrays.items()}
            part["wall_s"] = float(result["wall_s"])
            if saved is not None:
                save_dir.mkdir(parents=True, exist_ok=True)
                partial = saved.with_suffix(".tmp")
                partial.write_text(json.dumps(part))
                os.replace(partial, saved)  # a block file is whole or absent
        parts.append(part)
    # Each part as its JSON gives it back, so that a resumed run and an uninterrupted one
    # join the same arrays (float32 values survive the round trip exactly).
    joined: dict[str, Any] = {
        key: np.concatenate([np.asarray(part[key], part["dtypes"][key]) for part in parts])
        for key in episode_keys
    }
    joined["wall_s"] = float(sum(part["wall_s"] for part in parts))
    joined["env_steps"] = int(joined["steps"].sum())
    if save_dir is not None and save_dir.exists():
        shutil.rmtree(save_dir)
    return joined
