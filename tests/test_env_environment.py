"""Episodes: reset/step/step_autoreset, outcomes, determinism, jit and vmap (SPEC §1)."""

from __future__ import annotations

from collections.abc import Callable

import chex
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from raytold_jax.env import OUTCOMES, EnvParams, EnvState, observe

N_ENVS = 256


def random_actions(key: jax.Array, shape: tuple[int, ...], params: EnvParams) -> jax.Array:
    """Uniform actions over the box, (*shape, 2)."""
    bound = jnp.array([params.accel_max, params.steer_max])
    return jax.random.uniform(key, (*shape, 2), minval=-bound, maxval=bound)


def run_episode(
    state: EnvState, key: jax.Array, n: int, params: EnvParams, jit_step: Callable
) -> list:
    """``n`` random-action steps from ``state``; every step's output, as NumPy pytrees."""
    act_key, step_key = jax.random.split(key)
    out = []
    actions = random_actions(act_key, (n,), params)
    for k, a in zip(jax.random.split(step_key, n), actions, strict=True):
        res = jit_step(k, state, a, params)
        state = res[1]
        out.append(res)
    return jax.tree.map(np.asarray, out)


def test_jit_vmap_over_256_envs(params, arenas, jit_vstep):
    keys = jax.random.split(jax.random.PRNGKey(0), N_ENVS)
    obs, state = arenas
    chex.assert_shape(obs, (N_ENVS, 186))
    chex.assert_tree_all_finite(obs)
    chex.assert_shape(state.obstacle_pos, (N_ENVS, 60, 2))
    actions = random_actions(jax.random.PRNGKey(1), (N_ENVS,), params)
    obs, state, reward, done, info = jit_vstep(keys, state, actions, params)
    chex.assert_shape(obs, (N_ENVS, 186))
    chex.assert_shape([reward, done, info["collision"], info["clearance"]], (N_ENVS,))
    chex.assert_tree_all_finite((obs, reward, state.ego, state.obstacle_pos))
    assert done.dtype == jnp.bool_
    np.testing.assert_array_equal(np.asarray(state.step_count), 1)
    # Different keys, different arenas.
    assert len({tuple(np.asarray(o).round(4)) for o in obs[:, 6:66]}) == N_ENVS


def test_same_key_same_episode_bitwise(params, arenas, jit_vreset, jit_step, helpers):
    # Reset: the same keys give bitwise the same arenas and observations.
    keys = jax.random.split(jax.random.PRNGKey(2024), 256)  # the keys ``arenas`` was built from
    chex.assert_trees_all_equal(jit_vreset(keys, params), arenas)
    # Steps: the same start and keys give bitwise the same episode, every step.
    start = helpers.take(arenas[1], 7)
    a = run_episode(start, jax.random.PRNGKey(7), 40, params, jit_step)
    b = run_episode(start, jax.random.PRNGKey(7), 40, params, jit_step)
    chex.assert_trees_all_equal(a, b)
    # Different keys: different arenas, different episodes.
    other = helpers.take(arenas[1], 8)
    assert not np.array_equal(np.asarray(start.obstacle_pos), np.asarray(other.obstacle_pos))
    c = run_episode(other, jax.random.PRNGKey(8), 40, params, jit_step)
    assert not np.array_equal(a[-1][0], c[-1][0])
    # The same arena under other step keys: the crowd's random force comes from the key.
    _, s1, *_ = jit_step(jax.random.PRNGKey(1), start, jnp.zeros(2), params)
    _, s2, *_ = jit_step(jax.random.PRNGKey(2), start, jnp.zeros(2), params)
    assert not np.array_equal(np.asarray(s1.obstacle_pos), np.asarray(s2.obstacle_pos))


GROUPS = ("crowd, forward", "crowd, reverse", "empty, straight", "empty, parked")


@pytest.fixture(scope="module")
def finished_episodes(params, arenas, jit_vstep):
    """256 episodes run to their end (at most 300 steps), outcome flags at every step.

    Four groups of 64, chosen so that every outcome occurs: random driving with a forward / a
    reverse bias through the crowd (collisions, leaving the arena), straight driving through an
    emptied arena (success) and standing still in one (timeout).
    """
    group = np.repeat(np.arange(4), N_ENVS // 4)
    state = arenas[1]
    empty = jnp.asarray(group >= 2)
    state = state.replace(active=state.active & ~empty[:, None])
    # All actions and keys drawn up front: one dispatch each instead of several per step.
    T = params.max_steps
    bias = np.select([group == 0, group == 1], [1.5, -1.5], 0.0)
    actions = np.array(random_actions(jax.random.PRNGKey(12), (T, N_ENVS), params))
    actions[..., 0] += bias
    # Straight group: 1 m/s^2 for 15 steps (to 1.5 m/s), then coast, zero steer; parked: zero.
    actions[:, group == 2] = 0.0
    actions[:15, group == 2, 0] = 1.0
    actions[:, group == 3] = 0.0
    keys = np.asarray(jax.random.split(jax.random.PRNGKey(13), T * N_ENVS)).reshape(T, N_ENVS, -1)
    alive = np.ones(N_ENVS, bool)
    records = []
    for t in range(T):
        a = actions[t]
        ks = keys[t]
        _, state, _, done, info = jit_vstep(ks, state, a, params)
        rec = {name: np.asarray(info[name]) for name in (*OUTCOMES, "terminated", "truncated")}
        rec.update(alive=alive, done=np.asarray(done), step_count=np.asarray(state.step_count))
        records.append(rec)
        alive = alive & ~rec["done"]
        if not alive.any():
            break
    rec = {k: np.stack([r[k] for r in records]) for k in records[0]}
    rec["flags"] = np.stack([rec[name] for name in OUTCOMES], axis=-1)
    rec["group"] = group
    return rec


def test_every_episode_ends_with_exactly_one_outcome(finished_episodes, params):
    rec = finished_episodes
    alive, done, flags = rec["alive"], rec["done"], rec["flags"]
    # Every episode ends within max_steps, and ends once (the first done while alive).
    ended = alive & done
    np.testing.assert_array_equal(ended.sum(axis=0), 1)
    # At the end step exactly one outcome holds; before it none does.
    np.testing.assert_array_equal(flags[ended].sum(axis=-1), 1)
    np.testing.assert_array_equal(flags[alive & ~done], False)
    # done == any outcome at every step (also after the end: step itself does not reset).
    np.testing.assert_array_equal(done, flags.any(axis=-1))
    np.testing.assert_array_equal(rec["terminated"], flags[..., :3].any(axis=-1))
    np.testing.assert_array_equal(rec["truncated"], flags[..., 3])
    np.testing.assert_array_equal(flags[..., :3].sum(-1) <= 1, True)
    # Each group produced the outcome it was built for (and all four occurred).
    end_step = ended.argmax(axis=0)
    outcome = flags[end_step, np.arange(flags.shape[1])].argmax(axis=-1)
    per_group = {
        name: np.bincount(outcome[rec["group"] == g], minlength=4) for g, name in enumerate(GROUPS)
    }
    assert per_group["crowd, forward"][1] > 0, per_group  # collisions
    assert per_group["crowd, reverse"][2] > 0, per_group  # out of bounds
    assert per_group["empty, straight"][0] == N_ENVS // 4, per_group  # all succeed
    assert per_group["empty, parked"][3] == N_ENVS // 4, per_group  # all time out
    # Timeouts at exactly step 300; everything else before or at it.
    t_end = rec["step_count"][end_step, np.arange(flags.shape[1])]
    np.testing.assert_array_equal(t_end[outcome == 3], params.max_steps)
    assert np.all(t_end <= params.max_steps)


def test_timeout_at_exactly_max_steps(params, jit_step, helpers):
    """An ego parked at the start in an empty arena times out at step 300, not a step before."""
    state = helpers.empty_state(params, (1.0, 0.0, 0.0, 0.0))
    ends = []
    for t in range(1, params.max_steps + 3):
        _, state, _, done, info = jit_step(jax.random.PRNGKey(t), state, jnp.zeros(2), params)
        if bool(done):
            ends.append(t)
            assert bool(info["timeout"]) and bool(info["truncated"])
            assert not bool(info["terminated"])
    assert ends[0] == params.max_steps == 300
    assert int(state.step_count) == params.max_steps + 2  # step never resets by itself


def _one_step(jit_step, params, state, action=(0.0, 0.0), key=0):
    obs, new, reward, done, info = jit_step(
        jax.random.PRNGKey(key), state, jnp.asarray(action, jnp.float32), params
    )
    return obs, new, reward, bool(done), {k: v for k, v in info.items() if k != "reward_terms"}


def _outcome(info) -> list[str]:
    return [name for name in OUTCOMES if bool(info[name])]


def test_collision_terminates(params, jit_step, helpers):
    s = helpers.with_obstacle(helpers.empty_state(params, (10.0, 0.0, 0.0, 0.0)), 0, (10.45, 0.0))
    _, _, reward, done, info = _one_step(jit_step, params, s)
    assert done and _outcome(info) == ["collision"]
    assert bool(info["terminated"]) and not bool(info["truncated"])
    assert float(info["clearance"]) == pytest.approx(0.05, abs=1e-5)
    assert float(reward) < -100  # the -120 collision term fired
    # 0.1 m is the threshold: a 0.15 m gap is not a collision.
    s = helpers.with_obstacle(helpers.empty_state(params, (10.0, 0.0, 0.0, 0.0)), 0, (10.55, 0.0))
    _, _, _, done, info = _one_step(jit_step, params, s)
    assert not done and _outcome(info) == []


@pytest.mark.parametrize(
    "ego", [(0.05, 0.0, np.pi, 1.0), (19.95, 3.0, 0.0, 1.0), (5.0, -4.95, -np.pi / 2, 1.0)]
)
def test_leaving_the_arena_terminates(params, jit_step, helpers, ego):
    _, new, _, done, info = _one_step(jit_step, params, helpers.empty_state(params, ego))
    assert done and _outcome(info) == ["out_of_bounds"]
    assert bool(info["terminated"]) and not bool(info["truncated"])


def test_reaching_the_goal_terminates(params, jit_step, helpers):
    _, new, reward, done, info = _one_step(
        jit_step, params, helpers.empty_state(params, (18.2, 0.0, 0.0, 1.0))
    )
    assert done and _outcome(info) == ["success"]
    assert bool(info["terminated"]) and not bool(info["truncated"])
    assert float(reward) > 250  # the 300 goal bonus


def test_success_needs_the_goal_within_its_radius(params, jit_step, helpers):
    """SPEC §1: success (and the +300 bonus) when d_goal < 0.7 m, not at 0.71 m."""
    # Parked (speed 0, zero action) in an empty arena: the ego stays where it is.
    _, _, reward, done, info = _one_step(
        jit_step, params, helpers.empty_state(params, (18.29, 0.0, 0.0, 0.0))
    )
    assert not done and _outcome(info) == []  # d_goal = 0.71
    assert float(reward) == pytest.approx(-0.71, abs=1e-5)  # -d_goal alone: no bonus
    _, _, reward, done, info = _one_step(
        jit_step, params, helpers.empty_state(params, (18.31, 0.0, 0.0, 0.0))
    )
    assert done and _outcome(info) == ["success"]  # d_goal = 0.69
    assert float(reward) == pytest.approx(300.0 - 0.69, abs=1e-4)


def test_outcome_priority(params, jit_step, helpers):
    # Collision and out of bounds in the same step: collision.
    s = helpers.with_obstacle(helpers.empty_state(params, (0.05, 0.0, np.pi, 1.0)), 0, (0.4, 0.0))
    _, _, _, done, info = _one_step(jit_step, params, s)
    assert done and _outcome(info) == ["collision"]
    # Collision at the goal: collision.
    s = helpers.with_obstacle(helpers.empty_state(params, (18.6, 0.0, 0.0, 0.0)), 0, (19.05, 0))
    _, _, _, done, info = _one_step(jit_step, params, s)
    assert done and _outcome(info) == ["collision"]
    # Success on the last step: success, a termination, not a truncation.
    s = helpers.empty_state(params, (18.2, 0.0, 0.0, 1.0)).replace(step_count=jnp.int32(299))
    _, _, _, done, info = _one_step(jit_step, params, s)
    assert done and _outcome(info) == ["success"] and not bool(info["truncated"])
    # Collision on the last step likewise.
    s = helpers.with_obstacle(helpers.empty_state(params, (10.0, 0.0, 0.0, 0.0)), 0, (10.45, 0.0))
    _, _, _, done, info = _one_step(jit_step, params, s.replace(step_count=jnp.int32(299)))
    assert done and _outcome(info) == ["collision"] and bool(info["terminated"])
    # Nothing but the clock: timeout, truncated.
    s = helpers.empty_state(params, (10.0, 0.0, 0.0, 0.0)).replace(step_count=jnp.int32(299))
    _, _, _, done, info = _one_step(jit_step, params, s)
    assert done and _outcome(info) == ["timeout"]
    assert bool(info["truncated"]) and not bool(info["terminated"])


@pytest.fixture(scope="module")
def mixed_batch(params, helpers):
    """[crash, running, crash, running]: two episodes that end on the next step, two that do not."""
    crash = helpers.with_obstacle(helpers.empty_state(params, (10.0, 0.0, 0.0, 0.0)), 0, (10.45, 0))
    fine = helpers.empty_state(params, (5.0, 1.0, 0.3, 1.0)).replace(step_count=jnp.int32(17))
    return jax.tree.map(lambda a, b: jnp.stack([a, b, a, b]), crash, fine)


def test_step_autoreset_resets_where_done(params, jit_vautoreset, jit_step, mixed_batch, helpers):
    keys = jax.random.split(jax.random.PRNGKey(5), 4)
    obs, state, reward, done, info = jit_vautoreset(keys, mixed_batch, jnp.zeros((4, 2)), params)
    obs, reward, done, term = (np.asarray(x) for x in (obs, reward, done, info["terminal_obs"]))
    np.testing.assert_array_equal(done, [True, False, True, False])
    np.testing.assert_array_equal(np.asarray(info["collision"]), [True, False, True, False])
    chex.assert_shape([obs, term], (4, 186))
    # Finished episodes: the terminal observation is the one the step reached ...
    assert term[0, 0] == pytest.approx(10.0) and term[0, 6:66].min() == pytest.approx(
        0.05, abs=1e-5
    )
    assert reward[0] < -100  # ... the reward is the finished step's ...
    # ... and the state is a fresh episode, whose observation is returned.
    np.testing.assert_array_equal(np.asarray(state.step_count), [0, 18, 0, 18])
    np.testing.assert_array_equal(np.asarray(state.ego[0]), [1.0, 0.0, 0.0, 0.0])
    assert int(state.active[0].sum()) >= params.n_obstacles_min  # a real new arena
    for i in (0, 2):
        fresh = jax.tree.map(lambda x, i=i: x[i], state)
        np.testing.assert_allclose(obs[i], np.asarray(observe(fresh, params)), atol=1e-4)
    # The two resets drew different arenas (their keys differ).
    assert not np.array_equal(np.asarray(state.obstacle_pos[0]), np.asarray(state.obstacle_pos[2]))
    # Running episodes: no reset; obs == terminal_obs == what plain step gives.
    np.testing.assert_array_equal(obs[1], term[1])
    assert float(state.ego[1, 0]) == pytest.approx(5.0 + np.cos(0.3) * 0.1)
    for i in range(4):
        step_key = jax.random.split(keys[i])[0]
        plain, *_ = jit_step(step_key, helpers.take(mixed_batch, i), jnp.zeros(2), params)
        np.testing.assert_allclose(term[i], np.asarray(plain), atol=1e-4)


def test_autoreset_loop_flags(params, arenas, jit_vautoreset):
    """An auto-resetting run: whenever done, exactly one outcome; otherwise none."""
    state = jax.tree.map(lambda x: x[:4], arenas[1])
    n_done = 0
    T = 100
    actions = np.asarray(random_actions(jax.random.PRNGKey(4), (T, 4), params))
    keys = np.asarray(jax.random.split(jax.random.PRNGKey(5), T * 4)).reshape(T, 4, -1)
    for t in range(T):
        obs, state, reward, done, info = jit_vautoreset(keys[t], state, actions[t], params)
        done = np.asarray(done)
        flags = np.stack([np.asarray(info[name]) for name in OUTCOMES], -1)
        np.testing.assert_array_equal(flags.sum(-1), done.astype(int), err_msg=f"step {t}")
        np.testing.assert_array_equal(np.asarray(state.step_count)[done], 0)
        assert np.isfinite(np.asarray(obs)).all() and np.isfinite(np.asarray(reward)).all()
        n_done += int(done.sum())
    assert n_done > 4  # episodes restarted and finished again


@pytest.mark.parametrize("steer_sign", [1.0, -1.0])
def test_observed_heading_integrates_without_wrapping(params, jit_step, helpers, steer_sign):
    """SPEC §1's theta += v / L tan(delta) dt, unwrapped, over two full circles at full lock in an
    empty arena (radius L = 2.5 m about the arena centre): the observation's heading follows the
    float64 reference although the simulator keeps its own heading in [-pi, pi)."""
    speed, steer = 2.0, steer_sign * params.steer_max
    state = helpers.empty_state(params, (10.0, -steer_sign * params.wheelbase, 0.0, speed))
    reference = 0.0
    seen = []
    for t in range(160):  # 160 * 0.08 rad = 12.8 rad, past two full turns
        obs, state, _, _, _ = jit_step(
            jax.random.PRNGKey(t), state, jnp.array([0.0, steer]), params
        )
        reference += speed / params.wheelbase * np.tan(steer) * params.dt
        seen.append(float(obs[2]))
        assert float(obs[2]) == pytest.approx(reference, abs=1e-4)
    assert abs(seen[-1]) > 4 * np.pi
    assert int(state.heading_turns) == int(steer_sign) * 2
    assert -np.pi <= float(state.ego[2]) < np.pi
    # observe() reports the same heading as step()'s observation.
    assert float(observe(state, params)[2]) == pytest.approx(seen[-1], abs=1e-6)
