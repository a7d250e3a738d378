"""Training loop, checkpoints and resume (raytold_jax.train)."""

from __future__ import annotations

import dataclasses
import json

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from raytold_jax.env import EnvParams, reset, step
from raytold_jax.planner import PlannerConfig, init_plan_state
from raytold_jax.told import init_agent, load_params
from raytold_jax.train import loop
from raytold_jax.train.checkpoint import (
    ConfigMismatchError,
    check_config,
    checkpoint_manager,
    restore_checkpoint,
    save_checkpoint,
)
from raytold_jax.train.config import TrainConfig, preset
from raytold_jax.train.envs import init_envs, step_envs


def _leaves_equal(a, b) -> bool:
    la, lb = jax.tree.leaves(a), jax.tree.leaves(b)
    return len(la) == len(lb) and all(
        np.asarray(x).dtype == np.asarray(y).dtype and np.array_equal(x, y)
        for x, y in zip(la, lb, strict=True)
    )


def test_presets_validate_and_name_bad_fields():
    paper = preset("paper")
    assert (paper.n_envs, paper.batch_size, paper.buffer_capacity) == (256, 256, 50_000)
    assert (paper.told.lr, paper.told.latent_dim, paper.told.gamma) == (1e-4, 128, 0.99)
    with pytest.raises(ValueError, match="n_envs"):
        preset("cpu", n_envs=0)
    with pytest.raises(ValueError, match="ckpt_every"):
        preset("smoke", ckpt_every=15)
    gpu = preset("gpu")  # the paper's model, envs and batch sized for one large GPU
    assert (gpu.told.lr, gpu.told.latent_dim) == (paper.told.lr, paper.told.latent_dim)
    assert gpu.n_envs > paper.n_envs and gpu.batch_size > paper.batch_size
    with pytest.raises(ValueError, match="unknown preset"):
        preset("tpu")
    # Nested configs of the wrong kind are refused by name, not left to fail later.
    with pytest.raises(
        TypeError, match="TrainConfig.planner must be of type PlannerConfig or None"
    ):
        preset("smoke", behaviour="planner", planner="raytold")
    with pytest.raises(TypeError, match="TrainConfig.told must be of type TOLDConfig, got dict"):
        preset("smoke", told={"lr": 1e-3})
    with pytest.raises(TypeError, match="TrainConfig.env must be of type EnvParams, got NoneType"):
        preset("smoke", env=None)


def test_checkpoint_save_restore_is_bit_identical(tmp_path, helpers):
    cfg = preset("smoke")
    # Random values in every leaf (Adam moments and counters included), not just zeros.
    agent = helpers.perturbed(init_agent(jax.random.key(0), cfg.told))
    key = jax.random.key(42)
    manager = checkpoint_manager(tmp_path)
    save_checkpoint(manager, cfg, agent, 7, 28, key)
    manager.wait_until_finished()

    restored, step, env_steps, restored_key = restore_checkpoint(manager, cfg)
    assert (step, env_steps) == (7, 28)
    assert _leaves_equal(restored, agent)
    assert jax.tree.structure(restored) == jax.tree.structure(agent)
    np.testing.assert_array_equal(jax.random.key_data(restored_key), jax.random.key_data(key))
    with pytest.raises(FileNotFoundError, match="no checkpoint"):
        restore_checkpoint(checkpoint_manager(tmp_path / "empty"), cfg)
    params, told = load_params(tmp_path)
    assert told == cfg.told and _leaves_equal(params, agent.params)
    # Run length may change on resume; anything else is refused, naming the field.
    restore_checkpoint(manager, dataclasses.replace(cfg, total_steps=999))
    other = dataclasses.replace(cfg, told=dataclasses.replace(cfg.told, lr=5e-4))
    with pytest.raises(ConfigMismatchError, match="told.lr"):
        restore_checkpoint(manager, other)
    manager.close()


def _metrics(run_dir) -> list[dict]:
    return [json.loads(line) for line in (run_dir / loop.METRICS_FILE).read_text().splitlines()]


def test_smoke_trains_end_to_end_then_resumes(tmp_path, capsys):
    cfg = preset("smoke")  # 60 steps: 10 seed steps, logs every 10, checkpoints every 20
    loop.train(dataclasses.replace(cfg, total_steps=40), tmp_path, progress=False)
    rows = _metrics(tmp_path)
    assert [r["step"] for r in rows] == [10, 20, 30, 40]
    assert rows[0]["phase"] == "seed" and rows[-1]["phase"] == "train"
    for key in ("model_loss", "value_loss", "policy_loss", "q_mean", "updates_per_s"):
        assert np.isfinite(rows[-1][key]), key
    assert rows[-1]["env_steps"] == 40 * cfg.n_envs and rows[-1]["updates"] == 30
    assert checkpoint_manager(tmp_path).all_steps() == [20, 40]

    # A run killed after logging step 50 but before checkpointing it: its row is dropped when
    # the next run resumes from step 40 and logs step 50 again.
    with (tmp_path / loop.METRICS_FILE).open("a") as log:
        log.write(json.dumps({**rows[-1], "step": 50}) + "\n")
    # A second run in the same directory resumes from the last checkpoint and goes on counting.
    summary = loop.train(cfg, tmp_path, progress=False)
    assert "resumed from step 40" in capsys.readouterr().out
    assert [r["step"] for r in _metrics(tmp_path)] == [10, 20, 30, 40, 50, 60]
    assert summary["step"] == 60 and summary["updates"] == 50
    assert checkpoint_manager(tmp_path).latest_step() == 60

    # A different configuration is refused before anything is built.
    other = dataclasses.replace(cfg, batch_size=8)
    with pytest.raises(ConfigMismatchError, match="batch_size"):
        loop.train(other, tmp_path, progress=False)


def test_a_config_written_before_a_field_existed_counts_it_at_its_default():
    cfg = preset("smoke")
    stored = json.loads(json.dumps(cfg.to_dict()))
    del stored["told"]["td_bootstrap"], stored["planner_envs"], stored["planner"]
    check_config(stored, cfg)  # older checkpoints resume under the code that added the fields
    with pytest.raises(ConfigMismatchError, match="td_bootstrap"):
        check_config(
            stored, preset("smoke", told=dataclasses.replace(cfg.told, td_bootstrap="behaviour"))
        )
    stored["not_a_field"] = 1
    with pytest.raises(ConfigMismatchError, match="not_a_field"):
        check_config(stored, cfg)


def test_nan_loss_stops_training_and_keeps_the_last_good_checkpoint(tmp_path, monkeypatch):
    real_step = loop._step

    def poisoned(trainer, carry, random_actions, learn):
        carry, metrics = real_step(trainer, carry, random_actions, learn)
        # From the 26th update on (train step 36), the step reports a NaN model loss.
        if int(carry.agent.updates) > 25:
            metrics = {**metrics, "model_loss": jnp.float32(jnp.nan)}
        return carry, metrics

    # Patched around the compiled step (the program the other tests built is reused).
    monkeypatch.setattr(loop, "_step", poisoned)
    with pytest.raises(loop.TrainingDivergedError, match=r"model_loss at step 40.*step 20"):
        loop.train(preset("smoke"), tmp_path, progress=False)
    assert checkpoint_manager(tmp_path).latest_step() == 20
    assert [r["step"] for r in _metrics(tmp_path)] == [10, 20, 30]


def test_planner_behaviour_acts_with_the_model(smoke_model_params):
    """behaviour="planner": the hybrid planner (a tiny one) acts with the model being trained.
    (Only the behaviour is compiled here; the train step calls the same function.)"""
    tiny = PlannerConfig(method="raytold", alpha=0.25, num_samples=16, horizon=4, iterations=1)
    cfg = preset("smoke", behaviour="planner", planner=tiny)
    trainer = loop.make_train(cfg)
    obs, env_state = jax.jit(jax.vmap(reset, in_axes=(0, None)))(
        jax.random.split(jax.random.key(0), 4), cfg.env
    )
    params = smoke_model_params  # cfg.told is the smoke model
    plan_state = init_plan_state(obs, tiny)
    action, plan_state = jax.jit(trainer.behaviour)(
        params, obs, env_state, plan_state, jax.random.key(2)
    )
    assert action.shape == (4, 2) and plan_state.mean.shape == (4, 4, 2)
    assert bool(jnp.all(jnp.isfinite(action))) and float(jnp.max(jnp.abs(action[:, 0]))) <= 3.0
    # The config round-trips through a checkpoint's JSON.
    assert TrainConfig.from_dict(json.loads(json.dumps(cfg.to_dict()))) == cfg

    # planner_envs=2: the planner drives the first 2 envs exactly as above (same keys), the
    # noisy policy the other 2.
    mixed = loop.make_train(dataclasses.replace(cfg, planner_envs=2))
    mixed_action, mixed_state = jax.jit(mixed.behaviour)(
        params, obs, env_state, init_plan_state(obs[:2], tiny), jax.random.key(2)
    )
    assert mixed_state.mean.shape == (2, 4, 2)
    policy_action, _ = jax.jit(loop.make_train(preset("smoke")).behaviour)(
        params, obs, env_state, None, jax.random.key(2)
    )
    assert not np.allclose(mixed_action[:2], policy_action[:2])
    np.testing.assert_array_equal(mixed_action[2:], policy_action[2:])
    with pytest.raises(ValueError, match="planner_envs"):
        dataclasses.replace(cfg, planner_envs=5)
    with pytest.raises(ValueError, match="planner_envs"):
        preset("smoke", planner_envs=2)

    # In the simulator regime the planner reads the planner-driven envs' obstacles.
    sim = tiny.replace(perception="simulator")
    sim_train = loop.make_train(dataclasses.replace(cfg, planner=sim, planner_envs=2))
    sim_state = init_plan_state(obs[:2], sim, sim_train.planner_envs_state(env_state))
    sim_action, sim_state = jax.jit(sim_train.behaviour)(
        params, obs, env_state, sim_state, jax.random.key(2)
    )
    assert sim_state.obstacles.centres.shape == (2, cfg.env.n_slots, 2)
    np.testing.assert_array_equal(sim_action[2:], policy_action[2:])
    assert not np.array_equal(sim_action[:2], mixed_action[:2])


def test_cli_rejects_a_bad_config_before_training(tmp_path, capsys):
    from raytold_jax.train.__main__ import main

    with pytest.raises(SystemExit) as exit_info:
        main(["--preset", "smoke", "--run-dir", str(tmp_path), "--planner-envs", "2"])
    assert exit_info.value.code == 2
    assert "planner_envs needs behaviour 'planner'" in capsys.readouterr().err
    assert not any(tmp_path.iterdir())


def test_reset_pool_autoresets_like_step_autoreset():
    params = EnvParams(max_steps=3)  # every episode times out at its 3rd step
    n, refills = 4, 2

    @jax.jit
    def run(key):
        obs0, state, pool = init_envs(key, n, n, params)

        def one(carry, k):
            state, pool = carry
            obs, state, _, done, info, pool = step_envs(
                k, state, jnp.zeros((n, 2)), pool, params, refills
            )
            return (state, pool), (obs, done, info["terminal_obs"], state.step_count)

        (_, pool), out = jax.lax.scan(one, (state, pool), jax.random.split(key, 3))
        return obs0, pool, out

    obs0, pool, (obs_t, done_t, terminal_t, count_t) = run(jax.random.key(0))
    obs, done, terminal, count = obs_t[-1], done_t[-1], terminal_t[-1], count_t[-1]
    taken, filled = pool.taken, pool.filled
    assert bool(jnp.all(done)) and not bool(jnp.any(done_t[:2]))
    # Each env starts a fresh pooled episode: step 0, the ego back at the start, and a new crowd.
    assert bool(jnp.all(count == 0)) and bool(jnp.all(obs[:, :4] == obs0[:, :4]))
    assert not bool(jnp.any(jnp.all(obs[:, 6:66] == terminal[:, 6:66], axis=-1)))
    assert not bool(jnp.any(jnp.all(obs[:, 6:66] == obs0[:, 6:66], axis=-1)))
    # terminal_obs is where the episode got to: 3 steps from the start at zero throttle.
    assert bool(jnp.all(terminal[:, 0] == obs0[:, 0]))
    assert (int(taken), int(filled)) == (4, 2)  # two slots refilled per step


def test_planner_views_are_the_planners_terminal_observations():
    """planner_view_fraction: the replaced first observations are exactly what RAY-TOLD builds
    at a rollout's end (terminal_observations) from the scan L steps earlier."""
    from raytold_jax.planner import hypotheses_from_observation, terminal_observations

    steps = 6
    cfg = preset("smoke", planner_view_fraction=1.0, planner_view_steps=steps)
    trainer = loop.make_train(cfg)
    assert trainer.buffer.lookback == steps

    # x_t a few steps after x_{t-L}, so that the two differ in ego state (the view must use the
    # ego at t and the hypotheses and goal of x_{t-L}).
    @jax.jit  # one program: run op by op, reset and step would compile every primitive alone
    def drive_a_little(key):
        then, state = jax.vmap(reset, in_axes=(0, None))(jax.random.split(key, 4), cfg.env)
        drive = jax.vmap(step, in_axes=(0, 0, None, None))

        def one(state, step_key):  # a scan: one env step to compile, not four
            now, state, *_ = drive(
                jax.random.split(step_key, 4), state, jnp.array([3.0, 0.3]), cfg.env
            )
            return state, now

        _, now = jax.lax.scan(one, state, jax.random.split(jax.random.key(10), 4))
        return then, now[-1]

    then, now = drive_a_little(jax.random.key(0))
    assert not np.allclose(now[:, :4], then[:, :4])
    window = jnp.broadcast_to(now, (cfg.told.horizon + 1,) + now.shape)
    batch = {"obs": window, "lookback_obs": then, "has_lookback": jnp.array([1.0, 1.0, 0.0, 1.0])}
    viewed, used = jax.jit(trainer.with_planner_views)(batch, jax.random.key(1))
    assert "lookback_obs" not in viewed and float(used) == 0.75
    planner = PlannerConfig(method="raytold", horizon=steps)

    @jax.jit
    @jax.vmap
    def view_of(then, now):
        goal = then[:2] + then[4:6]
        hypotheses = hypotheses_from_observation(then, cfg.env)
        return terminal_observations(now[None, :4], goal, hypotheses, planner, cfg.env)[0]

    expected = view_of(then, now)
    for i in (0, 1, 3):
        np.testing.assert_allclose(viewed["obs"][0, i], expected[i], rtol=1e-5, atol=1e-4)
        assert not np.allclose(viewed["obs"][0, i], now[i])
    # No x_{t-L}: the real observation stays; the rest of the window is never touched.
    np.testing.assert_array_equal(viewed["obs"][0, 2], now[2])
    np.testing.assert_array_equal(viewed["obs"][1:], window[1:])
    # planner_view_value_only: the same views ride beside the real window instead.
    beside = loop.make_train(dataclasses.replace(cfg, planner_view_value_only=True))
    kept, _ = jax.jit(beside.with_planner_views)(batch, jax.random.key(1))
    np.testing.assert_array_equal(kept["obs"], window)
    rows = np.array([0, 1, 3])
    np.testing.assert_array_equal(kept["view_obs"][rows], viewed["obs"][0, rows])
    np.testing.assert_array_equal(kept["view_weight"], [1.0, 1.0, 0.0, 1.0])
    with pytest.raises(ValueError, match="planner_view_fraction"):
        preset("smoke", planner_view_fraction=1.5)
    with pytest.raises(ValueError, match="buffer_capacity"):
        preset("smoke", planner_view_fraction=0.5, planner_view_steps=200)
    frozen = dataclasses.replace(cfg.told, view_loss_trains_encoder=False)
    with pytest.raises(ValueError, match="view_loss_trains_encoder"):
        dataclasses.replace(cfg, told=frozen)  # views replace x_t: the flag would do nothing
    with pytest.raises(ValueError, match="view_loss_trains_encoder"):
        dataclasses.replace(
            cfg, told=frozen, planner_view_fraction=0.0, planner_view_value_only=True
        )
    dataclasses.replace(cfg, told=frozen, planner_view_value_only=True)
    with pytest.raises(ValueError, match="must be a bool"):
        dataclasses.replace(cfg.told, view_loss_trains_encoder=1)
    assert loop.make_train(preset("smoke")).buffer.lookback == 0
