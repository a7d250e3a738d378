"""``python -m raytold_jax.evaluate``: run a method on a suite in a perception regime, write its
JSON and the table (``runs/eval/<perception>/<suite>/`` unless ``--results`` names the root)."""

from __future__ import annotations

import argparse
import dataclasses
import hashlib
import json
import time
from pathlib import Path
from typing import Any

import jax
import numpy as np

from raytold_jax.distributed import initialize_from_env, is_main_process
from raytold_jax.env import EnvParams, reset
from raytold_jax.evaluate.metrics import summarize
from raytold_jax.evaluate.sharded import EPISODE_KEYS, run_episodes_everywhere
from raytold_jax.evaluate.suites import SUITES, parse_seeds
from raytold_jax.evaluate.table import format_margin, reproduction, write_table
from raytold_jax.planner import PERCEPTIONS, PlannerConfig, init_plan_state, make_plan
from raytold_jax.reproducibility import PINNED_XLA_FLAGS, pin_xla_cpu, provenance

# Each regime ships the model chosen for it on calibration seeds (docs/raytold_attempts.md):
# in the paper's regime the one trained on the hybrid planner's own data (eleventh round).
DEFAULT_CKPTS = {"simulator": "checkpoints/raytold_cpu_sim", "lidar": "checkpoints/raytold_cpu"}
# The headline regime's model; the benchmarks time it (both models share one architecture).
DEFAULT_CKPT = DEFAULT_CKPTS["simulator"]
# Each regime's RAY-TOLD mixture ratio, `--alpha`'s default for `--method raytold`: in the
# paper's regime chosen on calibration seeds 100 200-100 999 (sixteenth round of
# docs/raytold_attempts.md: 0.2 won 29 / 20 against 0.1); the paper's 0.1 elsewhere, which is
# also the default alpha of the other methods that take one (the Table II ablation rows).
SHIPPED_ALPHA = {"simulator": 0.2, "lidar": 0.1}
OTHER_ALPHA = 0.1
# `make eval` writes here; the committed reference rows live under results/ and only
# `make reproduce` (or an explicit --results) writes there.
DEFAULT_RESULTS = "runs/eval"
COMMITTED_RESULTS = "results"
# The saved state of each evaluation under way (`run_episodes`'s resume_file), one per run.
PARTIAL_RESULTS = Path("runs/partial")
PACKAGE_DIR = Path(__file__).resolve().parents[1]


def default_alpha(method: str, perception: str) -> float:
    """``--alpha``'s default: the regime's shipped ratio for RAY-TOLD, ``OTHER_ALPHA`` for the
    other methods (the Table II ablation rows)."""
    return SHIPPED_ALPHA[perception] if method == "raytold" else OTHER_ALPHA


@dataclasses.dataclass(frozen=True)
class Method:
    """A planner ready to run: ``plan(params, state, key)``, its parameters and its names."""

    name: str
    label: str
    plan: Any
    params: Any
    config: PlannerConfig
    ckpt: str | None
    model_cfg: Any = None


# TD-MPC2 plans 3 steps ahead in latent space; 5 steps (0.5 s) is our compromise between that
# and the physics planners' 3 s, since the learned dynamics compound their error.
LATENT_HORIZON = 5
METHOD_CHOICES = ("mppi", "raytold", "seeded", "policy", "latent")


def build_method(
    method: str,
    alpha: float | None = None,
    ckpt: str | None = None,
    env_params: EnvParams | None = None,
    value_scale: float = 1.0,
    perception: str = "simulator",
) -> Method:
    """In the ``perception`` regime (SPEC §2; default the paper's ``simulator``): ``mppi`` (no
    model), ``raytold`` with mixture ratio ``alpha`` (default ``default_alpha``: the regime's
    shipped one), ``seeded`` (the ablation of
    RAY-TOLD without its terminal value: MPPI whose first floor(alpha K) samples are drawn around
    u^pi), ``policy`` (the policy prior alone) or ``latent`` (TD-MPC2-style MPPI in latent
    space), all but the first with the model at ``ckpt`` (default: the regime's shipped one,
    ``DEFAULT_CKPTS[perception]``).
    ``value_scale`` != 1 rescales RAY-TOLD's terminal value (``PlannerConfig.value_scale``) and
    is named in the method's file name and label."""
    env_params = env_params or EnvParams()
    if method not in METHOD_CHOICES:
        raise ValueError(f"unknown method {method!r}; choose one of {METHOD_CHOICES}")
    if perception not in PERCEPTIONS:
        raise ValueError(f"unknown perception {perception!r}; choose one of {PERCEPTIONS}")
    if method in ("mppi", "policy") and alpha not in (None, 0):
        raise ValueError(
            f"method {method!r} draws no policy samples into MPPI, so it takes no alpha "
            f"(got {alpha!r}); alpha is for raytold, seeded and latent"
        )
    if alpha is None:
        alpha = default_alpha(method, perception)
    if value_scale != 1.0 and method != "raytold":
        raise ValueError(
            f"value_scale changes RAY-TOLD's terminal value only; method {method!r} has none"
        )
    if method == "mppi":
        cfg = PlannerConfig(perception=perception)
        return Method("mppi", "MPPI (Baseline)", make_plan(cfg, env_params), None, cfg, None)
    from raytold_jax.told import load_params

    path = ckpt or DEFAULT_CKPTS[perception]
    if not Path(path).exists():
        raise FileNotFoundError(
            f"no model checkpoint at {path!r}: train one (`make train` writes runs/cpu) and pass "
            "its run dir with --ckpt (CKPT=<run dir> under make)"
        )
    params, model_cfg = load_params(path)
    if method == "raytold":
        cfg = PlannerConfig(
            method="raytold", alpha=alpha, value_scale=value_scale, perception=perception
        )
        name, label = f"raytold_a{alpha:g}", f"RAY-TOLD (α={alpha:g})"
        if value_scale != 1.0:
            name, label = f"{name}_vs{value_scale:g}", f"{label[:-1]}, value ×{value_scale:g})"
    elif method == "seeded":
        if alpha <= 0:
            raise ValueError("method 'seeded' needs alpha > 0: at alpha 0 it is plain MPPI")
        cfg = PlannerConfig(
            method="raytold", alpha=alpha, use_terminal_value=False, perception=perception
        )
        name, label = f"seeded_a{alpha:g}", f"MPPI + policy samples, no value (α={alpha:g})"
    elif method == "policy":
        cfg = PlannerConfig(method="policy", perception=perception)
        name, label = "policy", "Policy prior alone"
    else:
        cfg = PlannerConfig(
            method="latent", alpha=alpha, horizon=LATENT_HORIZON, perception=perception
        )
        name, label = f"latent_a{alpha:g}", f"Latent-space MPPI (TD-MPC2-style, α={alpha:g})"
    plan = make_plan(cfg, env_params, model_cfg)
    return Method(name, label, plan, params, cfg, str(path), model_cfg)


def plan_latency(method: Method, env_params: EnvParams, repeats: int = 20) -> float:
    """Median wall time (ms) of one jitted single-environment plan call, from the arena that
    ``reset(PRNGKey(0))`` draws."""
    obs, env_state = reset(jax.random.PRNGKey(0), env_params)
    snapshot_from = env_state if method.config.perception == "simulator" else None
    plan = jax.jit(method.plan)
    state = init_plan_state(obs, method.config, snapshot_from)
    key = jax.random.PRNGKey(0)
    jax.block_until_ready(plan(method.params, state, key))
    times = []
    for i in range(repeats):
        start = time.perf_counter()
        jax.block_until_ready(plan(method.params, state, jax.random.fold_in(key, i)))
        times.append(time.perf_counter() - start)
    return 1e3 * float(np.median(times))


def run_fingerprint(settings: dict[str, Any], ckpt: str | Path | None) -> str:
    """A hex digest of ``settings`` (JSON-able), the files of the checkpoint folder ``ckpt``
    (if any) and every ``.py`` file of this package: what decides a run's episodes."""
    digest = hashlib.sha256(json.dumps(settings, sort_keys=True, default=str).encode())
    for root, pattern in ([(Path(ckpt), "*")] if ckpt else []) + [(PACKAGE_DIR, "*.py")]:
        for path in sorted(p for p in root.rglob(pattern) if p.is_file()):
            name = str(path.relative_to(root)).encode()
            digest.update(name + b"\0" + hashlib.sha256(path.read_bytes()).digest())
    return digest.hexdigest()


def evaluate(
    method: Method,
    seeds: list[int],
    out_dir: Path,
    env_params: EnvParams | None = None,
    reference: Path | None = None,
    partial_root: Path | None = PARTIAL_RESULTS,
    save_every_s: float = 60.0,
) -> dict[str, Any]:
    """Run (over every device of every process), summarise, save ``out_dir/<name>.json`` and
    regenerate ``out_dir/table.md`` (process 0 writes them); without an MPPI row in ``out_dir``
    the table pairs the method with ``reference``'s (``table.write_table``).

    A single-process run saves its state under ``partial_root`` (None: not saved) every
    ``save_every_s`` seconds, keyed by ``run_fingerprint`` of the planner and env settings, the
    seeds, the model's files, this package's source, the XLA flags and the JAX versions. The
    same call made again after an interruption goes on from there and writes the row the
    uninterrupted run would have written; the state is removed once the row is written.
    """
    env_params = env_params or EnvParams()
    env_record = env_params.to_dict()
    record = provenance(method.config.perception)
    resume_file = None
    if partial_root is not None and jax.process_count() == 1:
        pinned = set(PINNED_XLA_FLAGS) <= set(record["xla_flags"].split())
        settings = {
            "method": method.name,
            "planner_config": dataclasses.asdict(method.config),
            "env_params": env_record,
            "seeds": list(seeds),
            # The package's source stands for the commit; the CPU is left out under SPEC §5's
            # pin, which makes the floats the same on any x86-64 CPU.
            **{k: v for k, v in record.items() if k not in ("commit", "cpu", "xla_flags")},
            "xla_flags": sorted(record["xla_flags"].split()),
            "cpu": None if pinned else record["cpu"],
            "device_kind": jax.devices()[0].device_kind,
            "jax_config": {
                name: getattr(jax.config, name)
                for name in (
                    "jax_enable_x64",
                    "jax_threefry_partitionable",
                    "jax_default_matmul_precision",
                )
            },
        }
        fingerprint = run_fingerprint(settings, method.ckpt)[:16]
        resume_file = Path(partial_root) / f"{method.name}-{fingerprint}.npz"
        if resume_file.exists():
            print(f"{method.name}: resuming from {resume_file}")
    episodes = run_episodes_everywhere(
        method.plan,
        method.params,
        seeds,
        env_params,
        method.config.horizon,
        desc=method.name,
        perception=method.config.perception,
        resume_file=resume_file,
        save_every_s=save_every_s,
    )
    metrics = summarize(episodes, env_params.dt)
    metrics["plan_ms_single_env"] = plan_latency(method, env_params)
    metrics["wall_s"] = episodes["wall_s"]
    metrics["env_steps"] = episodes["env_steps"]
    metrics["ms_per_env_step_batched"] = 1e3 * episodes["wall_s"] / max(episodes["env_steps"], 1)
    result = {
        "method": method.name,
        "label": method.label,
        "planner_config": dataclasses.asdict(method.config),
        "env_params": env_record,
        "ckpt": method.ckpt,
        "provenance": record,
        "metrics": metrics,
        # An episode without obstacles has clearance +inf, which JSON cannot hold: null.
        "episodes": {
            key: [None if v in (np.inf, -np.inf) else v for v in np.asarray(episodes[key]).tolist()]
            for key in EPISODE_KEYS
        },
    }
    if is_main_process():
        out_dir.mkdir(parents=True, exist_ok=True)
        (out_dir / f"{method.name}.json").write_text(json.dumps(result, indent=1, allow_nan=False))
        write_table(out_dir, reference)
    if resume_file is not None:  # the row is written: its saved state has done its job
        resume_file.unlink(missing_ok=True)
    return result


def reproduction_line(new: Path, committed: Path) -> str:
    """One line on whether the row just written to ``new`` reproduces ``committed``, the
    committed row of the same method, episode for episode (``table.reproduction``)."""
    result, row = json.loads(new.read_text()), json.loads(committed.read_text())
    check = reproduction(result, row)
    if check["differs_in"]:
        return (
            f"Not compared with {committed}: another run ({', '.join(check['differs_in'])} differ)."
        )
    made = row.get("provenance") or {}
    how = (
        f"that row was made at commit {made.get('commit', '?')} on {made.get('cpu', '?')} with "
        f"{made.get('devices', '?')} device(s); this run on {result['provenance']['cpu']} with "
        f"{result['provenance']['devices']} device(s)"
    )
    if check["identical"] == check["episodes"]:
        return (
            f"Reproduced {committed}: all {check['episodes']} episodes identical in every field "
            f"({how})."
        )
    if not made:
        expected = (
            "; that row has no record of how it was made, so identical floats are not expected"
        )
    elif not check["same_record"]:
        expected = "; their XLA flags or jax versions differ, so identical floats are not expected"
    elif made.get("commit") != result["provenance"].get("commit"):
        expected = "; the code changed since that commit may compute other floats"
    else:
        expected = ""
    return (
        f"Differs from {committed}: {check['identical']} of {check['episodes']} episodes "
        f"identical in every field, {check['outcomes_differ']} outcomes differ ({how}{expected}; "
        "docs/reproducibility.md)."
    )


def results_folder(
    root: str | Path, suite: str, seeds: str | None = None, *, perception: str
) -> Path:
    """Where a run's JSONs and table go: ``root/<perception>/<suite>``, or
    ``root/<perception>/seeds_<start>-<stop>`` for a ``"START:STOP"`` seed range."""
    return (
        Path(root) / perception / (suite if seeds is None else f"seeds_{seeds.replace(':', '-')}")
    )


def main(argv: list[str] | None = None) -> None:
    pin_xla_cpu(compilation_cache=True)
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument(
        "--method",
        default="raytold",
        choices=METHOD_CHOICES,
        help="mppi: the baseline; raytold: Algorithm 1; seeded: RAY-TOLD without its terminal "
        "value; policy: the policy prior alone; latent: MPPI wholly in latent space "
        "(default raytold)",
    )
    parser.add_argument(
        "--alpha",
        type=float,
        default=None,
        help="mixture ratio in [0, 1] (default: for raytold the regime's shipped ratio, "
        + ", ".join(f"{k}: {v:g}" for k, v in SHIPPED_ALPHA.items())
        + f"; {OTHER_ALPHA:g} for the other methods)",
    )
    parser.add_argument(
        "--suite",
        default="paper",
        choices=sorted(SUITES),
        help="paper: seeds 0-99; large: seeds 1000-1999 (default paper)",
    )
    parser.add_argument(
        "--seeds",
        default=None,
        help=(
            "START:STOP instead of the suite's seeds; writes to "
            "RESULTS/<perception>/seeds_START-STOP/"
        ),
    )
    parser.add_argument(
        "--perception",
        default="simulator",
        choices=PERCEPTIONS,
        help="where the planner's obstacles come from: simulator (the paper's regime: the "
        "simulator's obstacle snapshot) or lidar (the deployable regime: the scan alone); "
        "default simulator",
    )
    parser.add_argument(
        "--ckpt",
        default=None,
        help="model checkpoint (default: the regime's shipped model, "
        + ", ".join(f"{k}: {v}" for k, v in DEFAULT_CKPTS.items())
        + ")",
    )
    parser.add_argument(
        "--value-scale",
        type=float,
        default=1.0,
        help="raytold only: factor on the terminal value, gamma^H * scale * Phi (default 1, "
        "SPEC §2); the file is named raytold_a<alpha>_vs<scale>.json",
    )
    parser.add_argument(
        "--results",
        default=DEFAULT_RESULTS,
        help=f"results root; writes RESULTS/<perception>/<suite>/ (default {DEFAULT_RESULTS}; "
        f"the committed reference rows are under {COMMITTED_RESULTS}/, written by "
        "`make reproduce`)",
    )
    args = parser.parse_args(argv)
    try:
        initialize_from_env()
    except ValueError as err:
        parser.error(str(err))
    try:
        seeds = parse_seeds(args.suite, args.seeds)
        method = build_method(
            args.method,
            args.alpha,
            args.ckpt,
            value_scale=args.value_scale,
            perception=args.perception,
        )
    except (ValueError, FileNotFoundError) as err:
        parser.error(str(err))
    folder = results_folder(args.results, args.suite, args.seeds, perception=args.perception)
    # A fresh `make eval` of one method is compared with the committed MPPI row of its suite.
    reference = results_folder(
        COMMITTED_RESULTS, args.suite, args.seeds, perception=args.perception
    )
    result = evaluate(method, seeds, folder, reference=reference)
    if not is_main_process():
        return
    m = result["metrics"]
    print(
        f"{method.label}, {args.perception} perception, on {len(seeds)} scenarios: "
        f"success {100 * m['success']['rate']:.1f}% "
        f"{[round(100 * x, 1) for x in m['success']['ci95']]}, collision "
        f"{100 * m['collision']['rate']:.1f}%, timeout {100 * m['timeout']['rate']:.1f}%, "
        f"safety margin {format_margin(m['safety_margin'])}, "
        f"plan {m['plan_ms_single_env']:.1f} ms/step "
        f"-> {folder / (method.name + '.json')}"
    )
    print((folder / "table.md").read_text())
    committed = reference / f"{method.name}.json"
    if folder.resolve() != reference.resolve() and committed.exists():
        print(reproduction_line(folder / f"{method.name}.json", committed))
