"""``EnvParams`` defaults and validation (SPEC §1)."""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp
import pytest

from raytold_jax.env import EnvParams


def test_defaults_are_the_papers_setting():
    p = EnvParams()
    assert (p.x_min, p.x_max, p.y_min, p.y_max) == (0.0, 20.0, -5.0, 5.0)
    assert (p.start_x, p.start_y, p.goal_x, p.goal_y) == (1.0, 0.0, 19.0, 0.0)
    assert p.wheelbase == 2.5 and p.dt == 0.1
    assert p.accel_max == 3.0 and p.steer_max == pytest.approx(math.radians(45))
    assert p.obstacle_radius == 0.4 and p.goal_radius == 0.7 and p.collision_distance == 0.1
    assert (p.n_slots, p.n_obstacles_min, p.n_obstacles_max) == (60, 40, 60)
    assert p.n_beams == 60 and p.max_steps == 300
    assert p.start_clearance == 1.5 and p.waypoint_tolerance == 0.5
    assert p.v_min <= 0.0 < p.v_max
    assert p.obs_size == 186


@pytest.mark.parametrize(
    ("field", "value"),
    [
        ("obstacle_radius", -0.4),
        ("obstacle_radius", 0.0),
        ("dt", 0.0),
        ("dt", -0.1),
        ("dt", math.nan),
        ("wheelbase", -2.5),
        ("lidar_range", math.inf),
        ("goal_radius", -1.0),
        ("v_max", 0.0),
        ("collision_distance", -0.1),
        ("start_clearance", -1.0),
        ("v_min", 0.5),
        ("steer_max", math.pi / 2),
        ("pref_speed_max", -1.0),  # below pref_speed_min
        ("x_max", 0.0),  # not above x_min
        ("max_steps", 0),
        ("n_beams", 0),
    ],
)
def test_impossible_value_raises_naming_the_field(field, value):
    with pytest.raises(ValueError, match=rf"\b{field}\b"):
        EnvParams(**{field: value})
    # ``replace`` goes through the same check.
    with pytest.raises(ValueError, match=rf"\b{field}\b"):
        EnvParams().replace(**{field: value})


def test_obstacle_count_range_is_checked():
    with pytest.raises(ValueError, match=r"n_obstacles_min"):
        EnvParams(n_obstacles_min=50, n_obstacles_max=45)
    with pytest.raises(ValueError, match=r"n_obstacles_max"):
        EnvParams(n_obstacles_max=61)
    with pytest.raises(ValueError, match=r"n_obstacles_max"):
        EnvParams(n_slots=30)  # 60 obstacles cannot fit in 30 slots
    with pytest.raises(ValueError, match=r"n_obstacles_min"):
        EnvParams(n_obstacles_min=-1)
    with pytest.raises(ValueError, match=r"pref_speed_max"):
        EnvParams(pref_speed_min=0.4, pref_speed_max=0.2)
    # Edge cases that are fine.
    EnvParams(n_obstacles_min=60, n_obstacles_max=60)
    EnvParams(n_slots=8, n_obstacles_min=0, n_obstacles_max=8)


def test_validation_leaves_traced_values_alone():
    """Under vmap/jit the leaves are tracers: the constructor must not try to check them."""
    radii = jnp.array([0.3, 0.4, 0.5])
    batch = jax.vmap(lambda r: EnvParams().replace(obstacle_radius=r))(radii)
    assert batch.obstacle_radius.shape == (3,)
    assert jax.jit(lambda p: p.dt * 2)(EnvParams()) == pytest.approx(0.2)


def test_shape_fields_are_static():
    """Shape-fixing fields are not leaves, so jitted code can build arrays from them."""
    a = jax.tree.structure(EnvParams())
    assert a != jax.tree.structure(EnvParams(n_slots=61)) and a == jax.tree.structure(
        EnvParams(dt=1)
    )
    out = jax.jit(lambda p: jnp.zeros(p.n_slots + p.n_beams))(EnvParams())
    assert out.shape == (120,)
