"""The bird's-eye view renders, and colours obstacles by what the LiDAR saw."""

from __future__ import annotations

import importlib.util
from pathlib import Path

import jax.numpy as jnp
import numpy as np
from matplotlib.figure import Figure

from raytold_jax.viz import detected_mask, draw_scene, render_scene_png, scene_scan

PNG_MAGIC = b"\x89PNG\r\n\x1a\n"
ROOT = Path(__file__).resolve().parents[1]


def test_render_scene_png_writes_a_png(tmp_path, params, arenas, helpers):
    obs, state = helpers.take(arenas, 0)
    path = render_scene_png(tmp_path / "sub" / "scene.png", state, params, obs=obs, dpi=40)
    data = path.read_bytes()
    assert data[:8] == PNG_MAGIC and len(data) > 2_000


def test_draw_scene_counts_and_options(params, arenas, helpers):
    obs, state = helpers.take(arenas, 1)
    fig = Figure()
    ax = fig.add_subplot()
    counts = draw_scene(ax, state, params, obs=obs, beams=False, velocities=False, legend=False)
    assert counts["active"] == int(state.active.sum())
    assert 0 < counts["detected"] <= counts["active"]
    assert ax.get_aspect() == 1.0
    # The scan recomputed from the state agrees with the observation's.
    ranges_obs, _ = scene_scan(state, params, obs)
    ranges_state, _ = scene_scan(state, params)
    np.testing.assert_allclose(ranges_obs, ranges_state, atol=1e-4)


def test_detected_means_hit_by_a_beam(params, helpers):
    """A near disc on the heading is detected; the one right behind it is occluded (red)."""
    s = helpers.empty_state(params, (5.0, 0.0, 0.0, 0.0))
    s = helpers.with_obstacle(s, 0, (7.0, 0.0))  # near, on beam 0
    s = helpers.with_obstacle(s, 1, (9.0, 0.0))  # behind it
    s = helpers.with_obstacle(s, 2, (5.0, -3.0))  # in the clear, to the right
    ranges, _ = scene_scan(s, params)
    mask = detected_mask(s, params, ranges)
    np.testing.assert_array_equal(mask[:3], [True, False, True])
    assert not mask[3:].any()  # inactive slots never count
    # Nothing seen at all: every range is R_max.
    none = detected_mask(s, params, jnp.full(params.n_beams, params.lidar_range))
    assert not none.any()


def test_render_scenario_script(tmp_path):
    spec = importlib.util.spec_from_file_location(
        "render_scenario", ROOT / "experiments" / "render_scenario.py"
    )
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    out = module.main(
        ["--seed", "3", "--steps", "0", "--out", str(tmp_path / "s.png"), "--dpi", "30"]
    )
    assert out.read_bytes()[:8] == PNG_MAGIC
