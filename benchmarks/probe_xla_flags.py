"""Does an XLA:CPU switch make the planners faster? (docs/raytold_attempts.md, "Latency").

    python benchmarks/probe_xla_flags.py

XLA reads ``XLA_FLAGS`` once per process, so each setting runs in a fresh child process, and a
no-flag child runs before the first setting and after every one, so each setting is compared
with the mean of the no-flag runs on either side of it (the machine drifts between processes).
Each child times MPPI and RAY-TOLD (alpha = 0.1, the shipped model; K = 256, H = 30, M = 3)
interleaved, medians of ``--repeats`` x 5 single-environment plan calls, and records the actions
of both planners on 8 start states, so a setting that changes the rounding can be told from one
that changes nothing. A setting whose process fails is reported as such. Prints a markdown
table; writes nothing into BENCHMARKS.md.

    python benchmarks/probe_xla_flags.py --pairs 5 --flags=--xla_cpu_prefer_vector_width=512

instead runs 5 alternating pairs of processes without and with one setting.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
from pathlib import Path

SETTINGS = [
    "--xla_cpu_experimental_ynn_fusion_type=dot",
    "--xla_cpu_experimental_ynn_fusion_type=dot,eltwise,reduce",
    "--xla_cpu_use_xnnpack=true",
    "--xla_cpu_prefer_vector_width=512",
    "--xla_cpu_use_onednn=true",
    "--xla_cpu_experimental_xnn_graph_fusion_mode=XNN_GRAPH_FUSION_MODE_GREEDY",
]


def child(repeats: int) -> None:
    """Time both planners under this process's XLA_FLAGS; print one JSON line."""
    import jax
    import numpy as np
    from common import interleaved

    from raytold_jax.env import EnvParams, reset
    from raytold_jax.evaluate.cli import DEFAULT_CKPT
    from raytold_jax.planner import PlannerConfig, init_plan_state, make_plan
    from raytold_jax.told import load_params

    env = EnvParams()
    model, model_cfg = load_params(DEFAULT_CKPT)
    obs, _ = reset(jax.random.PRNGKey(0), env)
    starts, _ = jax.vmap(reset, in_axes=(0, None))(jax.random.split(jax.random.PRNGKey(1), 8), env)
    key = jax.random.PRNGKey(2)
    configs = {"mppi": PlannerConfig(), "raytold": PlannerConfig(method="raytold", alpha=0.1)}
    timed, actions = {}, {}
    for name, cfg in configs.items():
        plan = jax.jit(make_plan(cfg, env, model_cfg))
        state = init_plan_state(obs, cfg)
        timed[name] = lambda f=plan, s=state: jax.block_until_ready(f(model, s, key))
        actions[name] = [
            np.asarray(plan(model, init_plan_state(o, cfg), key)[0]).tolist() for o in starts
        ]
    t = interleaved(timed, repeats, number=5)
    print(json.dumps({"ms": {k: 1e3 * v.median for k, v in t.items()}, "actions": actions}))


PLANNERS = ("mppi", "raytold")
CHILD_TIMEOUT_S = 600


def run_child(flags: str, repeats: int) -> dict | None:
    """One child process under ``XLA_FLAGS=flags``: its timings and actions, or None (reason on
    stderr) if it failed, timed out or printed nothing."""
    env = {**os.environ, "XLA_FLAGS": flags}
    cmd = [sys.executable, __file__, "--child", "--repeats", str(repeats)]
    try:
        done = subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=CHILD_TIMEOUT_S)
    except subprocess.TimeoutExpired:
        print(f"{flags or '(none)'}: timed out", file=sys.stderr, flush=True)
        return None
    lines = done.stdout.strip().splitlines()
    if done.returncode != 0 or not lines:
        print(f"{flags or '(none)'}: failed\n{done.stderr[-2000:]}", file=sys.stderr, flush=True)
        return None
    result = json.loads(lines[-1])
    print(f"{flags or '(none)'}: {result['ms']}", file=sys.stderr, flush=True)
    return result


def sweep(repeats: int) -> None:
    """Every setting between two no-flag children; a markdown table."""
    before = run_child("", repeats)
    rows = []
    for flags in SETTINGS:
        result, after = run_child(flags, repeats), run_child("", repeats)
        rows.append((flags, result, before, after))
        before = after
    print(
        "| `XLA_FLAGS` | MPPI | RAY-TOLD | MPPI, no flags (before / after) | RAY-TOLD, no flags "
        "(before / after) | vs no flags: MPPI, RAY-TOLD | actions (MPPI, RAY-TOLD) |"
    )
    print("|---|---|---|---|---|---|---|")
    for flags, result, before, after in rows:
        if result is None or before is None or after is None:
            which = "this setting" if result is None else "a no-flag neighbour"
            print(f"| `{flags}` | {which} failed (see stderr) | | | | | |")
            continue
        cells = [f"`{flags}`"]
        cells += [f"{result['ms'][n]:.2f} ms" for n in PLANNERS]
        cells += [f"{before['ms'][n]:.2f} / {after['ms'][n]:.2f} ms" for n in PLANNERS]
        ratios = [2 * result["ms"][n] / (before["ms"][n] + after["ms"][n]) for n in PLANNERS]
        cells.append(", ".join(f"{r:.2f}x" for r in ratios))
        same = [result["actions"][n] == before["actions"][n] for n in PLANNERS]
        cells.append(", ".join("same" if s else "differ" for s in same))
        print("| " + " | ".join(cells) + " |")


def pairs(flags: str, count: int, repeats: int) -> None:
    """``count`` pairs of (no flags, ``flags``) children, the order swapped every other pair;
    per pair, each planner's time with the flag over its time without."""
    ratios = {n: [] for n in PLANNERS}
    for i in range(count):
        order = ("", flags) if i % 2 == 0 else (flags, "")
        runs = dict(zip(order, (run_child(f, repeats) for f in order), strict=True))
        if None in runs.values():
            continue
        for n in PLANNERS:
            ratios[n].append(runs[flags]["ms"][n] / runs[""]["ms"][n])
            print(
                f"pair {i + 1}, {n}: {runs[flags]['ms'][n]:.2f} ms with, "
                f"{runs['']['ms'][n]:.2f} ms without"
            )
    for n in PLANNERS:
        if ratios[n]:
            print(
                f"{n}: median ratio with / without over {len(ratios[n])} pairs: "
                f"{statistics.median(ratios[n]):.2f}"
            )


def main() -> None:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument(
        "--repeats", type=int, default=9, help="timed repeats of 5 calls per child (default 9)"
    )
    parser.add_argument(
        "--pairs",
        type=int,
        default=0,
        help="instead of the sweep: this many alternating pairs of processes without and with "
        "--flags",
    )
    parser.add_argument(
        "--flags", default="", help="the XLA_FLAGS --pairs compares (use --flags=...)"
    )
    parser.add_argument("--child", action="store_true", help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.child:
        child(args.repeats)
    elif args.pairs:
        if not args.flags:
            parser.error("--pairs needs --flags=<XLA_FLAGS to compare>")
        pairs(args.flags, args.pairs, args.repeats)
    else:
        sweep(args.repeats)


if __name__ == "__main__":
    sys.path.insert(0, str(Path(__file__).parent))
    main()
