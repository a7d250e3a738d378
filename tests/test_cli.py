"""The evaluation command line: one clear line for bad input, and where results go."""

from __future__ import annotations

from pathlib import Path

import pytest
from test_evaluate import hand_made_episodes, write_result

from raytold_jax.env import EnvParams
from raytold_jax.evaluate.cli import (
    COMMITTED_RESULTS,
    DEFAULT_RESULTS,
    Method,
    build_method,
    default_alpha,
    evaluate,
    main,
    results_folder,
)
from raytold_jax.planner import PlannerConfig, make_plan


@pytest.mark.parametrize(
    ("argv", "message"),
    [
        (["--seeds", "abc"], "seeds must look like START:STOP, got 'abc'"),
        (["--seeds", "5:2"], "0 <= START < STOP"),
        (["--ckpt", "/nonexistent/model"], "no model checkpoint at '/nonexistent/model'"),
        (["--method", "seeded", "--alpha", "0"], "method 'seeded' needs alpha > 0"),
        (["--perception", "oracle"], "invalid choice: 'oracle'"),
    ],
)
def test_bad_input_is_one_line_without_a_traceback(argv, message, capsys):
    with pytest.raises(SystemExit) as exit_info:
        main(argv)
    assert exit_info.value.code == 2
    err = capsys.readouterr().err
    last = err.strip().splitlines()[-1]
    assert "error:" in last and message in last and "Traceback" not in err


def test_make_eval_never_writes_the_committed_results():
    assert DEFAULT_RESULTS == "runs/eval" and COMMITTED_RESULTS == "results"
    assert results_folder(DEFAULT_RESULTS, "paper", perception="simulator") == Path(
        "runs/eval/simulator/paper"
    )
    assert results_folder("results", "large", "5000:5100", perception="lidar") == Path(
        "results/lidar/seeds_5000-5100"
    )


def test_an_evaluation_reads_the_reference_folder_and_leaves_it_unchanged(tmp_path):
    """SPEC §5: `make eval` never overwrites the committed reference results, though its
    table borrows their MPPI row."""
    committed, fresh = tmp_path / "committed", tmp_path / "fresh"
    write_result(committed, "mppi", hand_made_episodes())
    before = {path.name: path.read_bytes() for path in committed.iterdir()}
    params = EnvParams(max_steps=20)
    cfg = PlannerConfig(num_samples=16, horizon=5, iterations=1)
    method = Method("mppi_tiny", "MPPI (tiny)", make_plan(cfg, params), None, cfg, None)
    evaluate(method, [0, 1], fresh, params, reference=committed, partial_root=tmp_path / "part")
    after = {path.name: path.read_bytes() for path in committed.iterdir()}
    assert after == before
    assert sorted(path.name for path in fresh.iterdir()) == ["mppi_tiny.json", "table.md"]
    assert f"`{committed / 'mppi'}.json`" in (fresh / "table.md").read_text()  # it was read


def test_default_alpha_is_the_regimes_shipped_one():
    # The simulator regime's alpha was chosen on calibration seeds (docs/raytold_attempts.md,
    # sixteenth round); the ablation rows of Table II keep the paper's 0.1.
    assert default_alpha("raytold", "simulator") == 0.2
    assert default_alpha("raytold", "lidar") == 0.1
    assert default_alpha("seeded", "simulator") == 0.1
    assert default_alpha("latent", "simulator") == 0.1
    assert build_method("raytold").config.alpha == 0.2
    assert build_method("raytold", perception="lidar").name == "raytold_a0.1"
