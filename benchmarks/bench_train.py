"""`make bench-train`: throughput, compile time and peak memory of the jitted train step.

For the ``cpu`` and ``paper`` presets (each in its own subprocess, so that peak memory is its
own), on this CPU:
  - the compile time of the train step (``jax.jit(Trainer.step).lower().compile()``);
  - train steps/s with learning on (one env step in every env + buffer write +
    ``updates_per_step`` updates: one XLA program), hence updates/s and env-steps/s;
  - collect-only steps/s (the same program with ``learn`` false: acting, env, buffer);
  - the process's peak resident memory (buffer, networks, optimiser, envs, XLA).
Medians over repeats, the two step kinds timed alternately, after the buffer holds the seed
steps. Writes the "## Training (make bench-train)" section of BENCHMARKS.md; ``--quick``: few
repeats, prints only.
"""

from __future__ import annotations

import json
import resource
import subprocess
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from common import (  # noqa: E402
    fmt_ms,
    fmt_rate,
    interleaved,
    markdown_table,
    quick_mode,
    section_preamble,
    write_section,
)

HEADING = "## Training (make bench-train)"
COMMAND = "make bench-train"
PRESETS = ("cpu", "paper")


def worker(name: str, quick: bool, sharded: bool = True) -> dict:
    """Measure one preset in this process; returns the figures as a dict. ``sharded``: the
    program laid out over every device (``loop.train``'s), else the plain one-device program."""
    import jax
    import jax.numpy as jnp

    from raytold_jax.distributed import data_mesh
    from raytold_jax.train.config import preset
    from raytold_jax.train.loop import make_train

    cfg = preset(name)
    trainer = make_train(cfg, data_mesh() if sharded else None)
    carry = jax.jit(trainer.init)(jax.random.key(0))
    yes, no = jnp.bool_(True), jnp.bool_(False)
    start = time.perf_counter()
    step = jax.jit(trainer.step, donate_argnums=0).lower(carry, yes, yes).compile()
    compile_s = time.perf_counter() - start
    for _ in range(cfg.seed_steps):
        carry, _ = step(carry, yes, no)
    state = {"carry": carry}
    number = 2 if cfg.n_envs >= 256 and jax.default_backend() == "cpu" else 10

    def run(learn: jax.Array) -> None:
        for _ in range(number):
            state["carry"], metrics = step(state["carry"], no, learn)
        jax.block_until_ready(metrics)

    repeats = 3 if quick else (5 if number == 2 else 9)
    timings = interleaved({"train": lambda: run(yes), "collect": lambda: run(no)}, repeats)
    train_s = timings["train"].median / number
    collect_s = timings["collect"].median / number
    return {
        "preset": name,
        "devices": jax.device_count(),
        "n_envs": cfg.n_envs,
        "batch_size": cfg.batch_size,
        "hidden_dim": cfg.told.hidden_dim,
        "latent_dim": cfg.told.latent_dim,
        "num_q": cfg.told.num_q,
        "activation": cfg.told.activation,
        "updates_per_step": cfg.updates_per_step,
        "total_steps": cfg.total_steps,
        "compile_s": compile_s,
        "train_step_s": train_s,
        "collect_step_s": collect_s,
        "cores_busy": timings["train"].cores_used,
        "updates_per_s": cfg.updates_per_step / train_s,
        "env_steps_per_s": cfg.n_envs / train_s,
        "collect_env_steps_per_s": cfg.n_envs / collect_s,
        "peak_rss_mb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024,
    }


def main() -> None:
    quick = quick_mode()
    if "--worker" in sys.argv:
        name = sys.argv[sys.argv.index("--worker") + 1]
        print(json.dumps(worker(name, quick)))
        return
    results = []
    for name in PRESETS:
        args = [sys.executable, __file__, "--worker", name] + (["--quick"] if quick else [])
        out = subprocess.run(args, check=True, capture_output=True, text=True).stdout
        results.append(json.loads(out.strip().splitlines()[-1]))
        print(json.dumps(results[-1]), flush=True)
    rows = []
    for r in results:
        run_min = (r["compile_s"] + r["total_steps"] * r["train_step_s"]) / 60
        rows.append(
            [
                f"`{r['preset']}`: {r['n_envs']} envs, batch {r['batch_size']}, MLP "
                f"{r['hidden_dim']}, latent {r['latent_dim']}, {r['num_q']} Q, {r['activation']}",
                fmt_ms(r["train_step_s"]),
                f"{r['updates_per_s']:.3g}",
                fmt_rate(r["env_steps_per_s"]),
                fmt_rate(r["collect_env_steps_per_s"]),
                f"{r['cores_busy']:.2f}",
                f"{r['compile_s']:.1f} s",
                f"{r['peak_rss_mb']:.0f} MB",
                f"{r['total_steps']} steps ≈ {run_min:.0f} min",
            ]
        )
    table = markdown_table(
        [
            "preset",
            "train step",
            "updates/s",
            "env-steps/s (training)",
            "env-steps/s (collect only)",
            "cores busy",
            "compile",
            "peak memory",
            "full run (compile + steps)",
        ],
        rows,
    )
    body = "\n".join(
        section_preamble(
            COMMAND,
            [
                "One train step = one jitted XLA program: one env step in every env (behaviour "
                "policy), a replay-buffer write and `updates_per_step` (1) gradient updates. "
                "Medians over repeats after the seed phase; 'collect only' is the same program "
                "with learning off. Peak memory is the resident set of a process that measured "
                "only that preset.",
                "",
                table,
            ],
        )
    )
    if quick:
        print(body)
        return
    write_section(HEADING, body)
    print(body)


if __name__ == "__main__":
    main()
