"""Results that reproduce on any x86-64 CPU (SPEC §5): the XLA:CPU pin, result records, a
short closed loop compared bit for bit with a committed fixture, and two committed Table II rows
made again.

The fixture was made under the pinned flags, with XLA's optimisations on, as every entry point
that makes results compiles. The check runs in a fresh process under exactly those settings
(``python tests/test_reproducibility.py --check``), whatever the suite's own (``make test``
compiles with optimisations off, see ``tests/conftest.py``), and is marked slow: ``make
test-slow`` runs it. Regenerate the fixture, only after
a change that is meant to move floats, with

    python tests/test_reproducibility.py --write
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import jax
import numpy as np
import pytest

from raytold_jax.evaluate.runner import closed_loop_trace
from raytold_jax.evaluate.table import comparable, render_table, reproduction
from raytold_jax.planner import PlannerConfig, make_plan
from raytold_jax.reproducibility import (
    PINNED_XLA_FLAGS,
    git_commit,
    jax_backend_started,
    match_key,
    pin_xla_cpu,
    pinned_flags,
    provenance,
)
from raytold_jax.told import load_params

FIXTURE = Path(__file__).parent / "fixtures" / "pinned_trace.npz"
CKPT = Path(__file__).parents[1] / "checkpoints" / "raytold_cpu"
SEEDS = [0, 1, 2, 3]
# The shipped model's network passes are what diverged across CPUs; a small RAY-TOLD planner
# exercises all of them (encoder, dynamics, policy, Q) in both regimes.
SMALL = dict(method="raytold", alpha=0.25, num_samples=32, horizon=8, iterations=2)


def pinned_traces() -> dict[str, np.ndarray]:
    """Observations and warm-start means of 12 closed-loop steps on 4 ``paper`` scenarios, per
    perception regime."""
    params, model_cfg = load_params(str(CKPT))
    out = {}
    for perception in ("simulator", "lidar"):
        cfg = PlannerConfig(perception=perception, **SMALL)
        trace = closed_loop_trace(
            make_plan(cfg, model_cfg=model_cfg),
            params,
            SEEDS,
            horizon=cfg.horizon,
            steps=12,
            perception=perception,
        )
        out[f"{perception}_obs"] = trace["obs"]
        out[f"{perception}_mean"] = trace["mean"]
    return out


def test_pinned_flags_keep_other_flags_and_replace_their_own():
    flags = pinned_flags("--xla_force_host_platform_device_count=4 --xla_cpu_max_isa=AVX512")
    assert flags.split() == ["--xla_force_host_platform_device_count=4", *PINNED_XLA_FLAGS]
    assert pinned_flags(flags) == flags


def test_the_suite_runs_pinned_and_pinning_again_is_harmless(monkeypatch):
    assert set(PINNED_XLA_FLAGS) <= set(os.environ["XLA_FLAGS"].split())
    assert pin_xla_cpu() == os.environ["XLA_FLAGS"]
    jax.devices()  # the backend is running from here on
    # The pin in another order (a flag added after it, as --xla-fast-compile does) is the pin.
    reordered = " ".join(reversed(os.environ["XLA_FLAGS"].split()))
    monkeypatch.setenv("XLA_FLAGS", reordered)
    assert pin_xla_cpu() == reordered
    # Without one of the pinned flags it is too late to pin: refused, naming the flags to export.
    monkeypatch.setenv("XLA_FLAGS", " ".join(PINNED_XLA_FLAGS[:-1]))
    with pytest.raises(RuntimeError, match="export XLA_FLAGS"):
        pin_xla_cpu()


def test_the_backend_is_seen_starting():
    jax.devices()
    assert jax_backend_started()
    probe = (
        "import jax; from raytold_jax.reproducibility import jax_backend_started as s; "
        "before = s(); jax.devices(); print(before, s())"
    )
    done = subprocess.run([sys.executable, "-c", probe], capture_output=True, text=True)
    assert done.stdout.split() == ["False", "True"], done.stderr


def test_the_commit_is_dirty_for_changed_code_not_for_new_results(tmp_path):
    def git(*args):
        subprocess.run(["git", *args], cwd=tmp_path, check=True, capture_output=True)

    (tmp_path / "src").mkdir()
    (tmp_path / "results").mkdir()
    (tmp_path / "src" / "code.py").write_text("x = 1\n")
    (tmp_path / "results" / "row.json").write_text("{}\n")
    git("init", "-q")
    git("add", ".")
    git("-c", "user.name=t", "-c", "user.email=t@t", "commit", "-qm", "start")
    clean = git_commit(tmp_path)
    assert len(clean) == 12 and "+" not in clean
    (tmp_path / "results" / "row.json").write_text('{"rate": 0.9}\n')  # a row rewritten
    assert git_commit(tmp_path) == clean
    (tmp_path / "src" / "code.py").write_text("x = 2\n")
    assert git_commit(tmp_path) == clean + "+dirty"
    assert git_commit(tmp_path / "missing") == "unknown"


def test_records_pair_only_rows_made_the_same_way():
    record = provenance("simulator")
    assert {"commit", "perception", "cpu", "xla_flags", "jax", "jaxlib"} <= set(record)
    assert record["perception"] == "simulator" and record["xla_flags"] == os.environ["XLA_FLAGS"]
    episodes = {"seed": [0, 1], "outcome": ["success", "collision"]}
    metrics = {
        key: {"rate": 0.5, "ci95": [0.1, 0.9]}
        for key in ("success", "collision", "out_of_bounds", "timeout")
    }
    metrics.update(safety_margin=0.2, episodes=2)

    def row(name, rec):
        return {"method": name, "metrics": metrics, "episodes": episodes, "provenance": rec}

    other_cpu = {**record, "cpu": "another CPU", "commit": "abc"}
    other_regime = {**record, "perception": "lidar"}
    shuffled = {**record, "xla_flags": " ".join(reversed(record["xla_flags"].split()))}
    assert match_key(shuffled) == match_key(record)
    assert comparable(row("a", other_cpu), row("mppi", record))
    assert not comparable(row("a", other_regime), row("mppi", record))
    assert not comparable(row("a", None), row("mppi", record))
    table = render_table(
        {"mppi": row("mppi", record), "a": row("a", other_cpu), "b": row("b", other_regime)}
    )
    lines = {line.split("|")[1].strip(): line for line in table.splitlines() if line.count("|") > 5}
    assert "†" not in lines["a"] and "1 (0/0)" in lines["a"]
    assert lines["b †"].count("†") == 5 and "†: not paired" in table


def compare_with_fixture() -> list[str]:
    """What differs between a fresh ``pinned_traces()`` and the fixture (empty: bit-identical)."""
    expected = np.load(FIXTURE)
    got = pinned_traces()
    if set(got) != set(expected.files):
        return [f"arrays {sorted(got)} against the fixture's {sorted(expected.files)}"]
    problems = []
    for name, value in got.items():
        want = expected[name]
        if value.dtype != want.dtype or value.shape != want.shape:
            problems.append(f"{name}: {value.dtype}{value.shape} against {want.dtype}{want.shape}")
        elif not np.array_equal(value, want):
            diff = np.abs(value.astype(np.float64) - want)
            problems.append(
                f"{name}: {int(np.sum(diff > 0))} values differ, by up to {diff.max():.3g}"
            )
    # The regimes differ (else the check would not cover the simulator's obstacles).
    if np.array_equal(got["simulator_mean"], got["lidar_mean"]):
        problems.append("the simulator and lidar regimes planned alike")
    return problems


def fresh_shell() -> dict[str, str]:
    """The environment of a child process as a fresh shell on the CPU has it: no XLA flags and
    none of the project's switches (the pin's off switch, the cache's, a multi-host launch's)."""
    env = {k: v for k, v in os.environ.items() if k != "XLA_FLAGS" and not k.startswith("RAYTOLD_")}
    return {**env, "JAX_PLATFORMS": "cpu"}


# Slow: the one check that must compile with XLA's optimisations on, as results are made, so it
# runs with the long tests (``make test-slow``), which compile that way too.
@pytest.mark.slow
@pytest.mark.skipif(not CKPT.exists(), reason="needs the shipped checkpoint")
def test_a_short_closed_loop_is_bit_identical_to_the_committed_fixture():
    done = subprocess.run(
        [sys.executable, __file__, "--check"], capture_output=True, text=True, env=fresh_shell()
    )
    assert done.returncode == 0, done.stdout + done.stderr


# Slow too: a whole committed Table II row made again, as a user's `make eval` makes it (a fresh
# process, optimised, under the pin), on whatever CPU runs the suite. MPPI in the paper's regime
# (the baseline of the headline table) and, in the lidar regime, MPPI seeded by the policy
# prior, whose encoder and policy run at every step: the two rows of the table that take least
# time (about a minute each on 2 cores).
@pytest.mark.slow
@pytest.mark.parametrize(("method", "perception"), [("mppi", "simulator"), ("seeded", "lidar")])
def test_a_committed_paper_row_is_made_again_episode_for_episode(method, perception, tmp_path):
    root = Path(__file__).parents[1]
    command = [sys.executable, "-m", "raytold_jax.evaluate", "--method", method]
    command += ["--suite", "paper", "--perception", perception, "--results", str(tmp_path)]
    done = subprocess.run(command, capture_output=True, text=True, env=fresh_shell(), cwd=root)
    assert done.returncode == 0, done.stdout + done.stderr
    (new,) = (tmp_path / perception / "paper").glob(f"{method}*.json")
    committed = root / "results" / perception / "paper" / new.name
    check = reproduction(json.loads(new.read_text()), json.loads(committed.read_text()))
    assert check["differs_in"] == [] and check["same_record"], check
    assert check["identical"] == check["episodes"] == 100, check
    assert f"Reproduced results/{perception}/paper/{new.name}: all 100 episodes" in done.stdout


if __name__ == "__main__" and sys.argv[1:] == ["--check"]:
    pin_xla_cpu()
    found = compare_with_fixture()
    print("\n".join(found) if found else f"bit-identical to {FIXTURE}")
    sys.exit(1 if found else 0)


if __name__ == "__main__" and sys.argv[1:] == ["--write"]:
    pin_xla_cpu()
    FIXTURE.parent.mkdir(exist_ok=True)
    np.savez_compressed(FIXTURE, **pinned_traces())
    print(f"wrote {FIXTURE}")
