"""`make bench-roofline`: how far each hot piece is from what this CPU can do (issue 21).

For each piece (the 256-env step, the LiDAR scan, the crowd's social-force step, the MPPI
rollout, RAY-TOLD's terminal casts, the encoder, policy and Q passes, the latent policy unroll,
the whole MPPI and RAY-TOLD plans and the cpu preset's train update) it reports:

  - FLOPs, transcendentals and bytes from XLA's own cost analysis of the compiled program
    (``jax.jit(f).lower(*args).compile().cost_analysis()``). XLA counts a ``while`` loop's body
    once, whatever its trip count, so the analysed program is lowered with every ``lax.scan``
    fully unrolled (the timed program is the ordinary one); the matmul share is counted from the
    jaxpr (``dot_general``: 2 x output size x contraction size, scans multiplied by length);
  - the time measured, interleaved in one process with three ceilings measured the same way: a
    large fp32 matmul (FLOP/s), an elementwise exp/sqrt kernel (transcendentals per second, in
    cache) and a streaming multiply-add over arrays the size of the env step's (256, 60, 60)
    intermediates (memory bandwidth: XLA's bytes accessed per second);
  - the fraction of each ceiling reached, and the roofline bound: the larger of the compute time
    (its FLOPs at the matmul ceiling plus its transcendentals at the exp/sqrt ceiling) and the
    memory time (its bytes accessed at the bandwidth ceiling). The largest term names the
    ceiling that binds;
  - the matmul rate at each ``dot_general`` shape of the value pass, round-robin with the rest:
    16 independent copies per timed call (side by side) and one per call (one at a time, as the
    pass's chain of dots runs them), the pass's bound at the latter rates, its kernel profile
    split into the kernels around its dots and the others, and the RAY-TOLD plan's floor: its
    pieces, which wait on each other, at their strict bounds;
  - the value pass with less in it (without its LayerNorms and activations; its dots alone),
    and the pass, those two and the RAY-TOLD plan compiled with XLA:CPU's other kernel
    libraries (XLA's own dots instead of YNNPACK's), to tell the model's matmul shapes from
    the kernels that run them.

Also the compile times of the jitted plans (MPPI, RAY-TOLD) and of the train step, and the
RAY-TOLD plan's time to first result in fresh child processes without and with a warm
persistent compilation cache (whose plan outputs must match bit for bit). Every process calls
``pin_xla_cpu`` first, so what is measured is what users run.

Writes the "## Roofline (make bench-roofline)" section of BENCHMARKS.md; ``--quick``: few
repeats, no child processes, prints only.
"""

from __future__ import annotations

import contextlib
import gzip
import json
import math
import os
import re
import subprocess
import sys
import tempfile
import time
from collections import Counter
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import NamedTuple
from unittest import mock

sys.path.insert(0, str(Path(__file__).resolve().parent))
from common import host_cores_as_devices  # noqa: E402

from raytold_jax.reproducibility import pin_xla_cpu  # noqa: E402

if __name__ == "__main__":
    # Before JAX starts: one host device per core, so the batched pieces can also be timed
    # split over the cores (the unsplit pieces run on the first device, as in any process).
    host_cores_as_devices()
pin_xla_cpu()

import flax.linen as nn  # noqa: E402
import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402
from common import (  # noqa: E402
    BENCHMARKS_MD,
    GOAL_PEER_RATIO,
    GOAL_STEP_RATE,
    HOST_DEVICES_FLAG,
    ROOT,
    Timing,
    called_computations,
    calls_per_block,
    compile_seconds,
    entry_instructions,
    entry_kernels,
    fmt_ms,
    fmt_rate,
    interleaved,
    markdown_table,
    model_pieces,
    quick_mode,
    same_results,
    section_preamble,
    split_batch_args,
    write_section,
)

from raytold_jax.distributed import data_mesh  # noqa: E402
from raytold_jax.told import networks  # noqa: E402

HEADING = "## Roofline (make bench-roofline)"
# The batched pieces that are also timed with their batch (envs, or the planner's K samples)
# split over the host devices, and how they are named then.
SPLIT_PIECES = ("env steps in", "social-force steps in", "fused value pass")
SPLIT_SUFFIX = " [split over the host devices]"
COMMAND = "make bench-roofline"
MATMUL_NS = (512, 1024)  # the matmul ceiling: the faster of (N, N) @ (N, N) fp32
ELEMENTWISE_N = 1 << 20  # the elementwise ceiling: exp and sqrt over 4 MiB of fp32
STREAM_N = 1 << 20  # the bandwidth ceiling: 4 MiB in, 4 MiB out, as a (256, 60, 60) fp32 pass
STEP_KERNELS_SHOWN = 10
VALUE_KERNELS_SHOWN = 6
MEMORY_TERM_MAX_MATMUL_SHARE = 0.5  # pieces with more of their FLOPs in matmuls: no memory term
GOAL_RATIO = 2.0  # RAY-TOLD plan / MPPI plan
GOAL_PLAN_S = 10e-3
GOAL_MATMUL_FRACTION = 0.5
COMPILE_CACHE_GOAL_S = 10.0


# ---------------------------------------------------------------------------------------------
# Cost analysis


@contextlib.contextmanager
def unrolled_scans() -> Iterator[None]:
    """Within the block, every ``jax.lax.scan`` is fully unrolled (for the cost analysis only:
    XLA counts a loop body once)."""
    original = jax.lax.scan

    def scan(f, init, xs=None, length=None, reverse=False, unroll=1, **kwargs):
        return original(f, init, xs, length=length, reverse=reverse, unroll=True, **kwargs)

    jax.lax.scan = scan
    try:
        yield
    finally:
        jax.lax.scan = original


def _sub_jaxprs(value: object) -> list:
    if isinstance(value, jax.extend.core.ClosedJaxpr):
        return [value.jaxpr]
    if isinstance(value, jax.extend.core.Jaxpr):
        return [value]
    if isinstance(value, (tuple, list)):
        return [j for v in value for j in _sub_jaxprs(v)]
    return []


class DotShape(NamedTuple):
    """One ``dot_general`` as the jaxpr writes it: operand shapes and dimension numbers."""

    lhs: tuple[int, ...]
    rhs: tuple[int, ...]
    dimension_numbers: tuple  # ((lhs contracting, rhs contracting), (lhs batch, rhs batch))

    @property
    def flops(self) -> float:
        """2 x |output| x |contraction|."""
        (contract, rhs_contract), (batch, rhs_batch) = self.dimension_numbers
        lhs_free = [d for i, d in enumerate(self.lhs) if i not in contract and i not in batch]
        rhs_free = [
            d for i, d in enumerate(self.rhs) if i not in rhs_contract and i not in rhs_batch
        ]
        out = math.prod(self.lhs[i] for i in batch) * math.prod(lhs_free) * math.prod(rhs_free)
        return 2.0 * out * math.prod(self.lhs[i] for i in contract)

    def label(self) -> str:
        """e.g. "5 x (256 x [130]) @ ([130] x 256)": the batch sizes, then each operand's other
        sizes in the jaxpr's order, the contracted ones in brackets."""
        (contract, rhs_contract), (batch, rhs_batch) = self.dimension_numbers

        def operand(shape: tuple[int, ...], contracted: tuple, batched: tuple) -> str:
            sizes = [f"[{d}]" if i in contracted else str(d) for i, d in enumerate(shape)]
            return " x ".join(s for i, s in enumerate(sizes) if i not in batched)

        head = " x ".join(str(self.lhs[i]) for i in batch)
        lhs, rhs = operand(self.lhs, contract, batch), operand(self.rhs, rhs_contract, rhs_batch)
        body = f"({lhs}) @ ({rhs})"
        return f"{head} x {body}" if head else body


def dot_uses(jaxpr) -> Counter:
    """How many times each ``dot_general`` shape runs in a jaxpr: a scan's body times its
    length, a cond's branch with the most matmul FLOPs, a ``while`` body once (its trip count is
    not known from the jaxpr; the pieces here have none)."""
    uses: Counter = Counter()
    for eqn in jaxpr.eqns:
        if eqn.primitive.name == "dot_general":
            lhs, rhs = (v.aval.shape for v in eqn.invars)
            dims = tuple(tuple(map(tuple, pair)) for pair in eqn.params["dimension_numbers"])
            uses[DotShape(tuple(lhs), tuple(rhs), dims)] += 1
            continue
        subs = [dot_uses(j) for v in eqn.params.values() for j in _sub_jaxprs(v)]
        if not subs:
            continue
        if eqn.primitive.name == "cond":
            uses.update(max(subs, key=lambda c: sum(s.flops * n for s, n in c.items())))
        elif eqn.primitive.name == "scan":
            for sub in subs:
                uses.update({s: n * eqn.params["length"] for s, n in sub.items()})
        else:
            for sub in subs:
                uses.update(sub)
    return uses


def dot_flops(jaxpr) -> float:
    """Matmul FLOPs of a jaxpr (``dot_uses``, each 2 x |output| x |contraction|)."""
    return sum(shape.flops * n for shape, n in dot_uses(jaxpr).items())


def cost(fn: Callable, *args: object) -> dict[str, float]:
    """XLA's cost analysis of ``jax.jit(fn)`` with scans unrolled, plus the jaxpr's matmul
    FLOPs."""
    with unrolled_scans():
        jax.clear_caches()
        lowered = jax.jit(fn).lower(*args)
        analysis = lowered.compile().cost_analysis()
        jaxpr = jax.make_jaxpr(fn)(*args).jaxpr
    if isinstance(analysis, list):
        analysis = analysis[0]
    return {
        "flops": float(analysis.get("flops", 0.0)),
        "transcendentals": float(analysis.get("transcendentals", 0.0)),
        "bytes": float(analysis.get("bytes accessed", 0.0)),
        "dot_flops": dot_flops(jaxpr),
    }


_DTYPE_BYTES = {
    **dict.fromkeys(("pred", "s8", "u8"), 1),
    **dict.fromkeys(("bf16", "f16", "s16", "u16"), 2),
    **dict.fromkeys(("f32", "s32", "u32"), 4),
    **dict.fromkeys(("f64", "s64", "u64"), 8),
}
_ARRAY = re.compile(rf"\b({'|'.join(_DTYPE_BYTES)})\[([0-9,]*)\]")


def _shape_bytes(shape: str) -> int:
    return sum(
        _DTYPE_BYTES[dtype] * math.prod(int(d) for d in dims.split(",") if d)
        for dtype, dims in _ARRAY.findall(shape)
    )


class KernelUse(NamedTuple):
    """One top-level kernel of a compiled program: what it moves and how long it runs."""

    name: str  # HLO instruction name, as the profiler names its events
    what: str  # "op -> result shape", YNNPACK kernels marked
    ynn: bool  # handed to YNNPACK
    source: str  # the JAX operation it came from
    bytes_moved: int  # operands plus results: its term of XLA's "bytes accessed"
    seconds: float  # wall time per call, from the profiler (kernels may run concurrently)
    matmul: bool  # a dot, or a fusion with a dot inside


_COMPUTATION_HEAD = re.compile(r"^(?:ENTRY )?%([\w.\-]+) .*\{$")


def matmul_kernels(hlo_text: str) -> set[str]:
    """Names of the entry computation's instructions that are dots or run a computation with a
    dot in it, however deeply nested (a fusion XLA:CPU built around a matmul, a loop whose body
    holds one)."""
    direct, calls, current = set(), {}, None
    for line in hlo_text.splitlines():
        head = _COMPUTATION_HEAD.match(line)
        if head:
            current = None if line.startswith("ENTRY") else head.group(1)
            if current is not None:
                calls[current] = set()
        elif current is not None:
            calls[current] |= called_computations(line)
            if " dot(" in line:
                direct.add(current)

    def holds_dot(name: str, seen: frozenset = frozenset()) -> bool:
        if name in direct:
            return True
        return any(holds_dot(c, seen | {name}) for c in calls.get(name, ()) if c not in seen)

    return {
        k.name
        for k in entry_instructions(hlo_text)
        if k.op == "dot" or any(holds_dot(c) for c in k.called)
    }


def _short_shape(shape: str) -> str:
    """An HLO result shape without layouts; a tuple of more than two arrays (a loop's state)
    shortened to its first two and its count."""
    arrays = re.findall(r"\w+\[[0-9,]*\]", shape)
    if shape.startswith("(") and len(arrays) > 2:
        return f"({arrays[0]}, {arrays[1]}, … {len(arrays)} arrays)"
    return re.sub(r"[{][^{}]*[}]", "", shape)


def kernel_profile(fn: Callable, *args: object, calls: int = 20) -> list[KernelUse]:
    """The top-level kernels of ``jax.jit(fn)``'s compiled program, longest first.

    Bytes come from the compiled HLO (the kernel's operands and results); times from a
    ``jax.profiler`` trace of ``calls`` warm calls, which times each kernel (thunk) of XLA:CPU's
    runtime by its HLO name. A ``while`` loop is one entry (its body runs as one function)."""
    jitted = jax.jit(fn)
    text = jitted.lower(*args).compile().as_text()
    jax.block_until_ready(jitted(*args))
    with tempfile.TemporaryDirectory() as trace_dir:
        with jax.profiler.trace(trace_dir):
            for _ in range(calls):
                jax.block_until_ready(jitted(*args))
        trace = next(Path(trace_dir).rglob("*.trace.json.gz"))
        events = json.loads(gzip.decompress(trace.read_bytes()))["traceEvents"]
    busy: dict[str, float] = {}
    for event in events:
        if event.get("ph") == "X":  # complete events, durations in µs
            busy[event["name"]] = busy.get(event["name"], 0.0) + event["dur"] * 1e-6
    sizes = {k.name: _shape_bytes(k.shape) for k in entry_instructions(text)}
    with_dot = matmul_kernels(text)
    kernels = [
        KernelUse(
            k.name,
            f"{'YNNPACK ' if k.ynn else ''}{k.op} -> {_short_shape(k.shape)}",
            k.ynn,
            k.source,
            sizes[k.name] + sum(sizes.get(o, 0) for o in k.operands),
            busy.get(k.name, 0.0) / calls,
            k.name in with_dot,
        )
        for k in entry_kernels(text)
    ]
    return sorted(kernels, key=lambda k: (-k.seconds, -k.bytes_moved))


# XLA:CPU picks the kernel library of each compiled program from its compile options
# (``jax.jit(f).lower(*args).compile(options)``). jaxlib's default, which the pin leaves alone,
# hands the dots and the row reductions to YNNPACK. The value pass, its dot shapes and the
# RAY-TOLD plan are also timed under the other settings, to tell the model's matmul shapes
# from the kernels that run them.
YNN_KINDS_OPTION = "xla_cpu_experimental_ynn_fusion_type"
DEFAULT_LIBRARIES = "YNNPACK's dots and row reductions (XLA:CPU's default, shipped)"
OWN_DOTS = "YNNPACK's row reductions, XLA's own dots"
NO_YNNPACK = "no YNNPACK: XLA's own dots and reductions"
OTHER_LIBRARIES = {
    OWN_DOTS: {YNN_KINDS_OPTION: "LIBRARY_FUSION_TYPE_REDUCE"},
    NO_YNNPACK: {YNN_KINDS_OPTION: ""},
}
# A lone dot has no reduction, so these two settings give every dot kernel XLA:CPU has.
SHIPPED_DOTS, OWN_DOT_KERNELS = "YNNPACK's (shipped)", "XLA's own"
DOT_LIBRARIES = {SHIPPED_DOTS: None, OWN_DOT_KERNELS: OTHER_LIBRARIES[OWN_DOTS]}

DOTS_PER_CALL = 16  # independent copies of one matmul shape per timed call
SIDE_BY_SIDE, ONE_AT_A_TIME, CALL_OVERHEAD = "side by side", "one at a time", "call overhead"
SHAPE_FORMS = (SIDE_BY_SIDE, ONE_AT_A_TIME, CALL_OVERHEAD)


def shape_timers(shape: DotShape, options: dict | None = None) -> dict[str, Callable[[], object]]:
    """Three timed calls for one ``dot_general`` shape: the rate XLA:CPU's matmul reaches there,
    each program compiled with ``options`` (XLA:CPU compile options; None: the default).

    - ``SIDE_BY_SIDE``: ``DOTS_PER_CALL`` independent matmuls of ``shape`` in one program (each
      its own left operand, so XLA cannot merge them), dispatch spread over the copies. XLA:CPU
      runs independent kernels side by side on its thread pool, so two can share the cores.
    - ``ONE_AT_A_TIME``: one matmul per call, as the value pass runs its dots: each waits on the
      one before, so no two overlap.
    - ``CALL_OVERHEAD``: a call with the same operands that only writes an output of the dot's
      size, to subtract from ``ONE_AT_A_TIME``'s (the dot's own output write goes with it, so the
      difference errs low, as a bound must)."""
    keys = jax.random.split(jax.random.PRNGKey(0), DOTS_PER_CALL + 1)
    lhs = [jax.random.normal(k, shape.lhs, jnp.float32) for k in keys[1:]]
    rhs = jax.random.normal(keys[0], shape.rhs, jnp.float32)
    dims = shape.dimension_numbers

    def compiled(fn: Callable, *args: jax.Array) -> Callable:
        return jax.jit(fn).lower(*args).compile(options)

    program = compiled(lambda w, *xs: [jax.lax.dot_general(x, w, dims) for x in xs], rhs, *lhs)
    kernels = matmul_kernels(program.as_text())
    if len(kernels) != DOTS_PER_CALL:  # merged or split: the rate would not be one dot's
        raise RuntimeError(f"{shape.label()}: {len(kernels)} matmul kernels for {DOTS_PER_CALL}")
    one = compiled(lambda w, x: jax.lax.dot_general(x, w, dims), rhs, lhs[0])
    out = jax.eval_shape(lambda w, x: jax.lax.dot_general(x, w, dims), rhs, lhs[0])
    overhead = compiled(
        lambda w, x: jnp.full(out.shape, x.ravel()[0] + w.ravel()[0], out.dtype), rhs, lhs[0]
    )
    return {
        SIDE_BY_SIDE: lambda: jax.block_until_ready(program(rhs, *lhs)),
        ONE_AT_A_TIME: lambda: jax.block_until_ready(one(rhs, lhs[0])),
        CALL_OVERHEAD: lambda: jax.block_until_ready(overhead(rhs, lhs[0])),
    }


CORES_BUSY = "cores busy one at a time"


def dot_seconds(timed: dict) -> dict[str, float]:
    """Seconds per dot of one shape from ``shape_timers``' fastest repeats: side by side, and one
    at a time less the call overhead; also how many cores the one-at-a-time call kept busy.

    One at a time can come out faster than side by side (its one operand set stays in cache,
    where 16 copies' do not), and is kept as measured; only a difference at or below zero (the
    overhead's noise on a tiny dot) falls back to side by side."""
    side = timed[SIDE_BY_SIDE].best / DOTS_PER_CALL
    alone = timed[ONE_AT_A_TIME].best - timed[CALL_OVERHEAD].best
    return {
        SIDE_BY_SIDE: side,
        ONE_AT_A_TIME: alone if alone > 0 else side,
        CORES_BUSY: timed[ONE_AT_A_TIME].cores_used,
    }


def step_profile_text(
    kernels: list[KernelUse], total_s: float, xla_bytes: float, step_s: float, bw_peak: float
) -> str:
    """The paragraph above the env step's kernel table: totals, and the YNNPACK kernels' share
    (``total_s``: the kernels' summed time per call)."""
    total_b = sum(k.bytes_moved for k in kernels)
    ynn = [k for k in kernels if k.ynn]
    ynn_s = sum(k.seconds for k in ynn)
    ynn_b = sum(k.bytes_moved for k in ynn)
    return (
        f"The compiled 256-env step launches {len(kernels)} top-level kernels moving "
        f"{total_b / 1e6:.3g} MB in all (each kernel's operands and results; XLA's own total: "
        f"{xla_bytes / 1e6:.3g} MB). A `jax.profiler` trace times each kernel by its HLO name: "
        f"their times add up to {fmt_ms(total_s)} per call, against {fmt_ms(step_s)} measured "
        "above (XLA:CPU runs independent kernels side by side on its thread pool, and between "
        f"kernels it waits on their inputs). The {len(ynn)} kernels XLA:CPU hands to YNNPACK "
        f"(its reductions, with whatever elementwise work it fuses into them) take "
        f"{ynn_s / total_s:.0%} of the kernel time and move "
        f"{ynn_b / max(total_b, 1):.0%} of the bytes. At the bandwidth ceiling "
        f"({bw_peak / 1e9:.3g} GB/s) every kernel together would take "
        f"{fmt_ms(total_b / bw_peak)}. The longest, with the JAX operation each came from:"
    )


# ---------------------------------------------------------------------------------------------
# The pieces


def roofline_planner():
    """RAY-TOLD as it ships for the default model: the paper's (simulator) regime at its
    shipped alpha."""
    from raytold_jax.evaluate.cli import SHIPPED_ALPHA
    from raytold_jax.planner import paper_config

    return paper_config(SHIPPED_ALPHA["simulator"])


def pieces() -> tuple[dict, dict, dict]:
    """name -> (fn, args, per-use count, note); plus the full plans and the train pieces."""
    from bench_env import (
        SCAN_STEPS,
        batched_arenas,
        batched_crowd_step,
        full_step_fns,
        scan_fns,
        scanned_crowd_steps,
    )

    from raytold_jax.env import EnvParams, action_bounds, goal_from_observation, reset
    from raytold_jax.evaluate.cli import DEFAULT_CKPT
    from raytold_jax.planner import init_plan_state, make_plan, paper_config
    from raytold_jax.planner.hypotheses import obstacle_snapshot
    from raytold_jax.planner.mppi import rollout
    from raytold_jax.told import load_params

    params_env = EnvParams()
    n_envs = 256
    states, actions = batched_arenas(params_env, n_envs)
    step_raw, steps_raw = full_step_fns(params_env, actions)
    rays_one, _ = scan_fns(params_env, states)
    crowd, crowd_args = batched_crowd_step(params_env, states)
    key = jax.random.PRNGKey(0)

    model, model_cfg = load_params(DEFAULT_CKPT)
    cfg = roofline_planner()
    k = cfg.num_samples
    obs, env_state = reset(jax.random.PRNGKey(0), params_env)
    hyp = obstacle_snapshot(env_state)
    ego, goal = obs[:4], goal_from_observation(obs)
    bounds = action_bounds(params_env)
    plan_actions = jnp.clip(
        jax.random.normal(jax.random.PRNGKey(4), (k, cfg.horizon, 2)) * jnp.asarray(cfg.noise_std),
        -bounds,
        bounds,
    )
    model_side = model_pieces(model, model_cfg, obs, hyp, cfg, params_env)
    m = cfg.iterations

    out = {
        f"env step, {n_envs} envs (`vmap(step)`)": (
            step_raw,
            (key, states),
            n_envs,
            "env-steps",
        ),
        # What `make bench-env`'s headline rate and training run: no dispatch between steps.
        f"{SCAN_STEPS} env steps in `lax.scan`, {n_envs} envs": (
            steps_raw,
            (key, states),
            n_envs * SCAN_STEPS,
            "env-steps",
        ),
        f"LiDAR scan, {n_envs} envs (`vmap(cast_rays)`)": (
            rays_one,
            (states.ego[:, :2],),
            n_envs,
            "scans",
        ),
        f"social force (`crowd_step`), {n_envs} envs": (
            crowd,
            crowd_args,
            n_envs,
            "env-steps",
        ),
        f"{SCAN_STEPS} social-force steps in `lax.scan`, {n_envs} envs": (
            *scanned_crowd_steps(params_env, states),
            n_envs * SCAN_STEPS,
            "env-steps",
        ),
        f"MPPI rollout, K = {k}, H = {cfg.horizon}": (
            lambda e, g, h, a: rollout(e, g, h, a, cfg, params_env),
            (ego, goal, hyp, plan_actions),
            m,
            "per plan",
        ),
        f"terminal casts, K = {k}": (*model_side["casts"], m, "per plan"),
        f"encoder + policy + Q (fused value pass), K = {k}": (*model_side["value"], m, "per plan"),
        "… encoder h(x)": (*model_side["encoder"], m, "per plan"),
        "… policy π(z)": (*model_side["policy"], m, "per plan"),
        f"… {model_cfg.num_q} Q heads (logits)": (*model_side["q"], m, "per plan"),
        f"u^π: latent policy unroll, H = {cfg.horizon}": (*model_side["unroll"], 1, "per plan"),
    }
    plans = {}
    for name, pcfg in (("MPPI plan", paper_config()), (f"RAY-TOLD plan (α = {cfg.alpha:g})", cfg)):
        plan = make_plan(pcfg, params_env, model_cfg)
        plans[name] = (plan, (model, init_plan_state(obs, pcfg, env_state), key), 1, "plan")
    return out, plans, {"model_cfg": model_cfg, "ckpt": DEFAULT_CKPT, "iterations": m}


def train_pieces() -> dict:
    """The cpu preset's train step and one update (buffer sample + ``update``) on its own."""
    from raytold_jax.train.config import preset
    from raytold_jax.train.loop import make_train

    cfg = preset("cpu")
    trainer = make_train(cfg)
    carry = jax.jit(trainer.init)(jax.random.key(0))
    yes, no = jnp.bool_(True), jnp.bool_(False)
    collect = jax.jit(trainer.step)
    for _ in range(20):  # a few windows in the buffer (their content does not change the cost)
        carry, _ = collect(carry, yes, no)

    return {
        "train": (
            f"train update, cpu preset (batch {cfg.batch_size}, MLP {cfg.told.hidden_dim})",
            trainer.sampled_update,
            (carry.agent, carry.buffer, jax.random.PRNGKey(5)),
        ),
        "step": (trainer.step, (carry, no, yes)),
        "n_envs": cfg.n_envs,
    }


# ---------------------------------------------------------------------------------------------
# The value pass with less in it: what its dots leave for the rest


ABLATIONS = "ablation"  # timer keys (ABLATIONS, name)
ABLATION_WITHOUT_NORMS = (
    "without its LayerNorms and activations (SimNorm, softmax, normalisation kept)"
)
ABLATION_DOTS_ALONE = "its dots alone with their biases, chained as in the pass"
NO_REWRITE_OF_NORMS = "; so no rewrite of them alone could meet the goal"


class MLPWithoutNorms(networks.MLP):
    """``told.networks.MLP`` with its LayerNorms and hidden activations left out (the head's
    SimNorm kept), with the same parameter names: the model as if they cost nothing."""

    @nn.compact
    def __call__(self, x: jax.Array) -> jax.Array:
        for width in self.hidden:
            x = nn.Dense(width)(x)
        x = nn.Dense(self.out)(x)
        return x if self.head_act is None else self.head_act(x)


def networks_without_norms() -> contextlib.AbstractContextManager:
    """While tracing inside this block, the TOLD networks are built without their LayerNorms
    and hidden activations (``told.networks`` builds its modules from ``MLP`` at each call)."""
    return mock.patch.object(networks, "MLP", MLPWithoutNorms)


def dense_chain(layers: dict, x: jax.Array) -> jax.Array:
    """``x`` through a module's Dense layers alone, ``Dense_0`` first: x @ kernel + bias."""
    for i in range(sum(name.startswith("Dense_") for name in layers)):
        x = x @ layers[f"Dense_{i}"]["kernel"] + layers[f"Dense_{i}"]["bias"]
    return x


def value_dots_alone(model: dict, features: jax.Array) -> jax.Array:
    """The fused value pass's dots with nothing between them: the encoder's Dense layers on
    the normalised features (K, feature_dim), the policy's on the latents, each Q head's on
    (latent, first two policy outputs); the logits (num_q, K, num_bins)."""
    z = dense_chain(model["encoder"], features)
    action = dense_chain(model["policy"], z)[:, :2]
    za = jnp.concatenate([z, action], axis=-1)
    return jax.vmap(dense_chain, in_axes=(0, None))(model["q"], za)


def value_ablations(
    value: tuple[Callable, tuple], model_cfg: object
) -> dict[str, tuple[Callable, tuple]]:
    """The fused value pass ``(fn, (model, terminal_obs))`` with less in it, each ``(fn,
    args)``: without its LayerNorms and activations (the most a rewrite of them could gain),
    and its dots alone with their biases, on features normalised beforehand and without the
    value's decode (the most a rewrite of everything but the dots could gain)."""
    from raytold_jax.told.normalize import normalize_observation

    value_fn, (model, terminal_obs) = value

    def without_norms(m: dict, o: jax.Array) -> jax.Array:
        with networks_without_norms():
            return value_fn(m, o)

    features = jax.jit(normalize_observation, static_argnums=1)(terminal_obs, model_cfg)
    return {
        ABLATION_WITHOUT_NORMS: (without_norms, (model, terminal_obs)),
        ABLATION_DOTS_ALONE: (value_dots_alone, (model, features)),
    }


LIBRARIES = "libraries"  # timer keys (LIBRARIES, setting, program)
PASS_AS_SHIPPED = "as `plan` runs it"
RAYTOLD_PLAN = "RAY-TOLD plan"


def library_variants(
    programs: dict[str, tuple[Callable, tuple]],
) -> dict[tuple[str, str], tuple[Callable, bool]]:
    """Each ``name -> (fn, args)`` compiled under each of ``OTHER_LIBRARIES``: ``(setting,
    name) -> (compiled, same)``, ``same`` telling whether its results match the default
    compile's bit for bit."""
    out = {}
    for name, (fn, args) in programs.items():
        lowered = jax.jit(fn).lower(*args)
        reference = lowered.compile()(*args)
        for setting, options in OTHER_LIBRARIES.items():
            compiled = lowered.compile(options)
            out[setting, name] = (compiled, same_results(reference, compiled(*args)))
    return out


# ---------------------------------------------------------------------------------------------
# Ceilings


def ceilings() -> dict:
    out = {}
    for n in MATMUL_NS:
        a = jax.random.normal(jax.random.PRNGKey(0), (n, n), jnp.float32)
        b = jax.random.normal(jax.random.PRNGKey(1), (n, n), jnp.float32)
        out[f"ceiling: fp32 matmul {n}²"] = (lambda p, q: p @ q, (a, b))
    x = jax.random.uniform(jax.random.PRNGKey(2), (ELEMENTWISE_N,), jnp.float32)
    out[f"ceiling: elementwise exp/sqrt, {ELEMENTWISE_N} fp32"] = (
        lambda v: jnp.sqrt(jnp.exp(-v * v) + v),
        (x,),
    )
    y = jax.random.uniform(jax.random.PRNGKey(3), (STREAM_N,), jnp.float32)
    out[f"ceiling: streaming multiply-add, {STREAM_N} fp32"] = (lambda v: v * 1.5 + 0.5, (y,))
    return out


# ---------------------------------------------------------------------------------------------
# Compile cache: fresh child processes


def compile_child(cache_dir: str) -> None:
    """In this (fresh) process: the RAY-TOLD plan's time to first result; prints JSON."""
    from raytold_jax.reproducibility import enable_compilation_cache

    start = time.perf_counter()
    if cache_dir != "none":
        enable_compilation_cache(cache_dir)
    from raytold_jax.env import EnvParams, reset
    from raytold_jax.evaluate.cli import DEFAULT_CKPT
    from raytold_jax.planner import init_plan_state, make_plan
    from raytold_jax.told import load_params

    model, model_cfg = load_params(DEFAULT_CKPT)
    cfg = roofline_planner()
    obs, env_state = reset(jax.random.PRNGKey(0), EnvParams())
    plan = jax.jit(make_plan(cfg, EnvParams(), model_cfg))
    state = init_plan_state(obs, cfg, env_state)
    ready = time.perf_counter()
    action, new_state = jax.block_until_ready(plan(model, state, jax.random.PRNGKey(1)))
    first = time.perf_counter() - ready
    digest = np.concatenate([np.asarray(action).ravel(), np.asarray(new_state.mean).ravel()])
    print(
        json.dumps(
            {
                "first_call_s": first,
                "total_s": time.perf_counter() - start,
                "out": digest.tobytes().hex(),
            }
        )
    )


def compile_cache_runs() -> dict:
    """Two fresh processes without a cache, one filling an empty cache, two with it warm."""

    def child(cache: str) -> dict:
        args = [sys.executable, __file__, "--compile-child", cache]
        out = subprocess.run(args, check=True, capture_output=True, text=True, cwd=ROOT).stdout
        return json.loads(out.strip().splitlines()[-1])

    # Under runs/, where the planner's own cache lives (a fresh clone has no runs/ yet).
    (ROOT / "runs").mkdir(exist_ok=True)
    with tempfile.TemporaryDirectory(dir=ROOT / "runs") as cache:
        runs = {
            "no cache": [child("none"), child("none")],
            "cache, cold (fills it)": [child(cache)],
            "cache, warm": [child(cache), child(cache)],
        }
    outs = {r["out"] for rs in runs.values() for r in rs}
    return {"runs": runs, "identical": len(outs) == 1}


# ---------------------------------------------------------------------------------------------


def pysf_rate() -> tuple[float | None, str]:
    """pysocialforce's env-steps/s (no obstacles, one core) as `make bench-env` last recorded it
    in BENCHMARKS.md (so timed under that run's load), or None when it has no record."""
    text = BENCHMARKS_MD.read_text() if BENCHMARKS_MD.exists() else ""
    found = re.search(r"\| pysocialforce, no obstacles \| ([\d ]+) \|", text)
    if found:
        return float(found.group(1).replace(" ", "")), "as recorded by `make bench-env`"
    return None, "not measured"


def main() -> None:
    quick = quick_mode()
    repeats = 3 if quick else 9
    timers: dict[str, Callable[[], object]] = {}
    costs: dict[str, dict] = {}
    uses: dict[str, tuple[int, str]] = {}
    raw: dict[str, tuple[Callable, tuple]] = {}

    named, plans, info = pieces()
    train = train_pieces()
    for name, (fn, args) in ceilings().items():
        raw[name] = (fn, args)
        uses[name] = (1, "")
    for name, (fn, args, count, unit) in {**named, **plans}.items():
        raw[name] = (fn, args)
        uses[name] = (count, unit)
    train_name, train_fn, train_args = train["train"]
    raw[train_name] = (train_fn, train_args)
    uses[train_name] = (1, "update")

    print("compile times ...", flush=True)
    compiles = {}
    for name, (fn, args, _, _) in plans.items():
        compiles[f"jitted {name}"] = compile_seconds(fn, *args, repeats=1 if quick else 2)
    step_fn, step_args = train["step"]
    compiles["jitted train step, cpu preset"] = compile_seconds(step_fn, *step_args, repeats=1)

    print("cost analysis ...", flush=True)
    for name, (fn, args) in raw.items():
        costs[name] = cost(fn, *args)
    jax.clear_caches()  # drop the unrolled programs: the timed ones are the ordinary ones
    step_name = next(n for n in raw if n.startswith("env step,"))
    env_step_fn, env_step_args = raw[step_name]
    profile_calls = 5 if quick else 20
    value_name = next(n for n in raw if "fused value pass" in n)
    value_fn, value_args = raw[value_name]
    profiles = {
        "step": kernel_profile(env_step_fn, *env_step_args, calls=profile_calls),
        "value": kernel_profile(value_fn, *value_args, calls=profile_calls),
    }
    value_dots = dot_uses(jax.make_jaxpr(value_fn)(*value_args).jaxpr)

    print("timing ...", flush=True)
    ablations = value_ablations((value_fn, value_args), info["model_cfg"])
    programs = {**raw, **{(ABLATIONS, name): piece for name, piece in ablations.items()}}
    jitted = {key: jax.jit(fn) for key, (fn, _) in programs.items()}
    for key, (_, args) in programs.items():
        timers[key] = lambda f=jitted[key], a=args: jax.block_until_ready(f(*a))
    plan_name = next(n for n in raw if n.startswith(RAYTOLD_PLAN))
    by_library = {PASS_AS_SHIPPED: raw[value_name], **ablations, RAYTOLD_PLAN: raw[plan_name]}
    print("the value pass and the RAY-TOLD plan under other kernel libraries ...", flush=True)
    variants = library_variants(by_library)
    for (setting, name), (compiled, _) in variants.items():
        timers[LIBRARIES, setting, name] = lambda f=compiled, a=by_library[name][1]: (
            jax.block_until_ready(f(*a))
        )
    for shape in value_dots:
        for library, options in DOT_LIBRARIES.items():
            for form, timer in shape_timers(shape, options).items():
                if form != CALL_OVERHEAD or library == SHIPPED_DOTS:  # it holds no dot
                    timers[shape, library, form] = timer
    split_same = {}
    mesh = data_mesh()
    if mesh.devices.size > 1:
        print(f"the batched pieces split over {mesh.devices.size} host devices ...", flush=True)
        for name in (n for n in raw if any(f in n for f in SPLIT_PIECES)):
            args, f = raw[name][1], jitted[name]
            split_args = split_batch_args(args, mesh)
            split_same[name] = same_results(f(*args), f(*split_args))
            timers[f"{name}{SPLIT_SUFFIX}"] = lambda f=f, a=split_args: jax.block_until_ready(f(*a))
    numbers = {name: calls_per_block(t) for name, t in timers.items()}
    timed = interleaved(timers, repeats, numbers)
    profiles["shapes"] = {
        "value": value_dots,
        "alone": {
            shape: {
                library: dot_seconds(
                    {
                        form: timed[shape, SHIPPED_DOTS if form == CALL_OVERHEAD else library, form]
                        for form in SHAPE_FORMS
                    }
                )
                for library in DOT_LIBRARIES
            }
            for shape in value_dots
        },
    }
    for key in [k for k in timed if isinstance(k, tuple) and k[0] in value_dots]:
        del timed[key]
    profiles["ablations"] = {name: timed.pop((ABLATIONS, name)) for name in ablations}
    profiles["libraries"] = {
        "default": {
            PASS_AS_SHIPPED: timed[value_name],
            **profiles["ablations"],
            RAYTOLD_PLAN: timed[plan_name],
        },
        "timed": {key: timed.pop((LIBRARIES, *key)) for key in variants},
        "same": {key: same for key, (_, same) in variants.items()},
        "plan": plan_name,
    }

    cache = None if quick else compile_cache_runs()
    peer, peer_source = pysf_rate()
    splits = {name: (timed.pop(f"{name}{SPLIT_SUFFIX}"), same) for name, same in split_same.items()}
    body = render(
        costs, timed, uses, compiles, cache, peer, peer_source, info, repeats, profiles, splits
    )
    print(body)
    if quick:
        print("(--quick: BENCHMARKS.md not written)")
    else:
        write_section(HEADING, body)
        print(f"wrote {HEADING!r} in BENCHMARKS.md")


def bound_at_shapes(
    uses: Counter,
    alone: dict,
    piece_cost: dict,
    mm_peak: float,
    tr_peak: float,
    chained_s: float = math.inf,
) -> tuple[float, float]:
    """(its dots' time, its lower bound), in seconds, for a piece whose ``dot_general``s run one
    at a time at the rates timed for their shapes (``alone``: ``dot_seconds`` per shape), or in
    ``chained_s`` where the chain of them was timed faster than that sum; the rest of its FLOPs
    at the matmul ceiling and its transcendentals at the exp/sqrt ceiling."""
    dots_s = min(sum(n * alone[shape][ONE_AT_A_TIME] for shape, n in uses.items()), chained_s)
    rest_s = (piece_cost["flops"] - piece_cost["dot_flops"]) / mm_peak
    return dots_s, dots_s + rest_s + piece_cost["transcendentals"] / tr_peak


def chained_dots_seconds(profiles: dict) -> float:
    """The fastest repeat (s) of the value pass's dots alone, chained as in the pass, under any
    kernel library (``profiles``' ``"ablations"`` and ``"libraries"`` timings). XLA's own dots
    run faster chained than one at a time, so this also caps the bound's dot term."""
    chains = [profiles["ablations"][ABLATION_DOTS_ALONE]] + [
        timing
        for (_, name), timing in profiles["libraries"]["timed"].items()
        if name == ABLATION_DOTS_ALONE
    ]
    return min(timing.best for timing in chains)


def fastest_dots(by_library: dict) -> dict:
    """Per shape, the ``dot_seconds`` of the dot library that ran it fastest one at a time
    (``by_library``: shape -> library -> ``dot_seconds``)."""
    return {
        shape: min(times.values(), key=lambda t: t[ONE_AT_A_TIME])
        for shape, times in by_library.items()
    }


def value_shapes_text(
    profiles: dict, value_cost: dict, value_timing: Timing, mm_peak: float, tr_peak: float
) -> dict:
    """The value pass against the matmul rate of its own shapes: its lower bound there and the
    lines and tables of the section's subsection on it."""
    shapes, kernels = profiles["shapes"], profiles["value"]
    uses, by_library = shapes["value"], shapes["alone"]
    shipped_library, own_library = DOT_LIBRARIES
    shipped = {shape: times[shipped_library] for shape, times in by_library.items()}
    own = {shape: times[own_library] for shape, times in by_library.items()}
    fastest = fastest_dots(by_library)
    rows = []
    for shape, n in sorted(uses.items(), key=lambda item: -item[0].flops * item[1]):
        side, one = shipped[shape][SIDE_BY_SIDE], shipped[shape][ONE_AT_A_TIME]
        own_one = own[shape][ONE_AT_A_TIME]
        rows.append(
            [
                f"`{shape.label()}`",
                str(n),
                f"{shape.flops / 1e6:.3g}",
                fmt_ms(side),
                f"{shape.flops / side / mm_peak:.0%}",
                fmt_ms(one),
                _gflops(shape.flops / one),
                f"{shape.flops / one / mm_peak:.0%}",
                f"{shipped[shape][CORES_BUSY]:.2f}",
                fmt_ms(own_one),
                f"{shape.flops / own_one / mm_peak:.0%}",
                f"{own[shape][CORES_BUSY]:.2f}",
            ]
        )
    flops = value_cost["flops"]

    def summed(per_shape: dict, form: str = ONE_AT_A_TIME) -> float:  # the pass's dots, s
        return sum(n * per_shape[shape][form] for shape, n in uses.items())

    chained_s = chained_dots_seconds(profiles)
    dots_s, bound = bound_at_shapes(uses, fastest, value_cost, mm_peak, tr_peak, chained_s)
    shapes_s, shipped_dots_s, own_dots_s = summed(fastest), summed(shipped), summed(own)
    side_s = summed(shipped, SIDE_BY_SIDE)
    dot_kernels = [k for k in kernels if k.matmul]
    rest = [k for k in kernels if not k.matmul]
    in_dots, in_rest = sum(k.seconds for k in dot_kernels), sum(k.seconds for k in rest)
    lines = [
        "### The value pass at the model's own matmul shapes",
        "",
        f"The fused value pass runs {sum(uses.values())} `dot_general`s "
        f"({len(uses)} shapes, {value_cost['dot_flops'] / 1e9:.3g} GFLOP), and each waits on "
        "the one before (encoder, then policy, then the Q heads on both): no two of them can "
        "run at once. Each shape was timed round-robin with the pieces and the ceilings above, "
        "its fastest repeat taken as for the ceilings, in two forms: "
        f"{DOTS_PER_CALL} independent copies in one program (*side by side*: XLA:CPU runs "
        "independent kernels at once on its thread pool, so two can share the cores), and one "
        "per call less the time of a call that only writes an output of the same size (*one at "
        "a time*, as the pass runs them, with the cores that call kept busy); one at a time "
        "also with XLA's own dot kernels instead of YNNPACK's (the compile option of the "
        "kernel-library table below). One at a time the pass's dots take "
        f"{fmt_ms(shipped_dots_s)} with YNNPACK's kernels, as shipped ({fmt_ms(side_s)} side "
        f"by side), and {fmt_ms(own_dots_s)} with XLA's own; each at the faster of the two, "
        f"{fmt_ms(shapes_s)}. Chained as in the pass, with their biases (the tables below), "
        f"their fastest repeat under any library took {fmt_ms(chained_s)}. The faster of "
        f"these, {fmt_ms(dots_s)}, is {_gflops(value_cost['dot_flops'] / dots_s)} GFLOP/s, "
        f"{value_cost['dot_flops'] / dots_s / mm_peak:.0%} of the matmul ceiling. With the rest "
        f"of its FLOPs at the matmul ceiling and its transcendentals at the exp/sqrt ceiling "
        f"({fmt_ms(bound - dots_s)}), the pass cannot run faster than **{fmt_ms(bound)}** "
        f"at the rates this run measured for its dots: at most "
        f"{flops / bound / mm_peak:.0%} of the matmul ceiling.",
        "",
        markdown_table(
            [
                "shape (jaxpr operands)",
                "uses",
                "MFLOP",
                "side by side: time per dot",
                "side by side: of matmul ceiling",
                "one at a time: time per dot",
                "one at a time: GFLOP/s",
                "one at a time: of matmul ceiling",
                "one at a time: cores busy",
                "XLA's own dots, one at a time: time per dot",
                "XLA's own dots: of matmul ceiling",
                "XLA's own dots: cores busy",
            ],
            rows,
        ),
        "",
        f"In the compiled pass ({len(kernels)} kernels, profiled like the env step), the "
        f"{len(dot_kernels)} kernels built around its dots take {fmt_ms(in_dots)} per call "
        "(with the LayerNorm and activation work XLA fuses into them), against "
        f"{fmt_ms(shipped_dots_s)} for YNNPACK's dots one at a time; the other {len(rest)} "
        f"kernels take {fmt_ms(in_rest)}. The longest of those:",
        "",
        markdown_table(
            ["kernel", "from", "op -> result", "time per call", "MB moved"],
            [
                [
                    f"`{k.name}`",
                    f"`{k.source}`" if k.source else "",
                    k.what,
                    fmt_ms(k.seconds),
                    f"{k.bytes_moved / 1e6:.3g}",
                ]
                for k in rest[:VALUE_KERNELS_SHOWN]
            ],
        ),
        "",
        *ablation_lines(value_cost["flops"] / mm_peak, value_timing, profiles["ablations"]),
        *library_lines(value_cost["flops"] / mm_peak, profiles["libraries"]),
    ]
    return {"bound": bound, "rest_s": in_rest, "lines": lines}


def ablation_verdict(
    *,
    shipped_s: float,
    without_s: float,
    alone_s: float,
    alone_best_s: float,
    transcendentals_s: float,
    between_s: float,
    at_ceiling_s: float,
) -> str:
    """The goal line's sentences on what stands between the value pass and its goal, from
    medians (s) as the goal is judged: the shipped pass, the pass without its LayerNorms and
    activations, its dots alone (and their fastest repeat); the pass's transcendentals at the
    exp/sqrt ceiling, its profiled kernels between the dots, and the shipped pass's FLOPs at
    the matmul ceiling (``at_ceiling_s``). Empty when the pass meets the goal."""
    goal_s = at_ceiling_s / GOAL_MATMUL_FRACTION
    if shipped_s <= goal_s:
        return ""

    def share(seconds: float) -> str:  # of the matmul ceiling, at the shipped pass's FLOPs
        return f"{at_ceiling_s / seconds:.1%}"

    without = (
        f" With its LayerNorms and activations deleted, the pass would take {fmt_ms(without_s)} "
        f"({share(without_s)} of the ceiling at the shipped pass's FLOPs"
    )
    alone = (
        f" Chained as the pass runs them, its dots alone with their biases take "
        f"{fmt_ms(alone_s)} ({share(alone_s)}; {fmt_ms(alone_best_s)} at their fastest)"
    )
    floor_s, floor_best_s = alone_s + transcendentals_s, alone_best_s + transcendentals_s
    if without_s > goal_s:
        without += NO_REWRITE_OF_NORMS
    elif floor_s <= goal_s and shipped_s > without_s:
        without += (
            f"; the goal leaves them {(goal_s - without_s) / (shipped_s - without_s):.0%} of the "
            "time they take now"
        )
    without += ")."
    if floor_s > goal_s:
        return (
            without + alone + f"; with the pass's transcendentals at the exp/sqrt ceiling "
            f"({fmt_ms(transcendentals_s)}) that is {fmt_ms(floor_s)}, more than the goal's "
            f"{fmt_ms(goal_s)}: on this run's medians no rewrite of the kernels between the dots "
            "could meet the goal on its own, and the dots themselves would have to run faster "
            f"(from the fastest repeat: {fmt_ms(floor_best_s)} against {fmt_ms(goal_s)})."
        )
    return (
        f" What stands between is mostly the {fmt_ms(between_s)} of kernels between the dots "
        "(LayerNorm statistics, activations, softmax, layout copies: the table above)."
        + without
        + alone
        + f": the goal's {fmt_ms(goal_s)} leaves the rest of the pass "
        f"{fmt_ms(goal_s - alone_s)} (its transcendentals need {fmt_ms(transcendentals_s)} at "
        f"the exp/sqrt ceiling), against the {fmt_ms(shipped_s - alone_s)} it takes now."
    )


def ablation_lines(at_ceiling_s: float, shipped: Timing, ablations: dict) -> list[str]:
    """The value pass as shipped and with less in it (``value_ablations``' timings), each as
    the share of the matmul ceiling the shipped pass would reach at its time (``at_ceiling_s``:
    the shipped pass's FLOPs at the ceiling)."""
    rows = [
        [
            label,
            fmt_ms(timing.median),
            fmt_ms(timing.best),
            f"{at_ceiling_s / timing.median:.1%}",
            f"{at_ceiling_s / timing.best:.1%}",
            f"{timing.cores_used:.2f}",
        ]
        for label, timing in {PASS_AS_SHIPPED: shipped, **ablations}.items()
    ]
    return [
        "The same pass with less in it, timed round-robin with the pieces above: without its "
        "LayerNorms (TD-MPC2's) and activations (SiLU in the shipped model, the cpu preset's "
        "stand-in for TD-MPC2's Mish), the most any rewrite of them could gain; and its dots "
        "alone with their biases, one after the other as in the pass, on features normalised "
        "beforehand and without the value's decode, the most a rewrite of everything but the "
        "dots could gain. Each share is the shipped pass's FLOPs over that time:",
        "",
        markdown_table(
            [
                "the value pass, K = 256",
                "median",
                "fastest",
                "of matmul ceiling (median)",
                "of matmul ceiling (fastest)",
                "cores busy",
            ],
            rows,
        ),
    ]


def library_lines(at_ceiling_s: float, libraries: dict) -> list[str]:
    """The value pass (as shipped and with less in it) and the RAY-TOLD plan under each
    kernel-library setting: the pass's rows as the share of the matmul ceiling the shipped pass
    would reach at that time (``at_ceiling_s`` over its median / fastest repeat), the plan's as
    its median time and the default's median over it. ``libraries``: the ``"default"`` timings
    by program, the others' ``"timed"`` and ``"same"`` (bit-identical results) by ``(setting,
    program)``, and the plan's full name as ``"plan"``."""
    default, timed, same = libraries["default"], libraries["timed"], libraries["same"]
    rows = []
    for name, shipped in default.items():
        row = [libraries["plan"] if name == RAYTOLD_PLAN else name]
        for setting in (DEFAULT_LIBRARIES, *OTHER_LIBRARIES):
            timing = shipped if setting == DEFAULT_LIBRARIES else timed[setting, name]
            if name == RAYTOLD_PLAN:
                cell = fmt_ms(timing.median)
                if setting != DEFAULT_LIBRARIES:
                    cell += f" ({shipped.median / timing.median:.2f}x)"
            else:
                cell = f"{at_ceiling_s / timing.median:.1%} / {at_ceiling_s / timing.best:.1%}"
            if setting != DEFAULT_LIBRARIES:
                cell += "; same floats" if same[setting, name] else "; floats move"
            row.append(cell)
        rows.append(row)
    return [
        "",
        "The same programs compiled with XLA:CPU's other kernel libraries (the compile option "
        f"`{YNN_KINDS_OPTION}`, which applies to a whole program: a plan is one), timed "
        "round-robin with the rest. For the value pass, each cell is the share of the matmul "
        "ceiling at the shipped pass's FLOPs, from the median / from the fastest repeat; for the "
        "plan, its median time (the default's median over it). 'floats move': its results "
        "differ from the shipped compile's in some bits, so its episodes would not match the "
        "committed rows:",
        "",
        markdown_table(["K = 256", DEFAULT_LIBRARIES, *OTHER_LIBRARIES], rows),
    ]


def library_verdict(
    *, shipped_s: float, at_ceiling_s: float, transcendentals_s: float, libraries: dict
) -> str:
    """The goal line's sentences on the value pass under the other kernel libraries, from
    medians (s) as the goal is judged: the shipped pass (``shipped_s``), the shipped pass's
    FLOPs at the matmul ceiling (``at_ceiling_s``) and its transcendentals at the exp/sqrt
    ceiling (``transcendentals_s``); ``libraries`` as for ``library_lines``. Empty when the
    shipped pass meets the goal."""
    goal_s = at_ceiling_s / GOAL_MATMUL_FRACTION
    if shipped_s <= goal_s:
        return ""
    timed, same = libraries["timed"], libraries["same"]
    shipped_alone_s = libraries["default"][ABLATION_DOTS_ALONE].median
    alone = {s: timed[s, ABLATION_DOTS_ALONE].median for s in OTHER_LIBRARIES}
    whole = {s: timed[s, PASS_AS_SHIPPED].median for s in OTHER_LIBRARIES}
    text = " Other kernels run the same dots at other rates: " + "; ".join(
        f"under *{setting}* the dots alone take {fmt_ms(alone[setting])} "
        f"({at_ceiling_s / alone[setting]:.1%}) and the whole pass {fmt_ms(whole[setting])} "
        f"({at_ceiling_s / whole[setting]:.1%})"
        for setting in OTHER_LIBRARIES
    )
    quickest = min(alone, key=alone.get)
    if alone[quickest] + transcendentals_s <= goal_s:
        text += (
            ". So the model's matmul shapes do not bind the goal: under "
            f"*{quickest}* the dots alone and the pass's transcendentals at their ceiling "
            f"take {fmt_ms(alone[quickest] + transcendentals_s)}, within the goal's "
            f"{fmt_ms(goal_s)}."
            + (
                " What stands between the pass and its goal is its kernels: YNNPACK's dots, "
                f"which took this chain {fmt_ms(shipped_alone_s)}, and the work between the dots."
                if shipped_alone_s > alone[quickest]
                else " What stands between the pass and its goal is the work between the dots."
            )
        )
    else:
        text += (
            ". Under no kernel library do the dots alone and the pass's transcendentals at "
            f"their ceiling ({fmt_ms(transcendentals_s)}) fit in the goal's {fmt_ms(goal_s)}."
        )
    default_plan_s = libraries["default"][RAYTOLD_PLAN].median

    def with_plan(setting: str) -> str:
        plan_s = timed[setting, RAYTOLD_PLAN].median
        return (
            f"*{setting}* (the RAY-TOLD plan {fmt_ms(plan_s)}, "
            f"{default_plan_s / plan_s:.2f}x the default's speed)"
        )

    meeting = [setting for setting in OTHER_LIBRARIES if whole[setting] <= goal_s]
    if meeting:
        text += " The pass meets the goal under " + " and under ".join(map(with_plan, meeting))
    else:
        meeting = [min(whole, key=whole.get)]
        text += " No setting brings the whole pass to the goal; the fastest is " + with_plan(
            meeting[0]
        )
    kept = [setting for setting in meeting if same[setting, RAYTOLD_PLAN]]
    option = "The option applies" if len(meeting) == 1 else "Either option applies"
    if not kept:
        return text + (
            f". {option} to the whole plan program and moves RAY-TOLD's floats: its plans "
            "would no longer match the committed Table II rows with a network, which would all "
            "be remade."
        )
    return text + (
        f". {option} to the whole plan program; RAY-TOLD's floats stay the same under "
        + " and under ".join(f"*{setting}*" for setting in kept)
        + "."
    )


def _median_first(runs: list[dict]) -> float:
    return float(np.median([r["first_call_s"] for r in runs]))


def _gflops(x: float) -> str:
    return f"{x / 1e9:.3g}"


def split_lines(splits: dict, timed: dict) -> list[str]:
    """The batched pieces on one device and split over the host devices, as a table."""
    if not splits:
        return []
    rows = [
        [
            name,
            fmt_ms(timed[name].median),
            fmt_ms(split.median),
            f"{timed[name].median / split.median:.2f}x",
            f"{timed[name].cores_used:.2f} / {split.cores_used:.2f}",
            "yes" if same else "**no**",
        ]
        for name, (split, same) in splits.items()
    ]
    return [
        f"### The batch split over the cores ({jax.device_count()} host devices)",
        "",
        f"This process asks XLA:CPU for one host device per core (`XLA_FLAGS="
        f"{HOST_DEVICES_FLAG}={jax.device_count()}`); every piece above runs on the first. "
        "Below, the same jitted programs run with their batch (the 256 arenas, or the "
        "K = 256 terminal observations) sharded over all of them "
        "(`raytold_jax.distributed.shard_batch`; RNG keys replicated), timed round-robin "
        "with the pieces above. XLA:CPU's own threads leave a core idle in many of these "
        "kernels; one share per device keeps both busy. 'bit-identical': the split program "
        "returned exactly the one-device results.",
        "",
        markdown_table(
            [
                "piece",
                "one device",
                "split",
                "speed-up",
                "cores busy (one / split)",
                "bit-identical",
            ],
            rows,
        ),
        "",
    ]


def render(
    costs, timed, uses, compiles, cache, peer, peer_source, info, repeats, profiles, splits
) -> str:
    names = list(costs)
    mm_names = [n for n in names if n.startswith("ceiling: fp32 matmul")]
    ew_name = next(n for n in names if n.startswith("ceiling: elementwise"))
    bw_name = next(n for n in names if n.startswith("ceiling: streaming"))
    # A ceiling is the most this machine was seen to do: its fastest repeat, so that a bound
    # built on it is a floor under the piece's time even when the host's speed swings (the
    # pieces keep their medians). The streaming kernel swings most: 43-54 GB/s as a median in
    # this rotation against 54-61 as its best, 17-31 in --quick runs (docs/roofline.md).
    mm_rates = {n: costs[n]["flops"] / timed[n].best for n in mm_names}
    mm_peak = max(mm_rates.values())
    ew_c = costs[ew_name]
    tr_peak = ew_c["transcendentals"] / timed[ew_name].best
    ew_bw = ew_c["bytes"] / timed[ew_name].best
    bw_peak = costs[bw_name]["bytes"] / timed[bw_name].best
    bw_median = costs[bw_name]["bytes"] / timed[bw_name].median
    rows, bound, compute_of, binds_of = [], {}, {}, {}
    for name in (n for n in names if not n.startswith("ceiling: ")):
        c, t = costs[name], timed[name].median
        terms = {
            "matmul ceiling (FLOPs)": c["flops"] / mm_peak,
            "exp/sqrt ceiling (transc.)": c["transcendentals"] / tr_peak,
        }
        compute = compute_of[name] = sum(terms.values())
        # A matmul-heavy piece's bytes accessed count every dot's weights, which it re-reads
        # from cache: they say little about its memory traffic, so only the others get a memory
        # term (docs/roofline.md).
        if c["dot_flops"] < MEMORY_TERM_MAX_MATMUL_SHARE * c["flops"]:
            terms["bandwidth ceiling (bytes)"] = c["bytes"] / bw_peak
        memory = terms.get("bandwidth ceiling (bytes)", 0.0)
        bound[name] = max(compute, memory)
        # The bound is compute or memory, whichever is longer; within compute, the larger term.
        binds = (
            "bandwidth ceiling (bytes)"
            if memory > compute
            else max(
                ("matmul ceiling (FLOPs)", "exp/sqrt ceiling (transc.)"), key=terms.__getitem__
            )
        )
        binds_of[name] = binds
        count, unit = uses[name]
        rows.append(
            [
                name,
                _gflops(c["flops"]),
                f"{c['dot_flops'] / max(c['flops'], 1.0):.0%}",
                f"{c['transcendentals'] / 1e6:.3g}",
                f"{c['bytes'] / 1e6:.3g}",
                fmt_ms(t),
                f"{count} {unit}".strip(),
                _gflops(c["flops"] / t),
                f"{c['flops'] / t / mm_peak:.1%}",
                f"{c['transcendentals'] / t / tr_peak:.1%}",
                f"{c['bytes'] / t / 1e9:.3g}",
                f"{c['bytes'] / t / bw_peak:.0%}",
                fmt_ms(bound[name]),
                f"{bound[name] / t:.0%}",
                binds,
            ]
        )
    table = markdown_table(
        [
            "piece (one call)",
            "GFLOP",
            "matmul share",
            "transc. (M)",
            "MB accessed",
            "time",
            "uses",
            "GFLOP/s",
            "of matmul ceiling",
            "of exp/sqrt ceiling",
            "GB/s accessed",
            "of bandwidth ceiling",
            "roofline bound",
            "bound / time",
            "binds",
        ],
        rows,
    )

    def name_of(fragment: str) -> str:
        return next(n for n in names if fragment in n)

    def t(fragment: str) -> float:
        return timed[name_of(fragment)].median

    def b(fragment: str) -> float:
        return bound[name_of(fragment)]

    def c(fragment: str) -> dict:
        return costs[name_of(fragment)]

    rt, mp = t("RAY-TOLD plan"), t("MPPI plan")
    value_c, value_t = c("fused value pass"), t("fused value pass")
    value_frac = value_c["flops"] / value_t / mm_peak
    # The ceiling is its fastest repeat; the pass's own fastest is the like-for-like figure.
    value_frac_best = value_c["flops"] / timed[name_of("fused value pass")].best / mm_peak

    def split_time(fragment: str) -> float:
        """The piece's time with its batch split over the host devices (inf: not timed)."""
        name = name_of(fragment)
        return splits[name][0].median if name in splits else float("inf")

    def split_text(fragment: str, figure: str) -> str:
        name = name_of(fragment)
        if name not in splits:
            return ""
        same = "bit-identical" if splits[name][1] else "NOT bit-identical"
        return f"; {figure} with the batch split over {jax.device_count()} host devices ({same})"

    value_frac_split = value_c["flops"] / split_time("fused value pass") / mm_peak
    value_goal_s = value_c["flops"] / (GOAL_MATMUL_FRACTION * mm_peak)  # the pass at the goal

    def env_steps(fragment: str) -> int:
        return uses[name_of(fragment)][0]

    # The env goals are judged on the scanned steps, as `make bench-env` and training run them.
    step_rate = env_steps("env steps in") / t("env steps in")
    step_rate_split = env_steps("env steps in") / split_time("env steps in")
    step_bound_rate = env_steps("env steps in") / b("env steps in")
    single_step_rate = env_steps("env step,") / t("env step,")
    crowd_rate = env_steps("social-force steps in") / t("social-force steps in")
    crowd_rate_split = env_steps("social-force steps in") / split_time("social-force steps in")
    crowd_bound_rate = env_steps("social-force steps in") / b("social-force steps in")
    cores = os.cpu_count() or 1

    def verdict(ok: bool) -> str:
        return "**met**" if ok else "**not met**"

    def within_bound(
        fragment: str, bound_rate: float, goal_rate: float, split_rate: float = 0.0
    ) -> str:
        """Where a per-env-step goal stands against the piece's roofline bound (taken from the
        one-device program), and against its compute term alone (the strict bound: XLA's
        bytes accessed include cache hits). ``split_rate``: the rate with the batch split over
        the host devices, which can pass a one-device bandwidth bound."""
        name = name_of(fragment)
        mb = costs[name]["bytes"] / 1e6
        strict_rate = env_steps(fragment) / compute_of[name]
        at_bound = f"{fmt_rate(bound_rate)} env-steps/s at this run's roofline bound"
        strict = (
            f"; its arithmetic alone, at the compute ceilings, would allow "
            f"{fmt_rate(strict_rate)} ({strict_rate / goal_rate:.1f}x the goal)"
        )
        if binds_of[name] == "bandwidth ceiling (bytes)" and b(fragment) > t(fragment):
            return (
                f"{at_bound} by XLA's byte count ({mb:.3g} MB per {env_steps(fragment)} "
                f"env-steps at {bw_peak / 1e9:.3g} GB/s), but the step runs at "
                f"{b(fragment) / t(fragment):.0%} of that speed: most of those bytes come from "
                f"cache, so here the byte count bounds nothing{strict}"
            )
        if binds_of[name] == "bandwidth ceiling (bytes)" and bound_rate < goal_rate:
            return (
                f"{at_bound}, set by the bandwidth ceiling: the compiled step moves {mb:.3g} MB "
                f"(XLA's bytes accessed, some of them from cache) per {env_steps(fragment)} "
                "env-steps, and at "
                f"{bw_peak / 1e9:.3g} GB/s that allows {bound_rate / goal_rate:.0%} of the goal; "
                f"the step runs at {b(fragment) / t(fragment):.0%} of that bound{strict}. "
                + (
                    "Split over the host devices the step passes this one-device bound: each "
                    "device's kernels move half the bytes, side by side"
                    if split_rate >= goal_rate
                    else "The goal needs fewer bytes per step (fewer, larger fusions), not "
                    "faster arithmetic"
                )
            )
        return (
            f"{at_bound}, set by the {binds_of[name]}; the step runs at "
            f"{b(fragment) / t(fragment):.0%} of that speed{strict}"
        )

    step_kernels = profiles["step"]
    kernel_time = max(sum(k.seconds for k in step_kernels), 1e-12)
    shapes = value_shapes_text(
        profiles, c("fused value pass"), timed[name_of("fused value pass")], mm_peak, tr_peak
    )
    iterations = info["iterations"]
    # The plan's pieces wait on each other (rollout -> casts -> value pass; the next iteration
    # samples around this one's mean), so their lower bounds add up. Strictly: the physics at
    # their compute terms (XLA's bytes accessed include cache hits, so a bandwidth term can be
    # beaten) and u^pi at the large-matmul ceiling (its one-row dots, timed alone, each pay a
    # kernel launch that the scan's compiled body does not).
    physics = ("MPPI rollout", "terminal casts")
    value_floor = iterations * shapes["bound"]
    plan_floor = value_floor + iterations * sum(compute_of[name_of(f)] for f in physics) + b("u^π")
    # The same with every piece at its roofline bound, as the table's bounds are taken.
    plan_bound_at_shapes = value_floor + iterations * sum(b(f) for f in physics) + b("u^π")
    rt_b, mp_b = b("RAY-TOLD plan"), b("MPPI plan")
    rt_flops = c("RAY-TOLD plan")["flops"]
    goals = [
        f"- RAY-TOLD plan ≤ {GOAL_RATIO:.0f}x MPPI's: {verdict(rt / mp <= GOAL_RATIO)} "
        f"({rt / mp:.2f}x: {fmt_ms(rt)} against {fmt_ms(mp)}). At the ceilings the ratio is "
        f"{rt_b / mp_b:.1f}x ({fmt_ms(rt_b)} against {fmt_ms(mp_b)}): RAY-TOLD does "
        f"{rt_flops / c('MPPI plan')['flops']:.0f}x MPPI's FLOPs, "
        f"{c('RAY-TOLD plan')['dot_flops'] / rt_flops:.0%} of them matmuls: the "
        f"{binds_of[name_of('RAY-TOLD plan')]} binds RAY-TOLD, the "
        f"{binds_of[name_of('MPPI plan')]} binds MPPI. MPPI runs at {mp_b / mp:.0%} of its "
        f"roofline speed and RAY-TOLD at {rt_b / rt:.0%}. With the value pass at the matmul "
        f"rate measured for its own shapes (next goal), RAY-TOLD's bound is "
        f"{fmt_ms(plan_bound_at_shapes)}, {plan_bound_at_shapes / mp_b:.1f}x MPPI's. "
        # RAY-TOLD runs all of MPPI's plan (the same K x H rollouts and weighting, from the same
        # code) and, after each rollout, a value pass: so its time is at least MPPI's plus the
        # value passes' floor, whatever either plan's speed.
        f"RAY-TOLD runs every step of MPPI's plan, and after each rollout a value pass that "
        f"waits on it: the {iterations} passes' floor alone ({fmt_ms(value_floor)}) is "
        f"{value_floor / mp:.2f}x MPPI's whole plan as measured, so RAY-TOLD takes at least "
        f"{1 + value_floor / mp:.2f}x MPPI's time while its rollouts run no faster than "
        "MPPI's own: "
        + (
            "out of reach, the matmul rate of the model's shapes binds, unless MPPI is made "
            f"slower (the ratio falls to {GOAL_RATIO:.0f}x only with MPPI's plan at "
            f"{fmt_ms(value_floor)} or more)."
            if 1 + value_floor / mp > GOAL_RATIO
            else "within reach."
        )
        + f" Figure left: {rt / mp / GOAL_RATIO:.2f}x.",
        f"- RAY-TOLD plan ≤ {GOAL_PLAN_S * 1e3:.0f} ms: {verdict(rt <= GOAL_PLAN_S)} "
        f"({fmt_ms(rt)}). At the large-matmul ceiling its bound is {fmt_ms(rt_b)}. But the "
        "model's matmuls are small. At the fastest rates this run measured for their dots "
        f"(above), the {iterations} value passes alone need {fmt_ms(value_floor)}. Add the "
        "rollouts' and the terminal casts' arithmetic at the compute ceilings "
        f"({fmt_ms(iterations * sum(compute_of[name_of(f)] for f in physics))}) and u^π "
        f"({fmt_ms(b('u^π'))}): each waits on the one before, so at those rates a plan cannot "
        f"take less than **{fmt_ms(plan_floor)}** ({fmt_ms(plan_bound_at_shapes)} with the "
        "physics at their bandwidth bounds). "
        + (
            "So the goal is out of reach: the matmul rate of the model's shapes binds "
            f"({value_floor / plan_floor:.0%} of the floor). The floor alone is "
            f"{plan_floor / GOAL_PLAN_S:.2f}x the goal; figure left: {rt / GOAL_PLAN_S:.1f}x."
            if plan_floor > GOAL_PLAN_S
            else f"The floor is {plan_floor / GOAL_PLAN_S:.0%} of the goal: meeting it needs "
            f"the plan at {plan_floor / GOAL_PLAN_S:.0%} of its floor, against "
            f"{plan_floor / rt:.0%} now, and the matmul rate of the model's shapes is "
            f"{value_floor / plan_floor:.0%} of that floor; figure left: {rt / GOAL_PLAN_S:.1f}x."
        ),
        f"- The network passes ≥ {GOAL_MATMUL_FRACTION:.0%} of the matmul ceiling: "
        f"{verdict(value_frac >= GOAL_MATMUL_FRACTION)} "
        f"({value_frac:.1%} for the fused pass over K = 256 on one device, as `plan` runs it, "
        f"from its median; {value_frac_best:.1%} from its fastest of the {repeats} repeats, the "
        "statistic the ceiling is taken as"
        + split_text("fused value pass", f"{value_frac_split:.1%}")
        + ", which a plan does not gain from: docs/roofline.md). With its dots at the fastest "
        "rate this run measured for them (above: each shape alone, or the chain of them), the "
        "pass can reach at most "
        f"{value_c['flops'] / shapes['bound'] / mm_peak:.0%} of the ceiling "
        f"({fmt_ms(value_t)} "
        f"measured against a bound of {fmt_ms(shapes['bound'])}): "
        + (
            "the matmul rate of the model's shapes binds."
            if value_c["flops"] / shapes["bound"] / mm_peak < GOAL_MATMUL_FRACTION
            else "the goal is within that bound: it needs the pass in "
            f"{fmt_ms(value_goal_s)}, {shapes['bound'] / value_goal_s:.0%} of the pass's speed "
            f"at that bound, against {shapes['bound'] / value_t:.0%} now."
        )
        + ablation_verdict(
            shipped_s=value_t,
            without_s=profiles["ablations"][ABLATION_WITHOUT_NORMS].median,
            alone_s=profiles["ablations"][ABLATION_DOTS_ALONE].median,
            alone_best_s=profiles["ablations"][ABLATION_DOTS_ALONE].best,
            transcendentals_s=value_c["transcendentals"] / tr_peak,
            between_s=shapes["rest_s"],
            at_ceiling_s=value_c["flops"] / mm_peak,
        )
        + library_verdict(
            shipped_s=value_t,
            at_ceiling_s=value_c["flops"] / mm_peak,
            transcendentals_s=value_c["transcendentals"] / tr_peak,
            libraries=profiles["libraries"],
        ),
        f"- 256-env step ≥ {fmt_rate(GOAL_STEP_RATE)} env-steps/s: "
        f"{verdict(max(step_rate, step_rate_split) >= GOAL_STEP_RATE)} ({fmt_rate(step_rate)} "
        f"measured in a {env_steps('env steps in') // 256}-step `lax.scan` on one device"
        + split_text("env steps in", fmt_rate(step_rate_split))
        + f"; {fmt_rate(single_step_rate)} one step per call, under the load above; one device: "
        f"{within_bound('env steps in', step_bound_rate, GOAL_STEP_RATE, step_rate_split)}).",
    ]
    if peer:
        per_core = crowd_rate / cores / peer
        per_core_split = crowd_rate_split / cores / peer
        goals.append(
            f"- Social force ≥ {GOAL_PEER_RATIO:.0f}x pysocialforce per core: "
            f"{verdict(max(per_core, per_core_split) >= GOAL_PEER_RATIO)} ({per_core:.0f}x: "
            f"our {fmt_rate(crowd_rate)} env-steps/s in a `lax.scan` on one device"
            + split_text(
                "social-force steps in", f"{per_core_split:.0f}x ({fmt_rate(crowd_rate_split)})"
            )
            + f", over {cores} cores, against pysocialforce's "
            f"{fmt_rate(peer)} on one, "
            f"{peer_source}, so measured under another load; at the roofline bound's rate ours "
            f"would be {crowd_bound_rate / cores / peer:.0f}x: "
            + within_bound(
                "social-force steps in",
                crowd_bound_rate,
                GOAL_PEER_RATIO * cores * peer,
                crowd_rate_split,
            )
            + ")."
        )
    compile_rows = [[name, f"{s:.1f} s"] for name, s in compiles.items()]
    lines = section_preamble(
        COMMAND,
        [
            f"XLA flags, the pin and the host devices: `{os.environ.get('XLA_FLAGS', '')}`. "
            f"Pieces: medians of {repeats} repeats; ceilings: the fastest of their {repeats} "
            "(the most the machine was seen to do, so that a bound built on them errs low); "
            "every piece "
            "and the ceilings timed round-robin in one process. Model: the shipped "
            f"`{info['ckpt']}` (MLP {info['model_cfg'].hidden_dim}, latent "
            f"{info['model_cfg'].latent_dim}, {info['model_cfg'].num_q} Q heads). FLOPs, "
            "transcendentals and bytes are XLA's cost analysis of the compiled program with "
            "every scan unrolled; the matmul share is from the jaxpr's `dot_general`s.",
            "",
            "Ceilings (same process, interleaved, fastest repeat): fp32 matmul "
            + ", ".join(f"{n.split()[-1]} {_gflops(r)} GFLOP/s" for n, r in mm_rates.items())
            + f", the faster is the ceiling: **{_gflops(mm_peak)} GFLOP/s**; elementwise "
            f"sqrt(exp(-x²) + x) over {ELEMENTWISE_N} fp32: **{_gflops(tr_peak)} G "
            f"transcendentals/s** ({ew_bw / 1e9:.3g} GB/s of bytes accessed); streaming "
            f"v * 1.5 + 0.5 over {STREAM_N} fp32 (4 MiB in and out, the size of a (256, 60, 60) "
            f"intermediate): **{bw_peak / 1e9:.3g} GB/s** of bytes accessed "
            f"({bw_median / 1e9:.3g} GB/s as a median).",
            "",
            "'Roofline bound': the larger of the piece's compute time (its FLOPs at the matmul "
            "ceiling, the faster large matmul's best rate, plus its "
            "transcendentals at the exp/sqrt ceiling) and its memory time (its bytes accessed at "
            "the bandwidth ceiling; left out for pieces with "
            f"{MEMORY_TERM_MAX_MATMUL_SHARE:.0%} or more of their FLOPs in matmuls, whose byte "
            "counts are mostly weights re-read from cache); 'binds' names the ceiling of the "
            "longer of the two (within compute, of its larger term), "
            "'bound / time' is how close the piece runs to it. 'uses': calls per plan, or "
            "env-steps per call. "
            "'GB/s accessed' is XLA's bytes accessed (operands and results of every fusion: what "
            "the compiled program moves between its kernels, some of it from cache) over time.",
            "",
            table,
            "",
            "### Where the env step's time goes",
            "",
            step_profile_text(
                step_kernels, kernel_time, c("env step,")["bytes"], t("env step,"), bw_peak
            ),
            "",
            markdown_table(
                [
                    "kernel",
                    "from",
                    "op -> result",
                    "time per call",
                    "share of kernel time",
                    "MB moved",
                    "GB/s",
                    "of bandwidth ceiling",
                ],
                [
                    [
                        f"`{k.name}`",
                        f"`{k.source}`" if k.source else "",
                        k.what,
                        fmt_ms(k.seconds),
                        f"{k.seconds / kernel_time:.0%}",
                        f"{k.bytes_moved / 1e6:.3g}",
                        f"{k.bytes_moved / k.seconds / 1e9:.3g}" if k.seconds else "",
                        f"{k.bytes_moved / k.seconds / bw_peak:.0%}" if k.seconds else "",
                    ]
                    for k in step_kernels[:STEP_KERNELS_SHOWN]
                ],
            ),
            "",
            *shapes["lines"],
            "",
            *split_lines(splits, timed),
            "### Goals (issue 21)",
            "",
            *goals,
            "",
            "### Compile time",
            "",
            markdown_table(["program", "trace + lower + compile (fresh)"], compile_rows),
        ],
    )
    if cache:
        runs = cache["runs"]
        slow = [
            name.removeprefix("jitted ")
            for name, secs in compiles.items()
            if secs > COMPILE_CACHE_GOAL_S
        ]
        cache_rows = [
            [
                label,
                ", ".join(f"{r['first_call_s']:.1f} s" for r in rs),
                ", ".join(f"{r['total_s']:.1f} s" for r in rs),
            ]
            for label, rs in runs.items()
        ]
        lines += [
            "",
            "RAY-TOLD plan in fresh processes (`--compile-child`), with and without the "
            "persistent compilation cache (`raytold_jax.reproducibility.enable_compilation_cache`"
            "): first call = trace + compile (or cache load) + run; the plan's outputs are "
            f"{'bit-identical' if cache['identical'] else '**not** identical'} across all of "
            "them.",
            "",
            markdown_table(["process", "first plan call", "process total"], cache_rows),
            "",
            f"{', '.join(slow) or 'None of them'} compile for over {COMPILE_CACHE_GOAL_S:.0f} s "
            "in the table above, so "
            "`make eval`, `make train` and `make reproduce` keep compiled programs in "
            "`runs/jax_cache` (`pin_xla_cpu(compilation_cache=True)`; `RAYTOLD_JAX_CACHE=0` "
            "turns it off): a warm cache cuts the RAY-TOLD plan's first call from "
            f"{_median_first(runs['no cache']):.1f} s to "
            f"{_median_first(runs['cache, warm']):.1f} s here.",
        ]
    return "\n".join(lines)


if __name__ == "__main__":
    if "--compile-child" in sys.argv:
        compile_child(sys.argv[sys.argv.index("--compile-child") + 1])
    else:
        main()
