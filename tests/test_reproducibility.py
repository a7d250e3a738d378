"""Results that reproduce on any x86-64 CPU (SPEC §5): the XLA:CPU pin, result records, and a
short closed loop compared bit for bit with a committed fixture.

The fixture was made under the pinned flags (``tests/conftest.py`` pins them for the whole
suite); regenerate it, only after a change that is meant to move floats, with

    python tests/test_reproducibility.py --write
"""

from __future__ import annotations

import os
import sys
from pathlib import Path

import numpy as np
import pytest

from raytold_jax.evaluate.runner import closed_loop_trace
from raytold_jax.evaluate.table import comparable, render_table
from raytold_jax.planner import PlannerConfig, make_plan
from raytold_jax.reproducibility import (
    PINNED_XLA_FLAGS,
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


def test_the_suite_runs_pinned_and_pinning_again_is_harmless():
    assert set(PINNED_XLA_FLAGS) <= set(os.environ["XLA_FLAGS"].split())
    assert pin_xla_cpu() == os.environ["XLA_FLAGS"]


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


@pytest.mark.skipif(not CKPT.exists(), reason="needs the shipped checkpoint")
def test_a_short_closed_loop_is_bit_identical_to_the_committed_fixture():
    expected = np.load(FIXTURE)
    got = pinned_traces()
    assert set(got) == set(expected.files)
    for name, value in got.items():
        np.testing.assert_array_equal(value, expected[name], err_msg=name, strict=True)
    # The regimes differ (else the check would not cover the simulator's obstacles).
    assert not np.array_equal(got["simulator_mean"], got["lidar_mean"])


if __name__ == "__main__" and sys.argv[1:] == ["--write"]:
    pin_xla_cpu()
    FIXTURE.parent.mkdir(exist_ok=True)
    np.savez_compressed(FIXTURE, **pinned_traces())
    print(f"wrote {FIXTURE}")
