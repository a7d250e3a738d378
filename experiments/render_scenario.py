"""Render a bird's-eye view of one arena scenario (the paper's Fig. 1b) to a PNG.

    python experiments/render_scenario.py --seed 0 --steps 20 --out docs/scenario.png

The scenario is fixed by its seed with the key streams of ``raytold_jax.evaluate`` (reset key
``fold_in(PRNGKey(seed), 0)``, env key of step t ``fold_in(fold_in(PRNGKey(seed), 1), t)``), so
seed N here is scenario N of the evaluation suites. ``--steps`` advances the scene with zero
action (the ego stays put; the crowd, which ignores it, moves) before drawing.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import jax
import jax.numpy as jnp

from raytold_jax.env import OUTCOMES, EnvParams, EnvState, reset, step
from raytold_jax.evaluate.runner import env_step_key, scenario_keys
from raytold_jax.reproducibility import pin_xla_cpu
from raytold_jax.viz import render_scene_png


def scenario_state(seed: int, steps: int, params: EnvParams) -> tuple[jax.Array, EnvState]:
    """``(obs (186,), state)`` of scenario ``seed`` after ``steps`` zero-action steps."""
    keys = scenario_keys(seed)
    obs, state = reset(keys["reset"], params)
    step_fn = jax.jit(step)
    for t in range(steps):
        obs, state, _, done, info = step_fn(env_step_key(keys, t), state, jnp.zeros(2), params)
        if bool(done):  # an obstacle walked into the parked ego: draw that moment
            outcome = [name for name in OUTCOMES if bool(info[name])]
            print(f"episode ended at step {t + 1}: {outcome[0]}")
            break
    return obs, state


def main(argv: list[str] | None = None) -> Path:
    """Parse ``argv`` (the command line when None), render, and return the PNG's path."""
    pin_xla_cpu()
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seed", type=int, default=0, help="scenario seed (default 0)")
    parser.add_argument("--steps", type=int, default=0, help="zero-action steps before drawing")
    parser.add_argument("--out", type=Path, default=Path("docs/scenario.png"), help="PNG path")
    parser.add_argument("--no-beams", action="store_true", help="leave the LiDAR beams out")
    parser.add_argument("--dpi", type=int, default=150)
    args = parser.parse_args(argv)
    params = EnvParams()
    obs, state = scenario_state(args.seed, args.steps, params)
    path = render_scene_png(args.out, state, params, obs=obs, dpi=args.dpi, beams=not args.no_beams)
    print(f"wrote {path}")
    return path


if __name__ == "__main__":
    main()
