"""The occlusion-aware LiDAR (``cast_rays``) and the exact ``clearance`` (SPEC §1)."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp

from raytold_jax.env import EnvParams, cast_rays, clearance
from raytold_jax.env.lidar import _min_and_first_argmin, beam_angles

N_DISCS = 8
N_BEAMS = 60

# One compiled program for every scene below: radius and range are traced, shapes fixed.
_scan = jax.jit(cast_rays, static_argnums=(6,))
_clearance = jax.jit(clearance)


def scan(origin, heading, centres, velocities, active, radius, max_range, n_beams=N_BEAMS):
    """``cast_rays`` on float32 inputs, returned as NumPy arrays."""
    ranges, vel = _scan(
        jnp.asarray(origin, jnp.float32),
        jnp.float32(heading),
        jnp.asarray(centres, jnp.float32),
        jnp.asarray(velocities, jnp.float32),
        jnp.asarray(active, bool),
        jnp.float32(radius),
        n_beams,
        jnp.float32(max_range),
    )
    return np.asarray(ranges), np.asarray(vel)


def f32(x):
    """Round to float32 and back, so the reference sees exactly the scene the scan sees."""
    return np.asarray(x, np.float32).astype(np.float64)


coords = st.floats(-12.0, 12.0, allow_nan=False)
scene = st.fixed_dictionaries(
    {
        "origin": hnp.arrays(np.float64, 2, elements=st.floats(-3.0, 3.0)),
        "heading": st.floats(-np.pi, np.pi),
        "centres": hnp.arrays(np.float64, (N_DISCS, 2), elements=coords),
        "velocities": hnp.arrays(np.float64, (N_DISCS, 2), elements=st.floats(-2, 2)),
        "active": hnp.arrays(bool, N_DISCS),
        "radius": st.floats(0.1, 1.5),
        "max_range": st.floats(1.0, 15.0),
    }
)


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(scene)
def test_scan_matches_brute_force_reference(helpers, sc):
    sc = {k: f32(v) if k != "active" else v for k, v in sc.items()}
    ranges, vel = scan(**sc)
    ref_r, ref_v, ambiguous = helpers.reference_scan(**sc, n_beams=N_BEAMS)
    assert ranges.shape == (N_BEAMS,) and vel.shape == (N_BEAMS, 2)
    assert np.all(np.isfinite(ranges)) and np.all(np.isfinite(vel))
    assert np.all((ranges >= 0.0) & (ranges <= np.float32(sc["max_range"])))
    ok = ~ambiguous
    np.testing.assert_allclose(ranges[ok], ref_r[ok], atol=1e-3, rtol=0)
    np.testing.assert_allclose(vel[ok], ref_v[ok], atol=1e-6, rtol=0)


def test_scan_matches_reference_on_arena_scenes(helpers, params, arenas):
    """The observation's scan on real reset scenes (60 discs, R_max 10 m) equals the reference."""
    for i in range(3):
        obs, state = helpers.take(arenas, i)
        ref_r, ref_v, ambiguous = helpers.reference_scan(
            f32(state.ego[:2]),
            float(state.ego[2]),
            f32(state.obstacle_pos),
            f32(state.obstacle_vel),
            np.asarray(state.active),
            params.obstacle_radius,
            params.n_beams,
            params.lidar_range,
        )
        ranges = np.asarray(obs[6:66])
        vel = np.asarray(obs[66:]).reshape(60, 2)
        ok = ~ambiguous
        assert ok.sum() > 50
        assert np.any(ref_r < params.lidar_range)  # the scene is not trivially empty
        np.testing.assert_allclose(ranges[ok], ref_r[ok], atol=1e-3)
        np.testing.assert_allclose(vel[ok], ref_v[ok], atol=1e-6)


def test_near_disc_occludes_far_disc_on_same_beam():
    centres = np.zeros((N_DISCS, 2)) + 100.0  # parked far away
    centres[0] = (6.0, 0.0)  # far
    centres[1] = (3.0, 0.0)  # near, same beam (beam 0, heading 0)
    vel = np.zeros((N_DISCS, 2))
    vel[0] = (0.0, 1.0)
    vel[1] = (-0.5, 0.25)
    active = np.zeros(N_DISCS, bool)
    active[:2] = True
    ranges, hit_vel = scan((0.0, 0.0), 0.0, centres, vel, active, 0.4, 10.0)
    assert ranges[0] == pytest.approx(2.6, abs=1e-5)
    np.testing.assert_array_equal(hit_vel[0], vel[1])
    # With the near disc switched off the far one is seen, with its own velocity.
    active[1] = False
    ranges, hit_vel = scan((0.0, 0.0), 0.0, centres, vel, active, 0.4, 10.0)
    assert ranges[0] == pytest.approx(5.6, abs=1e-5)
    np.testing.assert_array_equal(hit_vel[0], vel[0])
    # Swapping slot order must not matter: occlusion is by distance, not by index.
    centres[[0, 1]] = centres[[1, 0]]
    vel[[0, 1]] = vel[[1, 0]]
    active[:2] = True
    ranges, hit_vel = scan((0.0, 0.0), 0.0, centres, vel, active, 0.4, 10.0)
    assert ranges[0] == pytest.approx(2.6, abs=1e-5)
    np.testing.assert_array_equal(hit_vel[0], vel[0])


def test_origin_inside_disc_gives_zero_everywhere():
    centres = np.full((N_DISCS, 2), 100.0)
    centres[3] = (0.2, -0.1)  # 0.22 m from the origin, radius 0.4
    centres[4] = (3.0, 0.0)
    vel = np.ones((N_DISCS, 2))
    active = np.ones(N_DISCS, bool)
    ranges, _ = scan((0.0, 0.0), 0.7, centres, vel, active, 0.4, 10.0)
    np.testing.assert_array_equal(ranges, 0.0)
    # The same disc switched off is ignored: the other disc is seen again.
    active[3] = False
    ranges, _ = scan((0.0, 0.0), 0.0, centres, vel, active, 0.4, 10.0)
    assert ranges[0] == pytest.approx(2.6, abs=1e-5)
    assert np.count_nonzero(ranges < 10.0) < N_BEAMS


def test_no_hit_gives_max_range_and_zero_velocity():
    centres = np.full((N_DISCS, 2), 30.0)  # all beyond the range
    vel = np.full((N_DISCS, 2), 0.7)
    ranges, hit_vel = scan((0.0, 0.0), 0.3, centres, vel, np.ones(N_DISCS, bool), 0.4, 10.0)
    np.testing.assert_array_equal(ranges, np.float32(10.0))
    np.testing.assert_array_equal(hit_vel, 0.0)
    # Nothing active at all, even right on top of the origin.
    ranges, hit_vel = scan((30.0, 30.0), 0.3, centres, vel, np.zeros(N_DISCS, bool), 0.4, 7.5)
    np.testing.assert_array_equal(ranges, np.float32(7.5))
    np.testing.assert_array_equal(hit_vel, 0.0)


def test_disc_just_beyond_range_is_not_seen():
    centres = np.full((N_DISCS, 2), 100.0)
    centres[0] = (10.45, 0.0)  # surface at 10.05 m > R_max 10 m
    active = np.zeros(N_DISCS, bool)
    active[0] = True
    vel = np.ones((N_DISCS, 2))
    ranges, hit_vel = scan((0.0, 0.0), 0.0, centres, vel, active, 0.4, 10.0)
    assert ranges[0] == np.float32(10.0)
    np.testing.assert_array_equal(hit_vel[0], 0.0)
    centres[0] = (10.35, 0.0)  # surface at 9.95 m
    ranges, hit_vel = scan((0.0, 0.0), 0.0, centres, vel, active, 0.4, 10.0)
    assert ranges[0] == pytest.approx(9.95, abs=1e-4)
    np.testing.assert_array_equal(hit_vel[0], 1.0)


@settings(max_examples=25, deadline=None)
@given(scene, hnp.arrays(bool, N_DISCS))
def test_inactive_discs_are_ignored(sc, drop):
    """Switching a disc off gives the same scan as deleting it (moving it out of reach)."""
    active = sc["active"] & ~drop
    moved = sc["centres"].copy()
    moved[~active] = 1e3
    a = scan(
        sc["origin"],
        sc["heading"],
        sc["centres"],
        sc["velocities"],
        active,
        sc["radius"],
        sc["max_range"],
    )
    b = scan(
        sc["origin"],
        sc["heading"],
        moved,
        sc["velocities"],
        np.ones(N_DISCS, bool),
        sc["radius"],
        sc["max_range"],
    )
    np.testing.assert_array_equal(a[0], b[0])
    np.testing.assert_array_equal(a[1], b[1])


@pytest.mark.parametrize("heading", [0.0, np.pi / 2, -2.0, 3.0])
def test_beam_zero_along_heading_and_counter_clockwise(heading):
    """A small disc placed at bearing 2 pi i / 60 from the heading is seen by beam i alone."""
    n = 60
    for i in (0, 1, 7, 15, 30, 45, 59):
        angle = heading + 2.0 * np.pi * i / n
        centres = np.full((N_DISCS, 2), 100.0)
        centres[0] = (5.0 * np.cos(angle), 5.0 * np.sin(angle))
        active = np.zeros(N_DISCS, bool)
        active[0] = True
        ranges, _ = scan((0.0, 0.0), heading, centres, np.zeros((N_DISCS, 2)), active, 0.05, 10.0)
        assert np.flatnonzero(ranges < 10.0).tolist() == [i], (i, heading)
        assert ranges[i] == pytest.approx(4.95, abs=1e-4)


def test_quarter_turn_beam_points_left():
    """Beam 15 of 60 is 90 degrees counter-clockwise of the heading (heading 0 -> +y)."""
    np.testing.assert_allclose(
        np.asarray(beam_angles(jnp.float32(0.0), 60))[[0, 15, 30, 45]],
        [0.0, np.pi / 2, np.pi, 3 * np.pi / 2],
        atol=1e-6,
    )
    centres = np.full((N_DISCS, 2), 100.0)
    centres[0] = (0.0, 3.0)  # straight left of an ego heading +x
    active = np.zeros(N_DISCS, bool)
    active[0] = True
    ranges, _ = scan((0.0, 0.0), 0.0, centres, np.zeros((N_DISCS, 2)), active, 0.4, 10.0)
    assert ranges[15] == pytest.approx(2.6, abs=1e-5)
    assert ranges[45] == np.float32(10.0)


def test_scan_vmaps_and_respects_beam_count(helpers):
    """vmapped over scenes, with 12 beams: shapes follow n_beams, values match the reference."""
    rng = np.random.default_rng(0)
    centres = f32(rng.uniform(-5, 5, (4, N_DISCS, 2)))
    vel = f32(rng.normal(size=(4, N_DISCS, 2)))
    fn = jax.jit(
        jax.vmap(
            lambda c, v: cast_rays(jnp.zeros(2), 0.0, c, v, jnp.ones(N_DISCS, bool), 0.4, 12, 10.0)
        )
    )
    ranges, hit_vel = (
        np.asarray(x) for x in fn(jnp.asarray(centres, jnp.float32), jnp.asarray(vel, jnp.float32))
    )
    assert ranges.shape == (4, 12) and hit_vel.shape == (4, 12, 2)
    for b in range(4):
        ref_r, ref_v, amb = helpers.reference_scan(
            np.zeros(2), 0.0, centres[b], vel[b], np.ones(N_DISCS, bool), 0.4, 12, 10.0
        )
        np.testing.assert_allclose(ranges[b][~amb], ref_r[~amb], atol=1e-3)
        np.testing.assert_allclose(hit_vel[b][~amb], ref_v[~amb], atol=1e-6)


def test_min_and_first_argmin_matches_argmin_with_ties_and_infinities():
    """The scan's two-reduction argmin picks the first of tied columns, as ``jnp.argmin`` does,
    on rows with ties, all-inf rows and a NaN row (index kept in bounds)."""
    rng = np.random.default_rng(3)
    dist = rng.integers(0, 4, (64, 60)).astype(np.float32)  # small integers: many ties
    dist[rng.random((64, 60)) < 0.3] = np.inf
    dist[5] = np.inf
    dist[9, 17] = np.nan
    best, first = (np.asarray(x) for x in jax.jit(_min_and_first_argmin)(jnp.asarray(dist)))
    rows = np.arange(64) != 9
    np.testing.assert_array_equal(best[rows], dist[rows].min(axis=1))
    np.testing.assert_array_equal(first[rows], np.argmin(dist[rows], axis=1))
    assert np.isnan(best[9]) and 0 <= first[9] < 60
    assert first.dtype == np.int32


@settings(max_examples=30, deadline=None)
@given(scene)
def test_clearance_is_exact_surface_distance(sc):
    point = sc["origin"]
    got = float(
        _clearance(
            jnp.asarray(point, jnp.float32),
            jnp.asarray(sc["centres"], jnp.float32),
            jnp.asarray(sc["active"]),
            jnp.float32(sc["radius"]),
        )
    )
    d = np.linalg.norm(f32(sc["centres"]) - f32(point), axis=-1) - f32(sc["radius"])
    want = np.min(np.where(sc["active"], d, np.inf))
    if np.isinf(want):
        assert got == np.inf
    else:
        assert got == pytest.approx(want, abs=1e-5)


def test_clearance_negative_inside():
    c = jnp.array([[0.1, 0.0], [5.0, 0.0]])
    assert float(clearance(jnp.zeros(2), c, jnp.array([True, True]), 0.4)) == pytest.approx(-0.3)
    assert float(clearance(jnp.zeros(2), c, jnp.array([False, True]), 0.4)) == pytest.approx(4.6)


def test_default_lidar_is_papers():
    p = EnvParams()
    assert p.n_beams == 60 and p.lidar_range == pytest.approx(10.0)
