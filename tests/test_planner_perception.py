"""The two perception regimes (SPEC §2): where the physics rollouts' obstacles come from."""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from test_planner import hand_made_state

from raytold_jax.env import EnvParams, observe, reset
from raytold_jax.evaluate.runner import run_episodes
from raytold_jax.planner import (
    DEFAULT_INFLATION,
    Hypotheses,
    PlannerConfig,
    hypotheses_from_observation,
    init_plan_state,
    make_plan,
    obstacle_snapshot,
    paper_config,
)
from raytold_jax.planner import observe as plan_observe

PARAMS = EnvParams()
# Tiny planners: the regimes differ only in the obstacles, which any K and H exercise.
TINY = dict(num_samples=32, horizon=8, iterations=2, inflation=0.0)
SIM = PlannerConfig(perception="simulator", **TINY)
LIDAR = PlannerConfig(perception="lidar", **TINY)
KEY = jax.random.PRNGKey(3)

# Ego at (1, 0) heading +x; obstacle A ahead-left and obstacle B straight behind A as the ego
# sees it, so that no beam reaches B (checked in the test); B moves into the ego's path, so it
# becomes the nearest obstacle of the rollouts going ahead.
OCCLUDER = (2.2, 0.6)
HIDDEN = (1.0 + 2.6 * np.cos(np.arctan2(0.6, 1.2)), 2.6 * np.sin(np.arctan2(0.6, 1.2)))
HIDDEN_VELOCITY = (-2.5, -2.0)


@pytest.fixture(scope="module")
def plans():
    return {cfg.perception: jax.jit(make_plan(cfg, PARAMS)) for cfg in (SIM, LIDAR)}


def test_config_validates_perception_and_takes_the_regimes_inflation():
    with pytest.raises(ValueError, match="perception"):
        PlannerConfig(perception="oracle")
    assert PlannerConfig(perception="lidar").inflation == DEFAULT_INFLATION["lidar"]
    assert PlannerConfig(perception="simulator").inflation == DEFAULT_INFLATION["simulator"]
    assert PlannerConfig(perception="simulator", inflation=0.1).inflation == 0.1
    assert PlannerConfig().replace(perception="simulator").inflation == 0.0
    assert paper_config().perception == paper_config(0.1).perception == "simulator"


def test_snapshot_holds_the_crowd_now_and_nothing_of_its_future():
    _, env_state = jax.jit(reset)(KEY, PARAMS)
    snapshot = obstacle_snapshot(env_state)
    assert isinstance(snapshot, Hypotheses)
    assert {f.name for f in dataclasses.fields(snapshot)} == {"centres", "velocities", "valid"}
    np.testing.assert_array_equal(snapshot.centres, env_state.obstacle_pos)
    np.testing.assert_array_equal(snapshot.velocities, env_state.obstacle_vel)
    np.testing.assert_array_equal(snapshot.valid, env_state.active)
    # Another crowd future (waypoints, preferred speeds) leaves the snapshot unchanged.
    other = env_state.replace(
        waypoints=env_state.waypoints + 3.0, obstacle_pref_speed=env_state.obstacle_pref_speed * 2
    )
    for a, b in zip(
        jax.tree.leaves(snapshot), jax.tree.leaves(obstacle_snapshot(other)), strict=True
    ):
        np.testing.assert_array_equal(a, b)


def test_a_snapshot_equal_to_the_scans_hypotheses_plans_as_the_lidar_regime(plans):
    env_state = hand_made_state([(3.0, 0.3), (4.0, -0.8), (6.0, 1.0)], velocities=[(0.0, -0.3)] * 3)
    obs = observe(env_state, PARAMS)
    lidar_state = init_plan_state(obs, LIDAR)
    sim_state = init_plan_state(obs, SIM, env_state).replace(
        obstacles=hypotheses_from_observation(obs, PARAMS)
    )
    lidar_action, lidar_next = plans["lidar"](None, lidar_state, KEY)
    sim_action, sim_next = plans["simulator"](None, sim_state, KEY)
    np.testing.assert_array_equal(lidar_action, sim_action)
    np.testing.assert_array_equal(lidar_next.mean, sim_next.mean)


def test_a_hidden_obstacle_changes_the_simulator_plan_only(plans):
    seen_only = hand_made_state([OCCLUDER])
    with_hidden = hand_made_state([OCCLUDER, HIDDEN], velocities=[(0.0, 0.0), HIDDEN_VELOCITY])
    obs = observe(seen_only, PARAMS)
    # B is occluded: the scan, hence the observation, is the same with and without it.
    np.testing.assert_array_equal(obs, observe(with_hidden, PARAMS))
    lidar = [plans["lidar"](None, init_plan_state(obs, LIDAR), KEY) for _ in (0, 1)]
    np.testing.assert_array_equal(lidar[0][1].mean, lidar[1][1].mean)
    sim = [
        plans["simulator"](None, init_plan_state(obs, SIM, state), KEY)
        for state in (seen_only, with_hidden)
    ]
    assert not np.array_equal(sim[0][1].mean, sim[1][1].mean)


def test_mixing_the_regimes_is_refused(plans):
    env_state = hand_made_state([(3.0, 0.3)])
    obs = observe(env_state, PARAMS)
    with pytest.raises(ValueError, match="simulator"):
        init_plan_state(obs, SIM)
    with pytest.raises(ValueError, match="lidar"):
        init_plan_state(obs, LIDAR, env_state)
    with pytest.raises(ValueError, match="no obstacle snapshot"):
        plans["simulator"](None, init_plan_state(obs, LIDAR), KEY)
    with pytest.raises(ValueError, match="an obstacle snapshot"):
        plans["lidar"](None, init_plan_state(obs, SIM, env_state), KEY)
    with pytest.raises(ValueError, match="stale"):
        plan_observe(init_plan_state(obs, SIM, env_state), obs)


def test_observe_refreshes_the_snapshot_and_a_bad_snapshot_brakes(plans):
    start = hand_made_state([(3.0, 0.3)])
    moved = hand_made_state([(5.0, -1.0)])
    state = plan_observe(
        init_plan_state(observe(start, PARAMS), SIM, start), observe(moved, PARAMS), moved
    )
    np.testing.assert_array_equal(state.obstacles.centres, moved.obstacle_pos)
    bad = state.replace(
        obstacles=state.obstacles.replace(centres=state.obstacles.centres.at[0, 0].set(jnp.nan))
    )
    action, after = plans["simulator"](None, bad, KEY)
    assert np.all(np.isfinite(action)) and float(action[1]) == 0.0
    np.testing.assert_array_equal(after.mean, bad.mean)


def test_the_runner_drives_the_simulator_regime():
    """run_episodes refreshes the snapshot from each new env state (observe with env_state)."""
    short = EnvParams(max_steps=20)
    result = run_episodes(
        make_plan(SIM, short),
        None,
        [100_000, 100_001],
        short,
        horizon=SIM.horizon,
        chunk=10,
        progress=False,
        perception="simulator",
    )
    assert set(result["outcome"]) <= {"success", "collision", "out_of_bounds", "timeout"}
    assert np.all(result["steps"] <= 20) and np.all(result["path_length"] > 0)
