"""CrowdNav used as a gymnax user would: vmapped and jitted reset and step, spaces, auto-reset.

One jitted program runs the whole rollout and, beside it, the env's own functions on the same
keys (XLA compiles it once; the env is expensive to compile on a small CPU). XLA fuses the two
copies differently, so floats agree to rounding (the LiDAR's float32 ranges, a few 1e-8 m here),
while flags, integers and the auto-reset's choices must agree exactly.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from raytold_jax.env import CrowdNav, EnvParams, reset, step

BATCH = 4
STEPS = 4
# Episodes of three steps, so that the auto-reset happens within the few steps run here.
PARAMS = EnvParams(max_steps=3)


@pytest.fixture(scope="module")
def rollout() -> dict:
    env = CrowdNav()
    obs_space, action_space = env.observation_space(PARAMS), env.action_space(PARAMS)

    @jax.jit
    def run(key: jax.Array) -> dict:
        reset_keys = jax.random.split(key, BATCH)
        obs, state = jax.vmap(env.reset, in_axes=(0, None))(reset_keys, PARAMS)
        first = {
            "obs": obs,
            "env_reset": jax.vmap(reset, in_axes=(0, None))(reset_keys, PARAMS),
            "adapter_reset": (obs, state),
        }

        def one_step(state, key):
            action_key, step_key = jax.random.split(key)
            actions = jax.vmap(action_space.sample)(jax.random.split(action_key, BATCH))
            keys = jax.random.split(step_key, BATCH)
            obs, next_state, reward, done, info = jax.vmap(env.step, in_axes=(0, 0, 0, None))(
                keys, state, actions, PARAMS
            )
            # What env.step should be: the env's step on the first half of each key, its reset
            # on the second where the episode ended.
            halves = jax.vmap(jax.random.split)(keys)
            raw_obs, raw_state, raw_reward, raw_done, _ = jax.vmap(step, in_axes=(0, 0, 0, None))(
                halves[:, 0], state, actions, PARAMS
            )
            reset_obs, reset_state = jax.vmap(reset, in_axes=(0, None))(halves[:, 1], PARAMS)
            expected_state = jax.tree.map(
                lambda r, s: jnp.where(raw_done.reshape((-1,) + (1,) * (s.ndim - 1)), r, s),
                reset_state,
                raw_state,
            )
            out = {
                "actions": actions,
                "actions_in_space": jax.vmap(action_space.contains)(actions),
                "obs": obs,
                "reward": reward,
                "done": done,
                "terminal_obs": info["terminal_obs"],
                "obs_in_space": jax.vmap(obs_space.contains)(obs),
                "terminal_obs_in_space": jax.vmap(obs_space.contains)(info["terminal_obs"]),
                "expected_obs": jnp.where(raw_done[:, None], reset_obs, raw_obs),
                "raw_obs": raw_obs,
                "raw_reward": raw_reward,
                "raw_done": raw_done,
                "is_terminal": jax.vmap(env.is_terminal, in_axes=(0, None))(raw_state, PARAMS),
                "get_obs": jax.vmap(env.get_obs, in_axes=(0, None))(raw_state, PARAMS),
                "state": next_state,
                "expected_state": expected_state,
            }
            return next_state, out

        _, steps = jax.lax.scan(one_step, state, jax.random.split(key, STEPS))
        return {"first": first, "steps": steps}

    return jax.tree.map(np.asarray, run(jax.random.PRNGKey(0)))


def assert_same(a, b) -> None:
    """Equal pytrees: floats to float32 rounding, everything else exactly."""
    leaves_a, tree_a = jax.tree.flatten(a)
    leaves_b, tree_b = jax.tree.flatten(b)
    assert tree_a == tree_b
    for x, y in zip(leaves_a, leaves_b, strict=True):
        assert x.dtype == y.dtype
        if np.issubdtype(x.dtype, np.floating):
            np.testing.assert_allclose(x, y, rtol=1e-5, atol=1e-6)
        else:
            np.testing.assert_array_equal(x, y)


def test_shapes(rollout):
    steps = rollout["steps"]
    assert rollout["first"]["obs"].shape == (BATCH, 186)
    assert steps["obs"].shape == (STEPS, BATCH, 186)
    assert steps["actions"].shape == (STEPS, BATCH, 2)
    assert steps["reward"].shape == steps["done"].shape == (STEPS, BATCH)
    assert steps["done"].dtype == bool and steps["reward"].dtype == np.float32


def test_reset_and_step_are_the_env_functions_with_gymnax_auto_reset(rollout):
    assert_same(rollout["first"]["adapter_reset"], rollout["first"]["env_reset"])
    steps = rollout["steps"]
    assert_same(steps["reward"], steps["raw_reward"])
    np.testing.assert_array_equal(steps["done"], steps["raw_done"])
    assert_same(steps["terminal_obs"], steps["raw_obs"])
    assert_same(steps["obs"], steps["expected_obs"])
    assert_same(steps["state"], steps["expected_state"])
    # The three-step time limit ended every episode at the third step, and step reset them.
    np.testing.assert_array_equal(steps["done"][2], np.ones(BATCH, bool))
    np.testing.assert_array_equal(steps["state"].step_count[2], np.zeros(BATCH, np.int32))
    np.testing.assert_array_equal(steps["state"].step_count[3], np.ones(BATCH, np.int32))


def test_is_terminal_and_get_obs_agree_with_step(rollout):
    steps = rollout["steps"]
    np.testing.assert_array_equal(steps["is_terminal"], steps["raw_done"])
    assert_same(steps["get_obs"], steps["raw_obs"])


def test_spaces_contain_the_observations_and_sampled_actions(rollout):
    steps = rollout["steps"]
    assert steps["actions_in_space"].all()
    assert steps["obs_in_space"].all() and steps["terminal_obs_in_space"].all()
    assert len(np.unique(steps["actions"][..., 0])) == STEPS * BATCH  # fresh draws


def test_spaces_reject_what_lies_outside_them(rollout):
    env = CrowdNav()
    params = env.default_params
    actions = env.action_space(params)
    np.testing.assert_allclose(actions.high, [params.accel_max, params.steer_max])
    np.testing.assert_allclose(actions.low, [-params.accel_max, -params.steer_max])
    assert not bool(actions.contains(jnp.array([params.accel_max * 1.01, 0.0])))
    assert not bool(actions.contains(jnp.zeros(3)))

    observations = env.observation_space(params)
    obs = jnp.asarray(rollout["first"]["obs"][0])
    assert bool(observations.contains(obs))
    assert not bool(observations.contains(obs.at[10].set(-0.1)))  # a negative LiDAR range
    assert not bool(observations.contains(obs.at[10].set(params.lidar_range + 0.1)))
    assert not bool(observations.contains(obs.at[3].set(params.v_max + 1.0)))  # too fast
    assert not bool(observations.contains(obs[:-1]))


def test_names_and_defaults():
    env = CrowdNav()
    assert env.name == "CrowdNav"
    assert env.default_params == EnvParams()
    assert env.num_actions == 2
    assert env.observation_space().shape == (EnvParams().obs_size,)
