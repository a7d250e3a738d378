"""Evaluation harness (issue 3): exact metrics, intervals, paired tests, the table, seeding."""

from __future__ import annotations

import importlib.util
import json
import math
from pathlib import Path

import jax.numpy as jnp
import numpy as np
import pytest

from raytold_jax.env import EnvParams
from raytold_jax.evaluate.cli import reproduction_line
from raytold_jax.evaluate.metrics import summarize
from raytold_jax.evaluate.runner import closed_loop_trace, run_episodes, start_scenarios
from raytold_jax.evaluate.stats import mcnemar_exact, paired_difference_over_seeds, wilson_interval
from raytold_jax.evaluate.suites import calibration_seeds, parse_seeds
from raytold_jax.evaluate.table import load_results, render_table, reproduction, write_table
from raytold_jax.planner import PlannerConfig, make_plan
from raytold_jax.reproducibility import provenance


def hand_made_episodes():
    return {
        "seed": np.arange(5),
        "outcome": np.array(["success", "collision", "success", "timeout", "out_of_bounds"]),
        "steps": np.array([100, 40, 80, 300, 20]),
        "min_clearance": np.array([0.5, 0.05, 0.3, 1.0, 0.9]),
        "mean_clearance": np.array([1.0, 0.6, 0.8, 2.0, 1.5]),
        "path_length": np.array([19.0, 5.0, 21.0, 9.0, 4.0]),
    }


def test_summarize_is_exact():
    m = summarize(hand_made_episodes(), dt=0.1)
    assert m["episodes"] == 5
    assert m["success"]["count"] == 2 and m["success"]["rate"] == pytest.approx(0.4)
    assert m["collision"]["rate"] == pytest.approx(0.2)
    assert m["timeout"]["rate"] == pytest.approx(0.2)
    assert m["out_of_bounds"]["rate"] == pytest.approx(0.2)
    assert m["safety_margin"] == pytest.approx(np.mean([0.5, 0.05, 0.3, 1.0, 0.9]))
    assert m["mean_clearance"] == pytest.approx(np.mean([1.0, 0.6, 0.8, 2.0, 1.5]))
    assert m["time_to_goal"] == pytest.approx(9.0)  # (100 + 80) / 2 steps of 0.1 s
    assert m["path_length"] == pytest.approx(20.0)
    assert m["success"]["ci95"] == pytest.approx(list(wilson_interval(2, 5)))


def test_summarize_rejects_unknown_outcomes():
    episodes = hand_made_episodes()
    episodes["outcome"][0] = "crashed"
    with pytest.raises(ValueError, match="unknown outcomes"):
        summarize(episodes)


def test_summarize_leaves_out_episodes_without_obstacles():
    episodes = hand_made_episodes()
    episodes["min_clearance"] = np.array([0.5, np.inf, 0.3, np.inf, 0.9])
    episodes["mean_clearance"] = np.array([1.0, np.inf, 0.8, np.inf, 1.5])
    m = summarize(episodes)
    assert m["episodes_without_obstacles"] == 2
    assert m["safety_margin"] == pytest.approx(np.mean([0.5, 0.3, 0.9]))
    assert m["mean_clearance"] == pytest.approx(np.mean([1.0, 0.8, 1.5]))
    assert "episodes_without_obstacles" not in summarize(hand_made_episodes())
    episodes["min_clearance"] = episodes["mean_clearance"] = np.full(5, np.inf)
    m = summarize(episodes)
    assert m["safety_margin"] is None and m["mean_clearance"] is None
    episodes["min_clearance"] = np.array([0.5, np.nan, 0.3, 1.0, 0.9])
    with pytest.raises(ValueError, match=r"NaN clearance in episodes \[1\]"):
        summarize(episodes)


def test_an_arena_without_obstacles_gives_strict_json_and_a_table(tmp_path):
    from raytold_jax.evaluate.cli import Method, evaluate

    params = EnvParams(n_obstacles_min=0, n_obstacles_max=0, max_steps=20)
    cfg = PlannerConfig(num_samples=16, horizon=5, iterations=1)
    method = Method("mppi", "MPPI (tiny)", make_plan(cfg, params), None, cfg, None)
    result = evaluate(method, [0, 1], tmp_path, params, partial_root=None)
    assert result["metrics"]["safety_margin"] is None
    assert result["metrics"]["episodes_without_obstacles"] == 2

    def refuse(constant):
        raise ValueError(f"not JSON: {constant}")

    saved = json.loads((tmp_path / "mppi.json").read_text(), parse_constant=refuse)
    assert saved["episodes"]["min_clearance"] == [None, None]
    # Read back (as experiments/subset_results.py does), the episodes summarize the same.
    again = summarize({k: np.asarray(v) for k, v in saved["episodes"].items()}, params.dt)
    assert again["safety_margin"] is None and again["episodes_without_obstacles"] == 2
    row = next(line for line in (tmp_path / "table.md").read_text().splitlines() if "tiny" in line)
    assert "| - |" in row and "inf" not in row


def test_wilson_interval_known_values():
    low, high = wilson_interval(5, 10)
    assert low == pytest.approx(0.2366, abs=1e-4) and high == pytest.approx(0.7634, abs=1e-4)
    low, high = wilson_interval(0, 100)
    assert low == 0.0 and high == pytest.approx(0.0370, abs=1e-4)  # exactly 0 at no successes
    assert wilson_interval(100, 100)[1] == 1.0
    low, high = wilson_interval(89, 100)
    assert low == pytest.approx(0.8137, abs=1e-3) and high == pytest.approx(0.9375, abs=1e-3)
    with pytest.raises(ValueError):
        wilson_interval(3, 2)


def test_mcnemar_exact_matches_binomial():
    a = np.array([True] * 8 + [False] * 2 + [True] * 5)
    b = np.array([False] * 8 + [True] * 2 + [True] * 5)
    test = mcnemar_exact(a, b)
    assert (test["a_only"], test["b_only"]) == (8, 2)
    expected = 2 * sum(math.comb(10, i) for i in range(3)) / 2**10
    assert test["p_value"] == pytest.approx(expected)
    assert mcnemar_exact(a, a)["p_value"] == 1.0


def test_paired_difference_over_seeds():
    # Scenario 0: both models win, baseline fails (+1); 1: one of two wins, baseline fails (+0.5);
    # 2: one of two wins, baseline wins (-0.5); 3: a tie at 0; 4: both fail, baseline wins (-1).
    models = np.array([[1, 1, 1, 1, 0], [1, 0, 0, 1, 0]], bool)
    baseline = np.array([0, 0, 1, 1, 1], bool)
    d = np.array([1.0, 0.5, -0.5, 0.0, -1.0])
    test = paired_difference_over_seeds(models, baseline)
    stderr = d.std(ddof=1) / np.sqrt(5)
    assert test["mean_difference"] == pytest.approx(d.mean())
    assert test["ci95"] == pytest.approx((d.mean() - 1.96 * stderr, d.mean() + 1.96 * stderr), 1e-3)
    assert test["p_value"] == pytest.approx(1.0)  # mean 0
    # A recipe better on 30 of 100 scenarios and worse on 10: z = 0.2 / sqrt(0.4 - 0.04) * 10.
    better = np.array([1] * 30 + [0] * 10 + [1] * 60, bool)
    base = np.array([0] * 30 + [1] * 10 + [1] * 60, bool)
    z = 0.2 / (np.sqrt((0.4 - 0.04) * 100 / 99) / 10)
    expected = math.erfc(z / math.sqrt(2))
    assert paired_difference_over_seeds(better, base)["p_value"] == pytest.approx(expected)
    assert expected < mcnemar_exact(better, base)["p_value"] * 1.5  # the same evidence, roughly
    with pytest.raises(ValueError, match="baseline"):
        paired_difference_over_seeds(models, baseline[:4])


def test_paired_difference_over_seeds_counts_the_spread_between_models():
    # Three models on 10 scenarios, the baseline winning 5: the models win 7, 6 and 8, so their
    # own differences are +0.2, +0.1, +0.3 (mean 0.2, sd 0.1, standard error 0.1 / sqrt 3).
    baseline = np.array([1] * 5 + [0] * 5, bool)
    models = np.array(
        [[1] * 7 + [0] * 3, [1] * 6 + [0] * 4, [1] * 8 + [0] * 2],
        bool,
    )
    test = paired_difference_over_seeds(models, baseline)
    t_score = 0.2 / (0.1 / math.sqrt(3))  # 3.46 on 2 degrees of freedom
    # Two-sided Student t with 2 dof in closed form: p = 1 - t / sqrt(t^2 + 2).
    assert test["models_t_p_value"] == pytest.approx(1 - t_score / math.sqrt(t_score**2 + 2))
    scenario_stderr = float((models.mean(axis=0) - baseline).std(ddof=1)) / math.sqrt(10)
    both = math.hypot(scenario_stderr, 0.1 / math.sqrt(3))
    assert test["both_sources_p_value"] == pytest.approx(math.erfc(0.2 / both / math.sqrt(2)))
    assert test["both_sources_p_value"] > max(test["p_value"], test["models_t_p_value"])
    single = paired_difference_over_seeds(models[:1], baseline)
    assert single["models_t_p_value"] is None and single["both_sources_p_value"] is None


def test_training_seed_spread_script_pairs_rows_by_scenario(tmp_path):
    spec = importlib.util.spec_from_file_location(
        "training_seed_spread",
        Path(__file__).resolve().parents[1] / "experiments" / "training_seed_spread.py",
    )
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)

    def write(name, seeds, outcomes):
        path = tmp_path / f"{name}.json"
        path.write_text(json.dumps({"episodes": {"seed": seeds, "outcome": outcomes}}))
        return str(path)

    s, c = "success", "collision"
    base = write("mppi", [0, 1, 2, 3], [c, c, s, s])
    # Listed in another order, and with a scenario the baseline lacks: rows pair by seed.
    one = write("one", [3, 2, 1, 0, 9], [s, c, s, s, s])
    two = write("two", [0, 1, 2, 3], [s, c, s, s])
    out = tmp_path / "spread.md"
    plot = tmp_path / "spread.png"
    module.main(
        ["--baseline", base, "--rows", f"one={one}", f"two={two}", "--out", str(out)]
        + ["--plot", str(plot)]
    )
    assert plot.read_bytes()[:4] == b"\x89PNG"
    summary = json.loads(out.with_suffix(".json").read_text())
    assert summary["scenarios"] == 4 and summary["left_out"] == {"one": 1}
    assert "left out, not in every file: one 1" in out.read_text()
    assert summary["rows"]["one"]["a_only"] == 2 and summary["rows"]["one"]["b_only"] == 1
    assert summary["rows"]["two"]["a_only"] == 1 and summary["rows"]["two"]["b_only"] == 0
    assert summary["pooled"]["mean_difference"] == pytest.approx((1 + 0.5 - 0.5 + 0) / 4)
    assert "| one | 75.0%" in out.read_text()
    with pytest.raises(SystemExit):
        module.main(["--baseline", base, "--rows", one, "--out", str(out)])


def write_result(folder: Path, name: str, episodes: dict, label: str | None = None) -> None:
    """``folder/<name>.json`` as ``evaluate`` writes it, with this machine's record (so that
    every row written here pairs with every other)."""
    folder.mkdir(exist_ok=True)
    data = {
        "method": name,
        "label": label or name,
        "metrics": summarize(episodes),
        "episodes": {k: np.asarray(v).tolist() for k, v in episodes.items()},
        "provenance": provenance("simulator"),
    }
    (folder / f"{name}.json").write_text(json.dumps(data))


def test_table_matches_json(tmp_path):
    base = hand_made_episodes()
    better = {**base, "outcome": np.array(["success"] * 4 + ["collision"])}
    write_result(tmp_path, "mppi", base, "MPPI (Baseline)")
    write_result(tmp_path, "raytold_a0.1", better, "RAY-TOLD (α=0.1)")
    table = write_table(tmp_path).read_text()
    results = load_results(tmp_path)
    assert list(results) == ["mppi", "raytold_a0.1"]
    rows = [line for line in table.splitlines() if line.startswith("| ") and "---" not in line][1:]
    assert rows[0].startswith("| MPPI (Baseline) | 40.0%")
    cells = [c.strip() for c in rows[1].split("|")[1:-1]]
    assert cells[0] == "RAY-TOLD (α=0.1)"
    assert cells[1].startswith("80.0%")
    assert cells[2] == "+100.00%"  # (0.8 - 0.4) / 0.4
    assert cells[3].startswith("20.0%") and cells[4] == "+0.00%"
    assert cells[7].startswith("0.0%")  # out of bounds
    assert cells[8].startswith("0.0%")  # timeout
    assert cells[10] == "5"
    assert render_table(results) in table


def test_table_borrows_the_reference_baseline(tmp_path):
    """A folder with one method's row (a fresh `make eval`) is paired with the reference
    folder's MPPI row, and the table names where that row came from; a folder with its own
    MPPI row ignores the reference."""
    base = hand_made_episodes()
    better = {**base, "outcome": np.array(["success"] * 4 + ["collision"])}

    reference, fresh = tmp_path / "committed", tmp_path / "fresh"
    write_result(reference, "mppi", base)
    write_result(fresh, "raytold_a0.1", better)
    alone = write_table(fresh).read_text()
    assert "+100.00%" not in alone and "reference row" not in alone
    table = write_table(fresh, reference).read_text()
    assert "| raytold_a0.1 | 80.0% [38, 96] | +100.00%" in table
    assert f"`{reference / 'mppi'}.json`" in table
    assert not (fresh / "mppi.json").exists()
    write_result(fresh, "mppi", better)  # its own baseline now: the reference is not used
    own = write_table(fresh, reference).read_text()
    assert "reference row" not in own and "| raytold_a0.1 | 80.0% [38, 96] | +0.00%" in own


def test_table_improvements_and_mcnemar_pair_by_seed(tmp_path):
    """SPEC §5: Improv. against MPPI is a gain for success and safety margin and a reduction
    for collision; the McNemar test pairs episodes by seed, not by position in the file."""
    s, c, t, o = "success", "collision", "timeout", "out_of_bounds"
    base = {
        **hand_made_episodes(),
        "outcome": np.array([s, c, c, t, o]),
        "min_clearance": np.full(5, 0.2),
    }
    method = {
        **hand_made_episodes(),
        "outcome": np.array([s, s, s, c, o]),
        "min_clearance": np.full(5, 0.4),
    }
    method = {key: value[::-1] for key, value in method.items()}  # seeds 4, 3, 2, 1, 0
    write_result(tmp_path, "mppi", base)
    write_result(tmp_path, "raytold_a0.1", method)
    table = write_table(tmp_path).read_text()
    row = next(line for line in table.splitlines() if line.startswith("| raytold_a0.1 |"))
    cells = [cell.strip() for cell in row.split("|")[1:-1]]
    assert cells[1].startswith("60.0%") and cells[2] == "+200.00%"  # (0.6 - 0.2) / 0.2
    assert cells[3].startswith("20.0%") and cells[4] == "+50.00%"  # (0.4 - 0.2) / 0.4 fewer
    assert cells[5] == "0.40 m" and cells[6] == "+100.00%"  # (0.4 - 0.2) / 0.2
    # By seed, seeds 1 and 2 succeed for the method only and none for MPPI only:
    # p = 2 * (1/2)^2 = 0.5.
    assert cells[9] == "0.5 (2/0)"


def test_a_fresh_row_is_compared_episode_for_episode_with_the_committed_one(tmp_path):
    """`make eval` says whether its row reproduces the committed row of the same run: how many
    episodes are identical in every field and how many outcomes moved; rows of another run
    (settings or seeds) are not compared, and rows of another build are flagged."""
    base = hand_made_episodes()
    committed, fresh = tmp_path / "committed", tmp_path / "fresh"
    write_result(committed, "mppi", base)
    write_result(fresh, "mppi", base)
    row, new = committed / "mppi.json", fresh / "mppi.json"
    check = reproduction(json.loads(new.read_text()), json.loads(row.read_text()))
    assert check == {
        "differs_in": [],
        "episodes": 5,
        "identical": 5,
        "outcomes_differ": 0,
        "same_record": True,
    }
    line = reproduction_line(new, row)
    assert line.startswith(f"Reproduced {row}: all 5 episodes identical")
    assert line.endswith(" device(s)).")

    moved = {**base, "mean_clearance": base["mean_clearance"] + np.array([0, 0, 1e-7, 0, 0])}
    moved["outcome"] = np.array(["success", "success", "success", "timeout", "out_of_bounds"])
    write_result(fresh, "mppi", moved)
    check = reproduction(json.loads(new.read_text()), json.loads(row.read_text()))
    assert (check["identical"], check["outcomes_differ"]) == (3, 1)
    line = reproduction_line(new, row)
    assert line.startswith(f"Differs from {row}: 3 of 5 episodes identical in every field, 1 ")
    assert "not expected" not in line

    data = json.loads(new.read_text())
    data["provenance"]["xla_flags"] = "--xla_cpu_max_isa=SSE4_2"
    new.write_text(json.dumps(data))
    assert reproduction(data, json.loads(row.read_text()))["same_record"] is False
    assert "their XLA flags or jax versions differ" in reproduction_line(new, row)
    data["provenance"] = {**json.loads(row.read_text())["provenance"], "commit": "0123456789ab"}
    new.write_text(json.dumps(data))
    assert "the code changed since that commit" in reproduction_line(new, row)
    old_row = json.loads(row.read_text())
    del old_row["provenance"]  # a row made before the records existed
    row.write_text(json.dumps(old_row))
    assert "no record of how it was made" in reproduction_line(new, row)

    write_result(fresh, "mppi", {k: v[:4] for k, v in base.items()})  # another seed list
    assert reproduction_line(new, row) == f"Not compared with {row}: another run (seeds differ)."
    data = json.loads(row.read_text())
    data["planner_config"] = {"num_samples": 256}
    assert reproduction(data, json.loads(new.read_text()))["differs_in"] == [
        "planner_config",
        "seeds",
    ]
    del data["episodes"]["path_length"]  # a row of another format
    assert reproduction(data, json.loads(new.read_text()))["differs_in"][-1] == "episode fields"


def test_calibration_seeds_refuse_the_suites():
    assert calibration_seeds("100000:100003") == [100000, 100001, 100002]
    for suite_range in ("0:100", "1000:2000", "99999:100001"):
        with pytest.raises(ValueError, match="calibration seeds"):
            calibration_seeds(suite_range)


def test_parse_seeds():
    assert parse_seeds("paper") == list(range(100))
    assert parse_seeds("large")[:2] == [1000, 1001] and len(parse_seeds("large")) == 1000
    assert parse_seeds(None, "5:8") == [5, 6, 7]
    for bad in ("5", "8:5", "a:b"):
        with pytest.raises(ValueError):
            parse_seeds(None, bad)
    with pytest.raises(ValueError, match="unknown suite"):
        parse_seeds("huge")


def test_scenarios_are_paired_across_planners():
    """Same seed, same crowd, whatever the planner does (obstacles ignore the ego)."""
    params = EnvParams(max_steps=20)
    cfg = PlannerConfig(num_samples=16, horizon=5, iterations=1)
    brake_cfg = PlannerConfig(num_samples=16, horizon=5, iterations=1, noise_std=(0.0, 0.0))
    planners = [make_plan(cfg, params), make_plan(brake_cfg, params)]
    runs = [
        run_episodes(p, None, [7, 8], params, horizon=5, chunk=5, record=True, progress=False)
        for p in planners
    ]
    steps = min(runs[0]["obstacles"].shape[0], runs[1]["obstacles"].shape[0])
    live = runs[0]["live"][:steps] & runs[1]["live"][:steps]
    a = runs[0]["obstacles"][:steps][live]
    b = runs[1]["obstacles"][:steps][live]
    np.testing.assert_array_equal(a, b)
    assert not np.array_equal(runs[0]["ego"][:steps], runs[1]["ego"][:steps])
    for run in runs:
        assert set(run["outcome"]) <= {"success", "collision", "out_of_bounds", "timeout"}
        assert np.all(run["steps"] <= 20)


def test_runner_metrics_of_a_full_throttle_drive_and_a_parked_ego():
    """SPEC §5: steps, path length and clearances per episode, from the bicycle model by hand
    (full throttle in an empty arena) and from the start state (parked among frozen obstacles)."""

    def full_throttle(params, state, key):
        return jnp.array([3.0, 0.0]), state

    def parked(params, state, key):
        return jnp.zeros(2), state

    empty = EnvParams(n_obstacles_min=0, n_obstacles_max=0, max_steps=100)
    # Speed after step i is min(0.3 i, 3) and a step moves by the speed before it: 1.35 m in the
    # first 10 steps, then 0.3 m each, so x = 2.35 + 0.3 (n - 10). d_goal < 0.7 needs x > 18.3:
    # n = 64 (x = 18.55; x = 18.25 at n = 63), after 17.55 m.
    drive = run_episodes(full_throttle, None, [0, 1], empty, horizon=5, chunk=10, progress=False)
    assert drive["outcome"].tolist() == ["success", "success"]
    np.testing.assert_array_equal(drive["steps"], [64, 64])
    np.testing.assert_allclose(drive["path_length"], [17.55, 17.55], rtol=1e-5)
    np.testing.assert_array_equal(drive["min_clearance"], [np.inf, np.inf])

    # Zero preferred speed (so zero velocity and a zero speed cap) and no random force: the
    # crowd stays where reset put it, as does the parked ego at (1, 0).
    frozen = EnvParams(pref_speed_min=0.0, pref_speed_max=0.0, random_force_std=0.0, max_steps=20)
    seeds = [0, 1]
    _, start, _ = start_scenarios(seeds, frozen, horizon=5)
    gaps = np.linalg.norm(np.asarray(start.obstacle_pos, np.float64) - [1.0, 0.0], axis=-1) - 0.4
    expected = np.where(np.asarray(start.active), gaps, np.inf).min(axis=1)
    stay = run_episodes(parked, None, seeds, frozen, horizon=5, chunk=10, progress=False)
    assert stay["outcome"].tolist() == ["timeout", "timeout"]
    np.testing.assert_array_equal(stay["steps"], [20, 20])
    np.testing.assert_allclose(stay["min_clearance"], expected, rtol=1e-5)
    np.testing.assert_allclose(stay["mean_clearance"], expected, rtol=1e-5)
    np.testing.assert_array_equal(stay["path_length"], [0.0, 0.0])


# Bit-equality across batch sizes is a property of the code XLA generates for results: under
# `make test`'s --xla-fast-compile flags the gathered batch rounds clearances apart in the last
# bits, so this check runs with the optimised programs, in `make test-slow`.
@pytest.mark.slow
def test_compacting_finished_episodes_changes_nothing():
    """Gathering the stragglers into a smaller batch gives the same episodes as the full batch."""
    params = EnvParams(max_steps=60)
    plan = make_plan(PlannerConfig(num_samples=16, horizon=5, iterations=1), params)
    seeds = list(range(40))
    compacted = run_episodes(plan, None, seeds, params, horizon=5, progress=False)
    full = run_episodes(plan, None, seeds, params, horizon=5, progress=False, record=True)
    assert len(set(compacted["steps"].tolist())) > 4  # episodes end at many different times
    for key in ("outcome", "steps", "min_clearance", "mean_clearance", "path_length"):
        np.testing.assert_array_equal(compacted[key], full[key])


def test_closed_loop_trace_agrees_with_run_episodes():
    """The step-by-step trace replays the same episodes as the harness, and its returns add up."""
    params = EnvParams(max_steps=40)
    plan = make_plan(PlannerConfig(num_samples=16, horizon=5, iterations=1), params)
    seeds = [3, 4, 5]
    episodes = run_episodes(plan, None, seeds, params, horizon=5, progress=False)
    trace = closed_loop_trace(plan, None, seeds, params, horizon=5)
    assert trace["obs"].shape == (40, 3, 186)
    # The recorded warm start is the previous call's plan: zero at first, then what it chose.
    assert trace["mean"].shape == (40, 3, 5, 2)
    np.testing.assert_array_equal(trace["mean"][0], 0.0)
    assert np.abs(trace["mean"][1]).max() > 0
    np.testing.assert_array_equal(trace["live"].sum(axis=0), episodes["steps"])
    # live is True up to and including each episode's last step, then False for good.
    assert np.all(trace["live"][1:] <= trace["live"][:-1])
    ended_by_termination = (trace["live"] & trace["terminated"]).any(axis=0)
    np.testing.assert_array_equal(ended_by_termination, episodes["outcome"] != "timeout")
    np.testing.assert_allclose(
        trace["clearance"].min(axis=0, where=trace["live"], initial=np.inf),
        episodes["min_clearance"],
        rtol=1e-4,  # two programs may round the last bits apart (2e-5 under --xla-fast-compile)
    )


def test_build_method_names_and_configs():
    from raytold_jax.evaluate.cli import build_method

    expected = {
        ("mppi", 0.0): ("mppi", "mppi", 0.0, True),
        ("raytold", 0.1): ("raytold_a0.1", "raytold", 0.1, True),
        ("seeded", 0.1): ("seeded_a0.1", "raytold", 0.1, False),
        ("policy", 0.0): ("policy", "policy", 0.0, True),
    }
    for (method, alpha), (name, planner, cfg_alpha, uses_value) in expected.items():
        built = build_method(method, alpha)
        assert built.name == name and built.config.method == planner
        assert built.config.alpha == cfg_alpha
        assert built.config.use_terminal_value is uses_value
    with pytest.raises(ValueError, match="unknown method"):
        build_method("cem")
    for method in ("mppi", "policy"):
        with pytest.raises(ValueError, match="takes no alpha"):
            build_method(method, 0.2)
    with pytest.raises(ValueError, match="unknown perception"):
        build_method("raytold", perception="sim")
    with pytest.raises(ValueError, match="alpha > 0"):
        build_method("seeded", 0.0)
    scaled = build_method("raytold", 0.1, value_scale=1.5)
    assert scaled.name == "raytold_a0.1_vs1.5" and scaled.config.value_scale == 1.5
    assert "value ×1.5" in scaled.label
    with pytest.raises(ValueError, match="value_scale"):
        build_method("seeded", 0.1, value_scale=1.5)
    with pytest.raises(ValueError, match="value_scale"):
        build_method("mppi", value_scale=1.5)
    with pytest.raises(ValueError, match="unknown method"):
        build_method("cem", value_scale=1.5)
    # Each regime loads the model chosen for it unless told otherwise.
    assert build_method("raytold", 0.1).ckpt == "checkpoints/raytold_cpu_sim"
    assert build_method("raytold", 0.1, perception="lidar").ckpt == "checkpoints/raytold_cpu"
    assert build_method("policy", ckpt="checkpoints/raytold_cpu").ckpt == "checkpoints/raytold_cpu"


def test_method_order_puts_variants_beside_their_alpha():
    from raytold_jax.evaluate.table import method_order

    names = ["policy", "raytold_a0.2", "raytold_a0.1_vs1.5", "mppi", "raytold_a0.1", "raytold_a0"]
    assert sorted(names, key=method_order) == [
        "mppi",
        "raytold_a0",
        "raytold_a0.1",
        "raytold_a0.1_vs1.5",
        "raytold_a0.2",
        "policy",
    ]


def test_the_package_exports_its_tools():
    import raytold_jax.evaluate as evaluate

    for name in evaluate.__all__:
        assert callable(getattr(evaluate, name)) or name == "SUITES", name
    assert evaluate.SUITES["paper"] == (0, 100)
