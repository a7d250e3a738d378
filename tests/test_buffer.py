"""The replay ring buffer (raytold_jax.train.buffer)."""

from __future__ import annotations

import jax
import numpy as np
import pytest

from raytold_jax.train.buffer import ReplayBuffer

N_ENVS, H = 3, 4


def _fill(buffer: ReplayBuffer, steps: int, seed: int = 0):
    """Add ``steps`` rows of synthetic transitions. Each obs is [env, episode, t, global step,
    0...]; episodes end at random (done), some by timeout (done but not terminated)."""
    rng = np.random.default_rng(seed)
    state = buffer.init()
    add = jax.jit(buffer.add)
    episode = np.zeros(N_ENVS, int)
    t = np.zeros(N_ENVS, int)
    for g in range(steps):
        done = rng.random(N_ENVS) < 0.25
        terminated = done & (rng.random(N_ENVS) < 0.5)

        def obs_of(ep, tt, g=g):
            o = np.zeros((N_ENVS, buffer.obs_dim), np.float32)
            o[:, 0], o[:, 1], o[:, 2], o[:, 3] = np.arange(N_ENVS), ep, tt, g
            return o

        obs = obs_of(episode, t)
        # next_obs is what the step reached: same episode, t + 1 (the terminal obs at an end).
        next_obs = obs_of(episode, t + 1)
        state = add(
            state,
            {
                "obs": obs,
                "next_obs": next_obs,
                "action": np.full((N_ENVS, 2), g, np.float32),
                "reward": np.full(N_ENVS, g, np.float32),
                "terminated": terminated,
                "done": done,
            },
        )
        episode = episode + done
        t = np.where(done, 0, t + 1)
    return state


def test_rejects_a_buffer_smaller_than_a_window():
    with pytest.raises(ValueError, match="capacity"):
        ReplayBuffer(capacity=N_ENVS * (H - 1), n_envs=N_ENVS, obs_dim=8, horizon=H)


@pytest.mark.parametrize("steps", [30, 200])  # not yet full / wrapped around several times
def test_windows_never_mix_episodes_and_wrap_correctly(steps):
    buffer = ReplayBuffer(capacity=N_ENVS * 50, n_envs=N_ENVS, obs_dim=8, horizon=H)
    state = _fill(buffer, steps)
    assert int(state.size) == min(steps, 50) and int(state.ptr) == steps % 50
    batch = jax.jit(buffer.sample, static_argnums=2)(state, jax.random.key(1), 512)
    obs, valid = np.asarray(batch["obs"]), np.asarray(batch["valid"])
    assert obs.shape == (H + 1, 512, 8) and batch["action"].shape == (H, 512, 2)
    step0 = obs[0, :, 3]
    # Only the newest rows are sampled, and whole windows fit inside them.
    assert step0.min() >= max(0, steps - 50) and step0.max() <= steps - H
    for k in range(H):
        # Transitions are consecutive in time, across the physical wrap too.
        np.testing.assert_array_equal(batch["reward"][k], step0 + k)
        same_env = obs[k + 1, :, 0] == obs[0, :, 0]
        assert same_env.all()
        same_episode = obs[k + 1, :, 1] == obs[0, :, 1]
        # valid[k] <=> transition k is in the first transition's episode; every valid next obs
        # is that episode's next step.
        np.testing.assert_array_equal(valid[k] > 0, same_episode & (obs[k, :, 1] == obs[0, :, 1]))
        ok = valid[k] > 0
        np.testing.assert_array_equal(obs[k + 1, ok, 2], obs[0, ok, 2] + k + 1)
    # Some windows do run into a new episode (so the mask is exercised) and some do not.
    assert 0 < (valid[-1] == 0).sum() < 512
    # next_action is the action stored one step later (action = global step here), and exists
    # exactly where the transition did not end its episode and that step was written.
    has, env = np.asarray(batch["has_next_action"]) > 0, obs[0, :, 0].astype(int)
    stored_done = np.asarray(state.done)
    for k in range(H):
        g = (step0 + k).astype(int)
        np.testing.assert_array_equal(has[k], ~stored_done[g % buffer.rows, env] & (g + 1 < steps))
        np.testing.assert_array_equal(batch["next_action"][k, has[k], 0], g[has[k]] + 1)
    assert 0 < has.sum() < has.size


def test_terminated_is_stored_apart_from_timeouts():
    buffer = ReplayBuffer(capacity=N_ENVS * 64, n_envs=N_ENVS, obs_dim=8, horizon=1)
    state = _fill(buffer, 64, seed=3)
    done, terminated = np.asarray(state.done), np.asarray(state.terminated)
    assert (terminated <= done).all() and (done & ~terminated).any() and terminated.any()
    batch = buffer.sample(state, jax.random.key(0), 256)
    # The window's flag is the stored one of its row (row = global step here: no wrap yet), so a
    # timeout (done, not terminated) keeps terminated = 0 and its TD target bootstraps.
    row = np.asarray(batch["obs"][0, :, 3]).astype(int)
    env = np.asarray(batch["obs"][0, :, 0]).astype(int)
    np.testing.assert_array_equal(batch["terminated"][0], terminated[row, env])


def test_lookback_fetches_x_t_minus_l_of_the_same_episode_only():
    lookback = 5
    buffer = ReplayBuffer(
        capacity=N_ENVS * 50, n_envs=N_ENVS, obs_dim=8, horizon=H, lookback=lookback
    )
    state = _fill(buffer, 200, seed=2)  # wrapped around several times
    batch = jax.jit(buffer.sample, static_argnums=2)(state, jax.random.key(4), 1024)
    now, then = np.asarray(batch["obs"][0]), np.asarray(batch["lookback_obs"])
    has = np.asarray(batch["has_lookback"]) > 0
    # Where it is given, x_{t-L} is the same env and episode, exactly L steps earlier.
    np.testing.assert_array_equal(then[has, 0], now[has, 0])
    np.testing.assert_array_equal(then[has, 1], now[has, 1])
    np.testing.assert_array_equal(then[has, 2], now[has, 2] - lookback)
    # It is given exactly where the episode had run for L steps and those rows are written.
    oldest_step = 200 - 50
    expected = (now[:, 2] >= lookback) & (now[:, 3] - lookback >= oldest_step)
    np.testing.assert_array_equal(has, expected)
    assert 0 < has.sum() < has.size


def test_rejects_a_lookback_the_buffer_cannot_hold():
    with pytest.raises(ValueError, match="lookback"):
        ReplayBuffer(capacity=N_ENVS * 8, n_envs=N_ENVS, obs_dim=8, horizon=H, lookback=5)
