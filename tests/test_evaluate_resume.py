"""An evaluation stopped part-way goes on from its saved state (run_episodes' resume_file)."""

from __future__ import annotations

import json

import numpy as np
import pytest

import raytold_jax.evaluate.runner as runner
from raytold_jax.env import EnvParams
from raytold_jax.evaluate.cli import Method, evaluate, run_fingerprint
from raytold_jax.evaluate.sharded import EPISODE_KEYS
from raytold_jax.planner import PlannerConfig, make_plan

PARAMS = EnvParams(max_steps=60)
CFG = PlannerConfig(num_samples=16, horizon=5, iterations=1)
PLAN = make_plan(CFG, PARAMS)
SEEDS = list(range(24))


def stopping_after(chunks: int | None, monkeypatch) -> list:
    """Make run_episodes' jitted chunk raise (as a killed session would stop it) on its
    ``chunks + 1``-th call (None: never); returns the list that counts its calls."""
    real, calls = runner.make_episode_chunk, []

    def patched(*args):
        run_chunk = real(*args)

        def counted(*chunk_args):
            if len(calls) == chunks:
                raise KeyboardInterrupt
            calls.append(int(chunk_args[-1]))  # the chunk's first step
            return run_chunk(*chunk_args)

        return counted

    monkeypatch.setattr(runner, "make_episode_chunk", patched)
    return calls


def test_a_stopped_run_resumes_to_the_uninterrupted_result(tmp_path, monkeypatch, capsys):
    whole = runner.run_episodes(PLAN, None, SEEDS, PARAMS, horizon=5, progress=False)
    # Far enough in that finished episodes were gathered into a smaller batch before the stop.
    assert whole["steps"].min() < 50 < whole["steps"].max()
    saved = tmp_path / "state.npz"
    stopping_after(5, monkeypatch)
    with pytest.raises(KeyboardInterrupt):
        runner.run_episodes(
            PLAN, None, SEEDS, PARAMS, horizon=5, progress=False, resume_file=saved, save_every_s=0
        )
    assert saved.exists()
    with np.load(saved) as state:
        assert int(state["t"]) == 50 and state["recorded"].any() and not state["recorded"].all()
        assert len(state["index"]) < len(SEEDS)  # the state was saved after a compaction
    monkeypatch.undo()
    calls = stopping_after(None, monkeypatch)
    resumed = runner.run_episodes(
        PLAN, None, SEEDS, PARAMS, horizon=5, progress=False, resume_file=saved, save_every_s=0
    )
    assert calls == [50]  # only the chunk that the stopped run had not made
    assert "episodes" not in capsys.readouterr().err  # progress=False draws no bar, resumed or not
    for key in EPISODE_KEYS:
        np.testing.assert_array_equal(resumed[key], whole[key])
    # The finished state stays for the caller to remove: called again, the run makes no chunk.
    with np.load(saved) as state:
        assert state["recorded"].all()
    again = runner.run_episodes(
        PLAN, None, SEEDS, PARAMS, horizon=5, progress=False, resume_file=saved
    )
    assert calls == [50]
    assert again["wall_s"] == pytest.approx(resumed["wall_s"], abs=0.5)
    for key in EPISODE_KEYS:
        np.testing.assert_array_equal(again[key], whole[key])


def test_a_saved_state_of_another_run_is_refused(tmp_path, monkeypatch):
    saved = tmp_path / "state.npz"
    np.savez(saved, t=10, elapsed=1.0)
    with pytest.raises(ValueError, match="no state of this run"):
        runner.run_episodes(PLAN, None, SEEDS, PARAMS, horizon=5, progress=False, resume_file=saved)
    saved.write_bytes(b"PK\x03\x04 cut short")  # a file a crash left half-written
    with pytest.raises(ValueError, match="no state of this run"):
        runner.run_episodes(PLAN, None, SEEDS, PARAMS, horizon=5, progress=False, resume_file=saved)
    # A whole state, but of a run over other seeds: its arrays fit, its seed count does not.
    saved.unlink()
    stopping_after(2, monkeypatch)
    with pytest.raises(KeyboardInterrupt):
        runner.run_episodes(
            PLAN, None, SEEDS[:8], PARAMS, 5, progress=False, resume_file=saved, save_every_s=0
        )
    monkeypatch.undo()
    with pytest.raises(ValueError, match="no state of this run"):
        runner.run_episodes(PLAN, None, SEEDS, PARAMS, horizon=5, progress=False, resume_file=saved)
    # As many seeds, but others: every array fits, the seeds do not.
    saved.unlink()
    other = [seed + 1000 for seed in SEEDS]
    stopping_after(2, monkeypatch)
    with pytest.raises(KeyboardInterrupt):
        runner.run_episodes(
            PLAN, None, other, PARAMS, 5, progress=False, resume_file=saved, save_every_s=0
        )
    monkeypatch.undo()
    with pytest.raises(ValueError, match="no state of this run"):
        runner.run_episodes(PLAN, None, SEEDS, PARAMS, horizon=5, progress=False, resume_file=saved)
    with pytest.raises(ValueError, match="recording run"):
        runner.run_episodes(PLAN, None, SEEDS, PARAMS, 5, record=True, resume_file=saved)


def test_evaluate_keys_its_saved_state_to_the_run(tmp_path, monkeypatch):
    method = Method("mppi", "MPPI (tiny)", PLAN, None, CFG, None)
    partial = tmp_path / "partial"
    whole = evaluate(method, SEEDS, tmp_path / "whole", PARAMS, partial_root=None)
    stopping_after(4, monkeypatch)
    with pytest.raises(KeyboardInterrupt):
        evaluate(method, SEEDS, tmp_path / "resumed", PARAMS, partial_root=partial, save_every_s=0)
    assert len(list(partial.glob("mppi-*.npz"))) == 1
    monkeypatch.undo()
    # Another seed list is another run: it starts afresh beside the saved state.
    evaluate(method, SEEDS[:4], tmp_path / "other", PARAMS, partial_root=partial)
    assert len(list(partial.glob("mppi-*.npz"))) == 1
    calls = stopping_after(None, monkeypatch)
    resumed = evaluate(method, SEEDS, tmp_path / "resumed", PARAMS, partial_root=partial)
    assert calls[0] == 40  # went on from the state saved after the fourth chunk
    for key in EPISODE_KEYS:
        assert resumed["episodes"][key] == whole["episodes"][key]
    assert not list(partial.glob("*.npz"))
    saved = json.loads((tmp_path / "resumed" / "mppi.json").read_text())
    assert saved["metrics"]["episodes"] == len(SEEDS)


def test_evaluate_stopped_after_its_episodes_does_not_run_them_again(tmp_path, monkeypatch):
    method = Method("mppi", "MPPI (tiny)", PLAN, None, CFG, None)
    partial, out = tmp_path / "partial", tmp_path / "rows"
    import raytold_jax.evaluate.cli as cli

    def stopped(*_):  # the session ends while the row's plan latency is timed
        raise KeyboardInterrupt

    monkeypatch.setattr(cli, "plan_latency", stopped)
    with pytest.raises(KeyboardInterrupt):
        evaluate(method, SEEDS, out, PARAMS, partial_root=partial)
    assert not (out / "mppi.json").exists()
    assert len(list(partial.glob("mppi-*.npz"))) == 1
    monkeypatch.undo()
    calls = stopping_after(None, monkeypatch)
    resumed = evaluate(method, SEEDS, out, PARAMS, partial_root=partial)
    assert calls == []  # every episode came from the saved state
    assert (out / "mppi.json").exists() and not list(partial.glob("*.npz"))
    whole = evaluate(method, SEEDS, tmp_path / "whole", PARAMS, partial_root=None)
    for key in EPISODE_KEYS:
        assert resumed["episodes"][key] == whole["episodes"][key]


def test_the_fingerprint_sees_settings_and_model_files(tmp_path):
    ckpt = tmp_path / "ckpt"
    ckpt.mkdir()
    (ckpt / "weights").write_bytes(b"\x00\x01")
    base = run_fingerprint({"alpha": 0.1, "seeds": [1, 2]}, ckpt)
    assert base == run_fingerprint({"seeds": [1, 2], "alpha": 0.1}, ckpt)
    assert base != run_fingerprint({"alpha": 0.2, "seeds": [1, 2]}, ckpt)
    assert base != run_fingerprint({"alpha": 0.1, "seeds": [1, 3]}, ckpt)
    assert base != run_fingerprint({"alpha": 0.1, "seeds": [1, 2]}, None)
    (ckpt / "weights").write_bytes(b"\x00\x02")
    assert base != run_fingerprint({"alpha": 0.1, "seeds": [1, 2]}, ckpt)


def test_a_save_removes_what_a_save_killed_while_writing_left(tmp_path):
    saved = tmp_path / "state.npz"
    left = tmp_path / "state.npzk3x9_q.tmp"  # as tempfile.mkstemp names them
    left.write_bytes(b"PK\x03\x04 cut short")
    other = tmp_path / "other.npzab12.tmp"  # another run's: not this save's to remove
    other.write_bytes(b"")
    progress = runner.RunProgress(
        3, 1.0, np.arange(2), np.zeros((2, 4), bool), {"steps": np.zeros(2)}, np.zeros(2, bool)
    )
    runner._save_run_state(saved, [0, 1], (np.ones(2),), progress)
    assert saved.exists() and not left.exists() and other.exists()
