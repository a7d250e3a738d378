"""Evaluations in blocks that resume after an interruption (evaluate.blocks)."""

from __future__ import annotations

import json

import numpy as np
import pytest

from raytold_jax.env import EnvParams
from raytold_jax.evaluate.blocks import run_fingerprint, run_in_blocks, split_blocks
from raytold_jax.evaluate.cli import Method, evaluate
from raytold_jax.evaluate.sharded import EPISODE_KEYS
from raytold_jax.planner import PlannerConfig, make_plan

KEYS = ("seed", "outcome", "steps", "min_clearance")


def fake_episodes(seeds: list[int]) -> dict:
    s = np.asarray(seeds)
    return {
        "seed": s.astype(np.int64),
        "outcome": np.where(s % 3 == 0, "success", "collision"),
        "steps": (10 + s).astype(np.int32),
        # float32 values that a float64 round trip would expose, and an infinite one.
        "min_clearance": np.where(s == 4, np.inf, 1.0 / (s + 3)).astype(np.float32),
        "wall_s": 0.5,
    }


def test_split_blocks():
    assert split_blocks(range(5), 2) == [[0, 1], [2, 3], [4]]
    assert split_blocks(range(5), 0) == [[0, 1, 2, 3, 4]]
    assert split_blocks(range(3), 10) == [[0, 1, 2]]
    with pytest.raises(ValueError, match="block_size"):
        split_blocks(range(3), -1)
    with pytest.raises(ValueError, match="empty"):
        split_blocks([], 2)


def test_an_interrupted_run_resumes_with_the_missing_blocks_only(tmp_path):
    seeds = list(range(7))
    save_dir = tmp_path / "partial"
    calls = []

    def stops_in_block_three(block, label):
        if len(calls) == 2:
            raise KeyboardInterrupt  # the session ended
        calls.append(block)
        return fake_episodes(block)

    with pytest.raises(KeyboardInterrupt):
        run_in_blocks(stops_in_block_three, seeds, KEYS, 2, save_dir)
    assert sorted(p.name for p in save_dir.iterdir()) == ["block_0000.json", "block_0001.json"]

    resumed_calls = []

    def counting(block, label):
        resumed_calls.append((block, label))
        return fake_episodes(block)

    resumed = run_in_blocks(counting, seeds, KEYS, 2, save_dir)
    assert resumed_calls == [([4, 5], "block 3/4"), ([6], "block 4/4")]
    assert not save_dir.exists()  # removed once the run is whole

    uninterrupted = run_in_blocks(lambda b, _: fake_episodes(b), seeds, KEYS, 2, None)
    for key in KEYS:
        assert resumed[key].dtype == uninterrupted[key].dtype
        np.testing.assert_array_equal(resumed[key], uninterrupted[key])
    np.testing.assert_array_equal(resumed["min_clearance"], fake_episodes(seeds)["min_clearance"])
    assert resumed["wall_s"] == 2.0 and resumed["env_steps"] == sum(10 + s for s in seeds)


def test_a_block_of_other_seeds_is_refused(tmp_path):
    save_dir = tmp_path / "partial"
    save_dir.mkdir()
    part = {key: np.asarray(v).tolist() for key, v in fake_episodes([8, 9]).items()}
    part["dtypes"] = {key: "float32" for key in KEYS}
    (save_dir / "block_0000.json").write_text(json.dumps(part))
    with pytest.raises(RuntimeError, match="other seeds"):
        run_in_blocks(lambda b, _: fake_episodes(b), [0, 1, 2], KEYS, 2, save_dir)


def test_the_fingerprint_sees_settings_and_model_files(tmp_path):
    ckpt = tmp_path / "ckpt"
    ckpt.mkdir()
    (ckpt / "weights").write_bytes(b"\x00\x01")
    base = run_fingerprint({"alpha": 0.1, "seeds": [1, 2]}, ckpt)
    assert base == run_fingerprint({"seeds": [1, 2], "alpha": 0.1}, ckpt)
    assert base != run_fingerprint({"alpha": 0.2, "seeds": [1, 2]}, ckpt)
    assert base != run_fingerprint({"alpha": 0.1, "seeds": [1, 3]}, ckpt)
    (ckpt / "weights").write_bytes(b"\x00\x02")
    assert base != run_fingerprint({"alpha": 0.1, "seeds": [1, 2]}, ckpt)


def test_an_interrupted_evaluate_resumes_to_the_uninterrupted_row(tmp_path, monkeypatch):
    import raytold_jax.evaluate.cli as cli

    params = EnvParams(max_steps=40)
    cfg = PlannerConfig(num_samples=16, horizon=5, iterations=1)
    method = Method("mppi", "MPPI (tiny)", make_plan(cfg, params), None, cfg, None)
    seeds = list(range(5))
    partial_root = tmp_path / "partial"
    whole = evaluate(method, seeds, tmp_path / "whole", params, block_size=2, partial_root=None)

    real, calls = cli.run_episodes_everywhere, []

    def stops_in_block_two(*args, **kwargs):
        if len(calls) == 1:
            raise KeyboardInterrupt
        calls.append(args[2])
        return real(*args, **kwargs)

    monkeypatch.setattr(cli, "run_episodes_everywhere", stops_in_block_two)
    with pytest.raises(KeyboardInterrupt):
        evaluate(
            method, seeds, tmp_path / "resumed", params, block_size=2, partial_root=partial_root
        )
    monkeypatch.setattr(cli, "run_episodes_everywhere", real)
    resumed = evaluate(
        method, seeds, tmp_path / "resumed", params, block_size=2, partial_root=partial_root
    )
    assert calls == [[0, 1]]
    assert not any(partial_root.iterdir())  # the run's folder is gone once it is whole
    # Same blocks, same programs: the resumed row is the uninterrupted one, episode for episode.
    for key in EPISODE_KEYS:
        assert resumed["episodes"][key] == whole["episodes"][key]
    assert resumed["block_size"] == 2
    saved = json.loads((tmp_path / "resumed" / "mppi.json").read_text())
    assert saved["metrics"]["episodes"] == 5 and saved["block_size"] == 2
