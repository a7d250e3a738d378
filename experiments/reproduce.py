"""Table II, reproduced: MPPI and RAY-TOLD alpha = 0, 0.1, 0.2, plus the policy prior alone,
TD-MPC2-style latent planning and RAY-TOLD alpha = 0.1 without its terminal value (the policy
samples alone), on the ``paper`` and ``large`` suites, in both perception regimes
(``make reproduce``), under the pinned XLA:CPU flags.

Results already in ``results/<perception>/<suite>/`` are kept unless ``--force``; tables are
regenerated. Every row runs over all local devices, and over every process of a multi-host
launch (``RAYTOLD_*`` variables, docs/distributed.md); process 0 writes the files. Each row's
JSON records its wall time and how it was made (``provenance``).
"""

from __future__ import annotations

import argparse

from raytold_jax.distributed import (
    agree_with_main,
    initialize_from_env,
    is_main_process,
    main_print,
)
from raytold_jax.evaluate.cli import COMMITTED_RESULTS, build_method, evaluate, results_folder
from raytold_jax.evaluate.suites import parse_seeds
from raytold_jax.evaluate.table import write_table
from raytold_jax.planner import PERCEPTIONS
from raytold_jax.reproducibility import pin_xla_cpu

ROWS = [
    ("mppi", 0.0),
    ("raytold", 0.0),
    ("raytold", 0.1),
    ("raytold", 0.2),
    ("policy", 0.0),
    ("latent", 0.1),
    ("seeded", 0.1),
]


def main() -> None:
    pin_xla_cpu(compilation_cache=True)
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--suites", nargs="+", default=["paper", "large"])
    parser.add_argument("--perceptions", nargs="+", default=list(PERCEPTIONS), choices=PERCEPTIONS)
    parser.add_argument("--ckpt", default=None)
    parser.add_argument("--results", default=COMMITTED_RESULTS)
    parser.add_argument("--force", action="store_true", help="re-run rows that already exist")
    args = parser.parse_args()
    initialize_from_env()
    for perception in args.perceptions:
        for suite in args.suites:
            folder = results_folder(args.results, suite, perception=perception)
            seeds = parse_seeds(suite)
            for method_name, alpha in ROWS:
                method = build_method(method_name, alpha, args.ckpt, perception=perception)
                where = f"{perception}/{suite}"
                # Process 0's view of the files, so that every process skips the same rows.
                exists = bool(agree_with_main((folder / f"{method.name}.json").exists()))
                if exists and not args.force:
                    main_print(f"{where}: {method.name} exists, kept")
                    continue
                result = evaluate(method, seeds, folder)
                rate = 100 * result["metrics"]["success"]["rate"]
                main_print(f"{where}: {method.label}: success {rate:.1f}%", flush=True)
            if is_main_process():  # the one process that writes files
                print(write_table(folder).read_text())


if __name__ == "__main__":
    main()
