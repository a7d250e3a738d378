"""The shared field checks (raytold_jax.validation) and the configs that use them: a bool is
never an int or a number, a string never a number, and each message names class and field."""

from __future__ import annotations

import dataclasses
import math
import re

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from raytold_jax.env import EnvParams
from raytold_jax.planner.config import PlannerConfig
from raytold_jax.told.config import TOLDConfig
from raytold_jax.train.buffer import ReplayBuffer
from raytold_jax.train.config import TrainConfig, preset
from raytold_jax.validation import (
    check_bool,
    check_choice,
    check_instance,
    check_int,
    check_number,
    check_pair,
    is_number,
)

BUFFER = {"capacity": 400, "n_envs": 4, "obs_dim": 8, "horizon": 3}


def _fields(cls: type, annotation: str) -> list[str]:
    return [f.name for f in dataclasses.fields(cls) if f.type == annotation]


def test_check_int():
    assert check_int("C", "n", 3) == 3
    assert check_int("C", "n", 0, minimum=0) == 0
    assert check_int("C", "n", -7, minimum=None) == -7
    for value, kwargs, what in (
        (True, {}, "a positive int"),
        (0, {}, "a positive int"),
        (2.0, {}, "a positive int"),
        (np.int64(2), {}, "a positive int"),
        (False, {"minimum": 0}, r"an int >= 0"),
        (1, {"minimum": 2}, r"an int >= 2"),
        (9, {"minimum": 1, "maximum": 8}, r"an int in \[1, 8\]"),
        (9, {"minimum": None, "maximum": 8}, r"an int <= 8"),
        ("3", {"minimum": None}, "an int"),
    ):
        with pytest.raises(
            ValueError, match=rf"^C\.n must be {what}, got {re.escape(repr(value))}$"
        ):
            check_int("C", "n", value, **kwargs)


def test_check_number():
    assert check_number("C", "x", -2.5) == -2.5
    assert check_number("C", "x", np.float32(0.5), above=0) == np.float32(0.5)
    assert check_number("C", "x", 1, at_least=0, at_most=1) == 1
    for value, kwargs, what in (
        (True, {}, "a number"),
        ("0.1", {}, "a number"),
        (None, {}, "a number"),
        (np.True_, {}, "a number"),
        (math.nan, {"finite": True}, "a finite number"),
        (math.inf, {"finite": True}, "a finite number"),
        (0.0, {"finite": True, "above": 0}, "a finite positive number"),
        (math.nan, {"above": 0}, "a positive number"),
        (-1, {"finite": True, "at_least": 0}, "a finite number >= 0"),
        (-0.4, {"above": -0.4}, "a number > -0.4"),
        (2, {"at_most": 1}, "a number <= 1"),
        (1.0, {"above": 0, "below": 1}, r"a number in \(0, 1\)"),
        (math.nan, {"at_least": 0, "at_most": 1}, r"a number in \[0, 1\]"),
        (1.0, {"at_least": 0, "below": 1}, r"a number in \[0, 1\)"),
        (
            np.float32(0.5),
            {"python_only": True},
            r"a number \(a Python int or float: the config is written as JSON\)",
        ),
    ):
        with pytest.raises(ValueError, match=rf"^C\.x must be {what}, got "):
            check_number("C", "x", value, **kwargs)
    # Pytree leaves: non-scalars pass unchecked, bools and strings do not.
    for leaf in (jnp.zeros(3), np.array(-1.0), None, object()):
        assert check_number("C", "x", leaf, above=0, allow_traced=True) is leaf
    for leaf in (True, np.False_, "1.0", -1.0):
        with pytest.raises(ValueError, match=r"^C\.x must be"):
            check_number("C", "x", leaf, above=0, allow_traced=True)
    assert is_number(np.float32(1)) and is_number(3) and not is_number(True)
    # Concrete 0-d arrays are numbers; tracers, bool arrays and non-scalars are not.
    assert is_number(np.array(0.5)) and is_number(jnp.float32(2.0))
    assert not is_number(np.array(True)) and not is_number(jnp.zeros(2))
    assert jax.jit(lambda x: jnp.float32(is_number(x)))(1.0) == 0.0
    assert PlannerConfig(gamma=np.array(0.9), temperature=jnp.float32(2.0)).gamma == 0.9
    assert tuple(PlannerConfig(noise_std=np.array([1.0, 0.3])).noise_std) == (1.0, 0.3)
    # Lowering rebuilds an EnvParams argument from JAX's placeholder leaves: not numbers either.
    assert jax.jit(lambda p: p.dt * 2).lower(EnvParams()).compile()(EnvParams()) == 0.2


def test_check_pair_bool_and_choice():
    assert check_pair("C", "p", [1.0, 2]) == (1.0, 2)
    for value, match in (
        (1.0, r"^C\.p must be a pair of numbers, got 1\.0$"),
        ((1.0, 2.0, 3.0), r"^C\.p must be a pair of numbers"),
        ((1.0, True), r"^C\.p\[1\] must be a finite number >= 0, got True$"),
        ((-1.0, 1.0), r"^C\.p\[0\] must be a finite number >= 0, got -1\.0$"),
    ):
        with pytest.raises(ValueError, match=match):
            check_pair("C", "p", value, finite=True, at_least=0)
    assert check_bool("C", "b", False) is False
    for value in (1, 0, "true", np.True_, None):
        with pytest.raises(ValueError, match=r"^C\.b must be a bool, got "):
            check_bool("C", "b", value)
    assert check_choice("C", "m", "b", ("a", "b")) == "b"
    with pytest.raises(ValueError, match=r"^C\.m must be one of \('a', 'b'\), got 'c'$"):
        check_choice("C", "m", "c", ("a", "b"))
    cfg = EnvParams()
    assert check_instance("C", "env", cfg, (EnvParams,)) is cfg
    assert check_instance("C", "planner", None, (PlannerConfig, type(None))) is None
    with pytest.raises(
        TypeError, match=r"^C\.planner must be of type PlannerConfig or None, got str$"
    ):
        check_instance("C", "planner", "raytold", (PlannerConfig, type(None)))


@pytest.mark.parametrize("field", ["n_slots", "n_beams", "max_steps", "n_obstacles_min"])
def test_env_params_refuses_bools_for_int_fields(field):
    with pytest.raises(ValueError, match=rf"^EnvParams\.{field} must be .*, got True$"):
        EnvParams(**{field: True})
    with pytest.raises(ValueError, match=rf"^EnvParams\.{field} must be"):
        EnvParams().replace(**{field: True})


def test_env_params_refuses_bools_strings_and_nan_for_number_fields():
    numbers = _fields(EnvParams, "float")
    assert {"dt", "x_min", "v_min", "lidar_range"} <= set(numbers)
    for field in numbers:
        for value in (True, False, "1.0", math.nan):
            with pytest.raises(ValueError, match=rf"^EnvParams\.{field} must be"):
                EnvParams(**{field: value})
    with pytest.raises(ValueError, match=r"^EnvParams\.n_obstacles_max must be an int, got True"):
        EnvParams(n_obstacles_min=0, n_obstacles_max=True)


def test_env_params_still_skips_traced_and_array_leaves():
    radii = jnp.array([0.3, 0.4, 0.5])
    batch = jax.vmap(lambda r: EnvParams().replace(obstacle_radius=r))(radii)
    assert batch.obstacle_radius.shape == (3,)
    assert EnvParams(dt=np.array(0.05), goal_x=jnp.float32(18.0)).goal_x == 18.0
    # JAX rebuilds the tree with placeholders (e.g. for vmap's in_axes).
    assert jax.vmap(lambda d, p: d * p.dt, in_axes=(0, None))(jnp.ones(2), EnvParams()).shape == (
        2,
    )


@pytest.mark.parametrize("field", _fields(TOLDConfig, "int"))
def test_told_config_refuses_bools_for_int_fields(field):
    with pytest.raises(ValueError, match=rf"^TOLDConfig\.{field} must be .*, got True$"):
        TOLDConfig(**{field: True})


def test_told_config_refuses_bools_for_number_fields():
    for field in _fields(TOLDConfig, "float"):
        with pytest.raises(ValueError, match=rf"^TOLDConfig\.{field} must be .*, got True$"):
            TOLDConfig(**{field: True})
    for field in ("arena_x", "arena_y", "action_scale"):
        with pytest.raises(ValueError, match=rf"^TOLDConfig\.{field}\[1\] must be"):
            TOLDConfig(**{field: (1.0, True)})
        with pytest.raises(ValueError, match=rf"^TOLDConfig\.{field} must be"):
            TOLDConfig(**{field: 1.0})


def test_told_gamma_bound_says_what_it_enforces():
    with pytest.raises(
        ValueError, match=r"^TOLDConfig\.gamma must be a number in \(0, 1\), got 1$"
    ):
        TOLDConfig(gamma=1)
    with pytest.raises(ValueError, match=r"^TOLDConfig\.gamma must be a number in \(0, 1\)"):
        TOLDConfig(gamma=0.0)
    assert TOLDConfig(gamma=0.999).gamma == 0.999
    # rho and tau may be 1.
    assert TOLDConfig(rho=1.0, tau=1).rho == 1.0
    for value in (-math.inf, math.inf, math.nan):
        with pytest.raises(ValueError, match=r"^TOLDConfig\.vmin must be a finite number"):
            TOLDConfig(vmin=value)


@pytest.mark.parametrize("field", _fields(PlannerConfig, "int"))
def test_planner_config_refuses_bools_for_int_fields(field):
    with pytest.raises(ValueError, match=rf"^PlannerConfig\.{field} must be a positive int"):
        PlannerConfig(**{field: True})


def test_planner_config_refuses_bools_for_number_fields():
    for field in ("temperature", "gamma", "alpha", "noise_correlation", "inflation_rate"):
        with pytest.raises(ValueError, match=rf"^PlannerConfig\.{field} must be .*, got True$"):
            PlannerConfig(method="raytold", **{field: True})
    with pytest.raises(ValueError, match=r"^PlannerConfig\.inflation must be .*, got False$"):
        PlannerConfig(inflation=False)
    with pytest.raises(ValueError, match=r"^PlannerConfig\.noise_std\[0\] must be .*, got True"):
        PlannerConfig(noise_std=(True, 0.4))
    with pytest.raises(ValueError, match=r"^PlannerConfig\.method must be one of"):
        PlannerConfig(method=None)


@pytest.mark.parametrize("field", [*_fields(TrainConfig, "int"), "planner_envs"])
def test_train_config_refuses_bools_for_int_fields(field):
    behaviour = "planner" if field == "planner_envs" else "policy"
    with pytest.raises(ValueError, match=rf"^TrainConfig\.{field} must be .*, got True$"):
        preset("smoke", behaviour=behaviour, **{field: True})


def test_train_config_refuses_bools_strings_and_nan_for_numbers():
    smoke = preset("smoke")
    for field in ("explore_std", "planner_view_fraction"):
        for value in (True, "0.1", math.nan):
            with pytest.raises(ValueError, match=rf"^TrainConfig\.{field} must be"):
                dataclasses.replace(smoke, **{field: value})
    with pytest.raises(ValueError, match=r"^TrainConfig\.planner_view_value_only must be a bool"):
        dataclasses.replace(smoke, planner_view_value_only=1)
    with pytest.raises(ValueError, match=r"^TrainConfig\.planner_envs must be <= n_envs \(4\)"):
        preset("smoke", behaviour="planner", planner_envs=5)


@pytest.mark.parametrize("field", ["capacity", "n_envs", "obs_dim", "horizon", "action_dim"])
def test_replay_buffer_refuses_bools(field):
    with pytest.raises(ValueError, match=rf"^ReplayBuffer\.{field} must be a positive int"):
        ReplayBuffer(**{**BUFFER, field: True})


def test_replay_buffer_refuses_a_bool_lookback():
    with pytest.raises(ValueError, match=r"^ReplayBuffer\.lookback must be an int >= 0, got False"):
        ReplayBuffer(**BUFFER, lookback=False)


def test_valid_values_are_unchanged():
    """Defaults and accepted edge values still construct, with the same derived fields."""
    assert EnvParams(dt=1, n_obstacles_min=0, n_obstacles_max=60, v_min=0.0).obs_size == 186
    assert PlannerConfig(perception="simulator").inflation == 0.0
    assert PlannerConfig(method="raytold", value_scale=np.float32(1.5)).value_scale == 1.5
    assert PlannerConfig(method="raytold", alpha=1).num_policy_samples == 256
    assert TOLDConfig(arena_x=[0, 20], action_scale=(3, np.float32(0.5))).obs_dim == 186
    assert preset("smoke", seed=-1, explore_std=np.float32(0.2)).seed == -1
    assert ReplayBuffer(**{**BUFFER, "capacity": 403}, lookback=0).rows == 100
