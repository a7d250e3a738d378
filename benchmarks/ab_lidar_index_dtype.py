"""The LiDAR argmin's index reduction in int32 (the earlier code) against float32 (the current).

    python benchmarks/ab_lidar_index_dtype.py [--repeats 25]

Both versions are compiled in one process and timed interleaved (medians of per-repeat ratios
new / old, 10 calls per repeat): a RAY-TOLD plan (alpha = 0.1, shipped model), the 256 terminal
casts of one MPPI iteration, and the simulator's scan of 256 arenas. It also checks that both
give the same scans, bit for bit. Figures are quoted in docs/raytold_attempts.md ("Latency").
"""

from __future__ import annotations

import argparse

import jax
import jax.numpy as jnp
import numpy as np
from bench_env import scan_fns
from common import interleaved, rollout_ends

import raytold_jax.env.lidar as lidar
from raytold_jax.env import EnvParams, goal_from_observation, reset
from raytold_jax.evaluate.cli import DEFAULT_CKPT
from raytold_jax.planner import PlannerConfig, init_plan_state, make_plan
from raytold_jax.planner.hypotheses import hypotheses_from_observation
from raytold_jax.planner.mppi import terminal_observations
from raytold_jax.told import load_params

CURRENT = lidar._min_and_first_argmin


def int32_indices(dist: jax.Array) -> tuple[jax.Array, jax.Array]:
    """The earlier ``_min_and_first_argmin``: the first-index reduction over int32 columns."""
    n = dist.shape[-1]
    best = jnp.min(dist, axis=-1)
    first = jnp.min(jnp.where(dist == best[:, None], jnp.arange(n), n), axis=-1)
    return best, jnp.minimum(first, n - 1)


def contenders(model: dict, model_cfg: object) -> dict[str, tuple]:
    """(jitted function, arguments) per workload, traced with the argmin ``lidar`` holds now."""
    env = EnvParams()
    cfg = PlannerConfig(method="raytold", alpha=0.1)
    keys = jax.random.split(jax.random.PRNGKey(7), 256)
    obs, states = jax.vmap(reset, in_axes=(0, None))(keys, env)
    hypotheses = hypotheses_from_observation(obs[0], env)
    goal = goal_from_observation(obs[0])
    ends = rollout_ends(obs[0], cfg.num_samples)
    arena_scans, _ = scan_fns(env, states)

    workloads = {
        "RAY-TOLD plan (1 env)": (
            jax.jit(make_plan(cfg, env, model_cfg)),
            (model, init_plan_state(obs[0], cfg), jax.random.PRNGKey(0)),
        ),
        "terminal casts (256 rollout ends)": (
            jax.jit(lambda e: terminal_observations(e, goal, hypotheses, cfg, env)),
            (ends,),
        ),
        "simulator scan (256 arenas)": (arena_scans, (states.ego[:, :2],)),
    }
    for fn, args in workloads.values():  # compile now, while ``lidar`` holds this version
        jax.block_until_ready(fn(*args))
    return workloads


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--repeats", type=int, default=25, help="interleaved repeats (default 25)")
    args = parser.parse_args()
    model, model_cfg = load_params(DEFAULT_CKPT)
    versions = {}
    for name, argmin in (("int32", int32_indices), ("float32", CURRENT)):
        lidar._min_and_first_argmin = argmin
        versions[name] = contenders(model, model_cfg)
    lidar._min_and_first_argmin = CURRENT
    scans = {name: w["simulator scan (256 arenas)"] for name, w in versions.items()}
    same = all(
        np.array_equal(np.asarray(a), np.asarray(b))
        for a, b in zip(*(fn(*a) for fn, a in scans.values()), strict=True)
    )
    print(f"scans bit-identical: {same}")
    timed = interleaved(
        {
            (version, name): (lambda fn=fn, a=fn_args: jax.block_until_ready(fn(*a)))
            for version, workloads in versions.items()
            for name, (fn, fn_args) in workloads.items()
        },
        args.repeats,
        number=10,
    )
    times = {key: timing.seconds for key, timing in timed.items()}
    print("| workload | int32 | float32 | float32 / int32 (median of per-repeat ratios) |")
    print("|---|---|---|---|")
    for name in versions["int32"]:
        old, new = np.array(times[("int32", name)]), np.array(times[("float32", name)])
        print(
            f"| {name} | {np.median(old) * 1e3:.3f} ms | {np.median(new) * 1e3:.3f} ms "
            f"| {np.median(new / old):.2f} |"
        )


if __name__ == "__main__":
    main()
