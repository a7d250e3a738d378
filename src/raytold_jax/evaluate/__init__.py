"""Evaluation harness (SPEC §5): paired scenarios, metrics with Wilson intervals, Table II."""

from raytold_jax.evaluate.cli import Method, build_method, evaluate
from raytold_jax.evaluate.metrics import summarize
from raytold_jax.evaluate.runner import closed_loop_trace, run_episodes, scenario_keys
from raytold_jax.evaluate.stats import (
    mcnemar_exact,
    paired_difference_over_seeds,
    wilson_interval,
)
from raytold_jax.evaluate.suites import SUITES, calibration_seeds, parse_seeds
from raytold_jax.evaluate.table import load_results, paired_success_test, render_table, write_table

__all__ = [
    "SUITES",
    "Method",
    "build_method",
    "calibration_seeds",
    "closed_loop_trace",
    "evaluate",
    "load_results",
    "mcnemar_exact",
    "paired_difference_over_seeds",
    "paired_success_test",
    "parse_seeds",
    "render_table",
    "run_episodes",
    "scenario_keys",
    "summarize",
    "wilson_interval",
    "write_table",
]
