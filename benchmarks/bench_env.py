"""`make bench-env`: throughput of the crowd arena, and its social force beside pysocialforce.

Measures, on the paper's arena (EnvParams()):
  - the full 256-env step (crowd social force + LiDAR scan + reward, ``jax.vmap(step)``, jitted),
    both several steps inside one ``lax.scan`` (no Python dispatch) and one step per call;
  - the LiDAR scan alone (``jax.vmap(cast_rays)`` over 256 envs);
  - the compile time of the 256-env step;
  - the crowd's social-force step (``crowd_step``: forces, random force, speed cap, move, wall
    reflection, waypoint redraw) for one 60-obstacle scene, side by side with pysocialforce
    stepping the same 60 agents, and per env of the 256-env batch.

The process asks XLA:CPU for one host device per core (``common.host_cores_as_devices``): the
full step and the batched crowd step are also timed with their 256 arenas split over those
devices, after a check that the split program gives the one-device program's results bit for bit.

Writes the "## Environment (make bench-env)" section of BENCHMARKS.md. ``--quick``: few repeats,
prints only.
"""

from __future__ import annotations

import contextlib
import functools
import logging
import os
import sys
import tempfile
from collections.abc import Callable, Iterator
from pathlib import Path
from types import ModuleType

import jax
import jax.numpy as jnp
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from common import (  # noqa: E402
    GOAL_PEER_RATIO,
    GOAL_STEP_RATE,
    HOST_DEVICES_FLAG,
    Timing,
    compile_seconds,
    fmt_ms,
    fmt_rate,
    host_cores_as_devices,
    interleaved,
    markdown_table,
    quick_mode,
    same_results,
    section_preamble,
    split_batch_args,
    write_section,
)

if __name__ == "__main__":
    # Before JAX starts: the batch can then also be timed split over the cores as host devices.
    host_cores_as_devices()

import raytold_jax.env  # noqa: E402
from raytold_jax.distributed import data_mesh  # noqa: E402
from raytold_jax.env import EnvParams, cast_rays, crowd_step  # noqa: E402

HEADING = "## Environment (make bench-env)"
COMMAND = "make bench-env"
N_ENVS = 256
SCAN_STEPS = 20  # env steps per call in the lax.scan variants
SINGLE_SCAN_STEPS = 200  # for the one-scene crowd step, whose step is ~1000x smaller
# Our crowd-step contenders, in table order (the split one only with several host devices).
OURS = ("jax_single_call", "jax_single_scan", "jax_batch_scan", "jax_batch_scan_split")

# Measured by hand on 2026-12-14 at the change of cast_rays / social_force: one process timed the
# previous implementations (monkeypatched back in) and the new ones, interleaved, 9 repeats, load
# average ~5-6 on 2 cores, so the absolute figures are low and only the ratios carry over.
OPTIMISATION_NOTE = """\
Optimisation of the hot paths (bench-env commit; results bit-identical to the previous code on
256 arenas x 60 steps, with origins inside discs, NaN origins and partly inactive crowds): timed
in one process, old and new code interleaved, 9 repeats, load average ~5-6 on 2 cores (read the
ratios, not the absolute figures):

| 256 envs | before (env-steps/s) | after (env-steps/s) | speed-up |
|---|---|---|---|
| LiDAR scan alone, {scan_steps} per call in lax.scan | 55 400 | 128 000 | 2.3x |
| full step, {scan_steps} per call in lax.scan | 27 600 | 40 900 | 1.48x |
| full step, one per call | 20 100 | 29 500 | 1.47x |

- `cast_rays`: `argmin` + `take_along_axis` replaced by a min reduction and a "first index
  attaining the min" reduction (XLA's CPU backend does not vectorise argmin's (value, index)
  pair reduction); masks applied per disc instead of per (beam, disc) pair; the
  origin-inside-a-disc case handled once per scan instead of per pair. Later (2026-12-16) the
  "first index" reduction moved to float32 column indices (exact), since XLA:CPU lowers an
  int32 minimum as a slower two-stage reduce-window: bit-identical scans; RAY-TOLD's 256
  terminal casts 0.85-0.88x, this 256-arena scan 0.90-1.05x, old and new code interleaved in
  one process (benchmarks/ab_lidar_index_dtype.py; docs/raytold_attempts.md, "Latency").
- `social_force` (~1.1x alone): pair masks (`active_i & active_j & ~eye`) replaced by a per-disc
  strength and a per-row mask (an `eye` mask in the new form halved the fused kernel's speed);
  the x and y sums are one reduction over a stacked (2, N, N) array. Most of what remains is
  the 60 x 60 exp / sqrt / divide per scene.
- `crowd_step` and `clearance` (2026-12-18, `bf99bf0`; `python benchmarks/ab_commits.py
  b7469c7`, idle, one process: 20-step env scan 1.33x, crowd scan 1.58x): planar lengths
  written elementwise, each product rounded on its own (`env/planar.py`), instead of
  `jnp.linalg.norm`, which XLA:CPU handed with the whole velocity update to a slow YNNPACK
  kernel. Bit-identical in batches of 100 arenas and more; smaller batches, where XLA had
  fused multiplies into adds, now round the same as large ones (docs/roofline.md).
"""


# ---------------------------------------------------------------------------------------------
# JAX contenders


# Each builder below takes the env package to build from (``env``, default ``raytold_jax.env``),
# so that benchmarks/ab_commits.py builds the same programs from an earlier commit's package.


def batched_arenas(params: EnvParams, n: int, seed: int = 0, env: ModuleType = raytold_jax.env):
    """(states, actions) of ``n`` fresh episodes, with a fixed random in-bounds action each."""
    keys = jax.random.split(jax.random.PRNGKey(seed), n)
    _, states = jax.jit(jax.vmap(env.reset, in_axes=(0, None)))(keys, params)
    rng = np.random.default_rng(seed)
    bound = np.array([params.accel_max, params.steer_max])
    actions = jnp.asarray(rng.uniform(-bound, bound, (n, 2)), jnp.float32)
    return states, actions


def full_step_fns(
    params: EnvParams, actions, env: ModuleType = raytold_jax.env
) -> tuple[Callable, Callable]:
    """The 256-env step, un-jitted: (one step per call, SCAN_STEPS steps per call in a
    ``lax.scan``), each taking ``(key, states)``."""
    vstep = jax.vmap(env.step, in_axes=(0, 0, 0, None))
    n = actions.shape[0]

    def one(key, states):
        return vstep(jax.random.split(key, n), states, actions, params)

    def many(key, states):
        # The carry holds the state and the observation, so nothing the step computes is dead.
        obs0 = jnp.zeros((n, params.obs_size), jnp.float32)

        def body(carry, k):
            obs, state, reward, done, _ = vstep(jax.random.split(k, n), carry[0], actions, params)
            return (state, obs, reward, done), None

        init = (states, obs0, jnp.zeros(n), jnp.zeros(n, bool))
        return jax.lax.scan(body, init, jax.random.split(key, SCAN_STEPS))[0]

    return one, many


def scan_fns(params: EnvParams, states) -> tuple[Callable, Callable]:
    """The LiDAR scan alone over the batch: (one scan per call, SCAN_STEPS scans per call)."""
    rays = jax.vmap(
        functools.partial(
            cast_rays,
            radius=params.obstacle_radius,
            n_beams=params.n_beams,
            max_range=params.lidar_range,
        )
    )

    def one(origin):
        return rays(
            origin, states.ego[:, 2], states.obstacle_pos, states.obstacle_vel, states.active
        )

    def many(origin):
        def body(o, _):
            ranges, hit_velocities = one(o)
            # Feed the result back into the next origin so that no scan can be hoisted out of
            # the loop (the shift is < 1e-4 m, the scene stays the same).
            return o + 1e-5 * (ranges[:, :2] + hit_velocities[:, 0]), None

        return jax.lax.scan(body, origin, None, length=SCAN_STEPS)[0]

    return jax.jit(one), jax.jit(many)


def batched_crowd_step(
    params: EnvParams, states, env: ModuleType = raytold_jax.env
) -> tuple[Callable, tuple]:
    """One social-force step of every env in the batch ``states``, one key each: ``(fn, args)``,
    ``fn(*args)`` giving the new positions, velocities and waypoints."""
    vcrowd = jax.vmap(env.crowd_step, in_axes=(0, 0, 0, 0, 0, 0, None))

    def crowd(keys, pos, vel, wp):
        return vcrowd(keys, pos, vel, states.obstacle_pref_speed, wp, states.active, params)

    keys = jax.random.split(jax.random.PRNGKey(0), states.active.shape[0])
    return crowd, (keys, states.obstacle_pos, states.obstacle_vel, states.waypoints)


def scanned_crowd_steps(
    params: EnvParams, states, env: ModuleType = raytold_jax.env
) -> tuple[Callable, tuple]:
    """SCAN_STEPS social-force steps of the batch ``states`` in one ``lax.scan``, each step
    fed the last one's positions, velocities and waypoints: ``(fn, args)``, un-jitted."""
    crowd, (_, *start) = batched_crowd_step(params, states, env)
    n = states.active.shape[0]

    def run(key, pos, vel, wp):
        def body(carry, k):
            return crowd(jax.random.split(k, n), *carry), None

        return jax.lax.scan(body, (pos, vel, wp), jax.random.split(key, SCAN_STEPS))[0]

    return run, (jax.random.PRNGKey(0), *start)


def crowd_fns(
    params: EnvParams, states, scene: int, mesh=None
) -> tuple[dict[str, tuple[Callable, int]], bool | None]:
    """The crowd step: (name -> (call, env-steps per call), whether the split scan is
    bit-identical). With a ``mesh`` of several devices, also the batched scan with its arenas
    split over them (``jax_batch_scan_split``), checked against the one-device scan first;
    without, the check is None."""
    s = jax.tree.map(lambda x: x[scene], states)
    single = jax.jit(crowd_step)
    key = jax.random.PRNGKey(1)

    def single_call():
        return jax.block_until_ready(
            single(
                key,
                s.obstacle_pos,
                s.obstacle_vel,
                s.obstacle_pref_speed,
                s.waypoints,
                s.active,
                params,
            )
        )

    def run_single(key):
        def body(carry, k):
            pos, vel, wp = carry
            return crowd_step(k, pos, vel, s.obstacle_pref_speed, wp, s.active, params), None

        init = (s.obstacle_pos, s.obstacle_vel, s.waypoints)
        return jax.lax.scan(body, init, jax.random.split(key, SINGLE_SCAN_STEPS))[0]

    run_single = jax.jit(run_single)
    run_batch, (_, *start) = scanned_crowd_steps(params, states)
    run_batch = jax.jit(run_batch)
    n = states.active.shape[0]
    out = {
        "jax_single_call": (single_call, 1),
        "jax_single_scan": (lambda: jax.block_until_ready(run_single(key)), SINGLE_SCAN_STEPS),
        "jax_batch_scan": (
            lambda: jax.block_until_ready(run_batch(key, *start)),
            n * SCAN_STEPS,
        ),
    }
    same = None
    if mesh is not None and mesh.devices.size > 1:
        split_args = split_batch_args((key, *start), mesh)
        same = same_results(run_batch(key, *start), run_batch(*split_args))
        out["jax_batch_scan_split"] = (
            lambda: jax.block_until_ready(run_batch(*split_args)),
            n * SCAN_STEPS,
        )
    return out, same


# ---------------------------------------------------------------------------------------------
# pysocialforce


@contextlib.contextmanager
def _quiet_import_dir() -> Iterator[None]:
    """pysocialforce's import opens ./file.log and sets the root logger to DEBUG: import it
    from a scratch directory and restore the logging state afterwards."""
    cwd, root = os.getcwd(), logging.getLogger()
    level, handlers = root.level, list(root.handlers)
    with tempfile.TemporaryDirectory() as scratch:
        os.chdir(scratch)
        try:
            yield
        finally:
            os.chdir(cwd)
            for handler in root.handlers:
                if handler not in handlers:
                    handler.close()
                    root.removeHandler(handler)
            root.setLevel(level)


PYSF_CONFIG = """
[scene]
enable_group = false
agent_radius = {radius}
step_width = {dt}
max_speed_multiplier = {cap}
tau = {tau}
resolution = 10

[desired_force]
factor = 1.0
relaxation_time = {tau}
goal_threshold = 0.2

[social_force]
factor = 5.1
lambda_importance = 2.0
gamma = 0.35
n = 2
n_prime = 3

[obstacle_force]
factor = 10.0
sigma = 0.2
threshold = 3.0
"""


def pysocialforce_steppers(params: EnvParams, states, scene: int) -> dict[str, Callable]:
    """name -> one pysocialforce step of the 60 agents of ``scene`` (positions, velocities and
    waypoints of our arena as its agents' state and goals); empty if it cannot be imported."""
    try:
        with _quiet_import_dir():
            import pysocialforce as psf
    except Exception as err:  # noqa: BLE001 - any failure means "no peer", reported as such
        print(f"pysocialforce unavailable ({type(err).__name__}: {err}); no peer comparison")
        return {}
    s = jax.tree.map(lambda x: np.asarray(x[scene], np.float64), states)
    initial = np.concatenate([s.obstacle_pos, s.obstacle_vel, s.waypoints], axis=1)
    walls = [
        (params.x_min, params.x_max, params.y_min, params.y_min),
        (params.x_min, params.x_max, params.y_max, params.y_max),
        (params.x_min, params.x_min, params.y_min, params.y_max),
        (params.x_max, params.x_max, params.y_min, params.y_max),
    ]
    config = PYSF_CONFIG.format(
        radius=params.obstacle_radius,
        dt=params.dt,
        cap=params.speed_cap_factor,
        tau=params.relaxation_time,
    )
    out = {}
    with tempfile.NamedTemporaryFile("w", suffix=".toml", delete=False) as f:
        f.write(config)
    try:
        for name, obstacles in (("pysf_no_walls", None), ("pysf_walls", walls)):
            sim = psf.Simulator(initial.copy(), obstacles=obstacles, config_file=f.name)
            # Simulator.step_once appends every state to a history list; keep only the latest so
            # that a long benchmark measures stepping, not a growing list.
            peds = sim.peds

            def one_step(sim=sim, peds=peds):
                sim.step_once()
                del peds.ped_states[:-1], peds.group_states[:-1]

            out[name] = one_step
    finally:
        os.unlink(f.name)
    return out


# ---------------------------------------------------------------------------------------------


def rate(t: Timing, per_call: int) -> float:
    return per_call / t.median


def main() -> None:
    quick = quick_mode()
    repeats = 3 if quick else 9
    params = EnvParams()
    states, actions = batched_arenas(params, N_ENVS)
    scene = int(jnp.argmax(jnp.sum(states.active, axis=1)))  # the most crowded arena (60 active)
    key = jax.random.PRNGKey(0)

    one_raw, many_raw = full_step_fns(params, actions)
    one, many = jax.jit(one_raw), jax.jit(many_raw)
    rays_one, rays_many = scan_fns(params, states)
    origin = states.ego[:, :2]
    mesh = data_mesh()
    split = mesh.devices.size > 1

    print(f"compile time of the {N_ENVS}-env step ...", flush=True)
    compile_s = compile_seconds(one_raw, key, states, repeats=2 if quick else 3)

    print("full step and scan ...", flush=True)
    env_fns = {
        "full_scan": lambda: jax.block_until_ready(many(key, states)),
        "full_call": lambda: jax.block_until_ready(one(key, states)),
        "rays_scan": lambda: jax.block_until_ready(rays_many(origin)),
        "rays_call": lambda: jax.block_until_ready(rays_one(origin)),
    }
    per_call = {
        "full_scan": N_ENVS * SCAN_STEPS,
        "full_call": N_ENVS,
        "rays_scan": N_ENVS * SCAN_STEPS,
        "rays_call": N_ENVS,
    }
    number = {"full_scan": 1, "full_call": 5, "rays_scan": 1, "rays_call": 5}
    checks = {}
    if split:
        print(f"the batch split over {mesh.devices.size} host devices ...", flush=True)
        split_args = split_batch_args((key, states), mesh)
        checks["full_scan"] = same_results(many(key, states), many(*split_args))
        env_fns["full_scan_split"] = lambda: jax.block_until_ready(many(*split_args))
        per_call["full_scan_split"] = N_ENVS * SCAN_STEPS
        number["full_scan_split"] = 1
    env_t = interleaved(env_fns, repeats, number=number)

    print("crowd step vs pysocialforce ...", flush=True)
    crowd, crowd_same = crowd_fns(params, states, scene, mesh)
    if crowd_same is not None:
        checks["crowd_scan"] = crowd_same
    peers = pysocialforce_steppers(params, states, scene)
    contenders = {name: fn for name, (fn, _) in crowd.items()} | peers
    steps_per = {name: k for name, (_, k) in crowd.items()} | dict.fromkeys(peers, 1)
    # Each repeat lasts ~0.05-0.3 s for every contender.
    number = {
        "jax_single_call": 200,
        "jax_single_scan": 5,
        "jax_batch_scan": 1,
        "jax_batch_scan_split": 1,
    } | dict.fromkeys(peers, 20 if quick else 50)
    crowd_t = interleaved(contenders, repeats, number)

    body = render(
        compile_s,
        env_t,
        per_call,
        crowd_t,
        steps_per,
        scene,
        int(np.asarray(states.active[scene]).sum()),
        repeats,
        checks,
    )
    print(body)
    if quick:
        print("(--quick: BENCHMARKS.md not written)")
    else:
        write_section(HEADING, body)
        print(f"wrote {HEADING!r} in BENCHMARKS.md")


def split_label(checks: dict[str, bool], key: str, things: str = "arenas") -> str:
    """', the 256 arenas split over N host devices (bit-identical)' for a split contender."""
    same = "bit-identical" if checks.get(key) else "NOT bit-identical"
    return f", the {N_ENVS} {things} split over {jax.device_count()} host devices ({same})"


def render(compile_s, env_t, per_call, crowd_t, steps_per, scene, n_active, repeats, checks) -> str:
    layouts = [k for k in ("full_scan", "full_scan_split") if k in env_t]
    rates = {k: rate(env_t[k], per_call[k]) for k in layouts}
    best = max(rates, key=rates.get)
    extra = [
        f"Medians over {repeats} repeats (round-robin, after a warm-up call each); "
        "env-steps/s = environments advanced per second of wall time."
    ]
    if checks:
        extra.append(
            f"This process has {jax.device_count()} XLA host devices "
            f"(`XLA_FLAGS={HOST_DEVICES_FLAG}={jax.device_count()}`; the script asks for one "
            "per core unless XLA_FLAGS sets a count); the rows without a split run "
            "on the first. A split row runs the same jitted program with the arenas sharded "
            "along the batch (`raytold_jax.distributed.shard_batch`), after checking that it "
            "returns the one-device program's states, observations, rewards and flags bit for "
            "bit (20-step env scan and crowd scan): "
            + ", ".join(f"{k.replace('_', ' ')} {'yes' if v else 'NO'}" for k, v in checks.items())
            + "."
        )
    lines = section_preamble(COMMAND, extra)
    lines.append("")
    lines.append(
        markdown_table(
            ["what (EnvParams(), 256 envs)", "env-steps/s", "per call", "CPU cores busy"],
            [
                [
                    label,
                    fmt_rate(rate(env_t[key], per_call[key])),
                    fmt_ms(env_t[key].median),
                    f"{env_t[key].cores_used:.2f}",
                ]
                for label, key in (
                    (f"full step, {SCAN_STEPS} steps per call in lax.scan", "full_scan"),
                    (
                        f"full step, {SCAN_STEPS} steps per call in lax.scan"
                        + split_label(checks, "full_scan"),
                        "full_scan_split",
                    ),
                    ("full step, one step per call (Python dispatch included)", "full_call"),
                    (
                        f"LiDAR scan alone (vmap cast_rays), {SCAN_STEPS} per call in lax.scan",
                        "rays_scan",
                    ),
                    ("LiDAR scan alone, one per call", "rays_call"),
                )
                if key in env_t
            ],
        )
    )
    lines.append("")
    lines.append(
        f"Compile time of the jitted 256-env step "
        "(`jax.jit(vmap(step)).lower().compile()`,"
        f" median of fresh compiles): {compile_s:.2f} s."
    )
    lines.append("")
    judged = (
        f"split over {jax.device_count()} host devices"
        if best == "full_scan_split"
        else "on one device"
    )
    others = ", ".join(
        f"{'split' if k == 'full_scan_split' else 'one device'}: {fmt_rate(r)}"
        for k, r in rates.items()
    )
    lines.append(
        f"Goal ≥ {fmt_rate(GOAL_STEP_RATE)} env-steps/s for the full 256-env step (judged on "
        f"the faster layout, {judged}): "
        f"**{'met' if rates[best] >= GOAL_STEP_RATE else 'not met'}** ({others})."
    )
    lines.append("")
    lines.extend(render_peer(crowd_t, steps_per, scene, n_active, checks))
    lines.append("")
    lines.append(OPTIMISATION_NOTE.format(scan_steps=SCAN_STEPS))
    return "\n".join(lines)


def render_peer(crowd_t, steps_per, scene, n_active, checks) -> list[str]:
    lines = [
        "### Social-force step beside pysocialforce",
        "",
        f"One 60-agent scene (arena {scene} of the batch, {n_active} of 60 obstacles active; "
        "our step costs the same for any number active, pysocialforce steps all 60 as agents "
        "with our positions, velocities and waypoints as goals). Ours is `crowd_step`: goal, "
        "wall and pair forces, random force, speed cap, move, wall reflection, waypoint redraw. "
        "pysocialforce 1.1.2 (NumPy + numba, single-threaded) is configured alike: dt 0.1 s, "
        "radius 0.4 m, relaxation 0.5 s, speed cap 1.5x, groups off; its forces are its own "
        "(desired force, Moussaïd's social force, obstacle force), run with no obstacles and with "
        "the 4 walls as obstacle lines (10 points per m), all timed interleaved in one process.",
        "",
        "Per core: XLA may use both cores, pysocialforce one. The *conservative* ratio divides our "
        "throughput by 2 (both cores charged to us) and theirs by 1; the *measured* ratio uses "
        "env-steps per second of process CPU time (CPU / wall = 'cores busy').",
        "",
    ]
    rows = []
    names = {
        "jax_single_call": "ours, 1 scene, one jitted call per step (Python dispatch bound)",
        "jax_single_scan": f"ours, 1 scene, {SINGLE_SCAN_STEPS} steps per call in lax.scan",
        "jax_batch_scan": f"ours, 256 scenes batched (vmap), {SCAN_STEPS} steps per call",
        "jax_batch_scan_split": f"ours, 256 scenes batched (vmap), {SCAN_STEPS} steps per call"
        + split_label(checks, "crowd_scan", "scenes"),
        "pysf_no_walls": "pysocialforce, no obstacles",
        "pysf_walls": "pysocialforce, 4 walls as obstacles",
    }
    for name, t in crowd_t.items():
        r = rate(t, steps_per[name])
        rows.append(
            [
                names.get(name, name),
                fmt_rate(r),
                fmt_ms(1.0 / r),
                f"{t.cores_used:.2f}",
                fmt_rate(r / t.cores_used),
            ]
        )
    lines.append(
        markdown_table(
            [
                "contender",
                "env-steps/s (wall)",
                "wall time per env-step",
                "cores busy",
                "env-steps per CPU-second",
            ],
            rows,
        )
    )
    peers = [n for n in crowd_t if n.startswith("pysf")]
    if not peers:
        lines += ["", "pysocialforce could not be imported, so there is no peer ratio."]
        return lines
    lines += [
        "",
        markdown_table(
            [
                "ours vs peer",
                "raw (wall)",
                "per core, conservative (ours / 2)",
                "per core, measured",
            ],
            [
                [
                    f"{_short(names[ours])} vs {_short(names[peer])}",
                    f"{_ratio(crowd_t, steps_per, ours, peer, 1.0):.0f}x",
                    f"{_ratio(crowd_t, steps_per, ours, peer, 2.0):.0f}x",
                    f"{_ratio(crowd_t, steps_per, ours, peer, None):.0f}x",
                ]
                for ours in OURS
                if ours in crowd_t
                for peer in peers
            ],
        ),
    ]
    # Judged on the lower of the two per-core ratios: the conservative one is unfair to
    # pysocialforce when load leaves it less than a core, the measured one is noisier.
    # Of our two batched layouts, the better one counts.
    peer = "pysf_no_walls"
    judged = {
        ours: min(
            _ratio(crowd_t, steps_per, ours, peer, 2.0),
            _ratio(crowd_t, steps_per, ours, peer, None),
        )
        for ours in ("jax_batch_scan", "jax_batch_scan_split")
        if ours in crowd_t
    }
    best = max(judged.values())
    figures = ", ".join(
        f"{'split' if k.endswith('_split') else 'one device'}: {v:.0f}x" for k, v in judged.items()
    )
    lines += [
        "",
        f"Goal ≥ {GOAL_PEER_RATIO:.0f}x pysocialforce per env step per core (our batched step, "
        "the faster layout, vs its fastest setting, no obstacles; the lower of the two per-core "
        f"ratios): **{'met' if best >= GOAL_PEER_RATIO else 'not met'}** ({figures}).",
    ]
    return lines


def _short(label: str) -> str:
    """'ours, 1 scene, ...' -> '1 scene, ...'."""
    return label.split(",", 1)[1].strip()


def _ratio(crowd_t, steps_per, ours, peer, our_cores: float | None) -> float:
    """Ours over peer in env-steps per core; ``None``: per measured CPU-second."""
    r_ours = rate(crowd_t[ours], steps_per[ours])
    r_peer = rate(crowd_t[peer], steps_per[peer])
    if our_cores is None:
        return (r_ours / crowd_t[ours].cores_used) / (r_peer / crowd_t[peer].cores_used)
    return (r_ours / our_cores) / r_peer


if __name__ == "__main__":
    main()
