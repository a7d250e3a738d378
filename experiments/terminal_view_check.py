"""Does the value see at a rollout's end what it was trained on? Compare Phi on the real
x_{t+H} with Phi on the planner's view of it: the obstacles the planner had at t (the
simulator's snapshot, or in the lidar regime the scan of x_t turned into hypotheses) predicted
to t+H and cast from the ego's true state then (``predicted_observation``, what RAY-TOLD's
terminal value is computed on), along closed-loop RAY-TOLD episodes on calibration seeds (never
the suites). ``--perception`` picks the regime (default simulator).

    python experiments/terminal_view_check.py --ckpt checkpoints/raytold_cpu \\
        --out results/calibration/seeds_100000-100200/shipped/terminal_view_check.json

Both are compared with the discounted return the planner collected from t+H on (episodes that
ended before the time limit only, as in ``value_check.py``).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
from value_check import (
    discounted_returns,
    raytold_trace,
    raytold_trace_arguments,
    write_summary,
)

from raytold_jax.env import EnvParams, split_observation
from raytold_jax.planner.hypotheses import planner_view
from raytold_jax.planner.latent import terminal_value


def scan_stats(obs: np.ndarray, params: EnvParams) -> dict[str, float]:
    """Mean nearest range (m) and share of beams that hit something, over observations (N, 186)."""
    ranges = np.asarray(split_observation(jnp.asarray(obs), params.n_beams)["ranges"])
    return {
        "nearest_range_m": float(ranges.min(axis=1).mean()),
        "beams_hit": float((ranges < params.lidar_range).mean()),
    }


def main() -> None:
    args = raytold_trace_arguments(__doc__, "docs/terminal_view_check.json")
    env_params = EnvParams()
    method, trace = raytold_trace(args)
    horizon, gamma = method.config.horizon, method.config.gamma
    live, obs = trace["live"], trace["obs"]
    ended = (live & trace["terminated"]).any(axis=0)
    returns = discounted_returns(trace["reward"], live, gamma)
    t_idx, n_idx = np.nonzero(live[horizon:] & ended[None, :])
    then, real = obs[t_idx, n_idx], obs[t_idx + horizon, n_idx]
    t_ahead = horizon * env_params.dt

    snapshot = jax.tree.map(lambda x: jnp.asarray(x[t_idx, n_idx]), trace["obstacles"])
    view = jax.jit(jax.vmap(lambda a, b, s: planner_view(a, b[:4], t_ahead, env_params, s)))
    viewed = np.asarray(view(jnp.asarray(then), jnp.asarray(real), snapshot))
    value = jax.jit(lambda o: terminal_value(method.params, o, method.model_cfg))
    phi_real, phi_view = np.asarray(value(jnp.asarray(real))), np.asarray(value(viewed))
    realised = returns[t_idx + horizon, n_idx]
    summary = {
        "seeds": args.seeds,
        "ckpt": method.ckpt,
        "planner": method.label,
        "perception": method.config.perception,
        "states": len(t_idx),
        "phi_real_mean": float(phi_real.mean()),
        "phi_view_mean": float(phi_view.mean()),
        "phi_real_vs_view_pearson": float(np.corrcoef(phi_real, phi_view)[0, 1]),
        "phi_mean_abs_difference": float(np.abs(phi_real - phi_view).mean()),
        "return_mean": float(realised.mean()),
        "pearson_real_vs_return": float(np.corrcoef(phi_real, realised)[0, 1]),
        "pearson_view_vs_return": float(np.corrcoef(phi_view, realised)[0, 1]),
        # Least-squares slope of the return on Phi: the factor that makes Phi the best linear
        # predictor of the return, i.e. the value's scale as the planner would need it.
        "return_on_phi_slope_real": float(np.polyfit(phi_real, realised, 1)[0]),
        "return_on_phi_slope_view": float(np.polyfit(phi_view, realised, 1)[0]),
        "scan_real": scan_stats(real, env_params),
        "scan_view": scan_stats(viewed, env_params),
        "view_vs_real_ranges_mean_abs_m": float(
            np.abs(
                np.asarray(split_observation(jnp.asarray(viewed), env_params.n_beams)["ranges"])
                - np.asarray(split_observation(jnp.asarray(real), env_params.n_beams)["ranges"])
            ).mean()
        ),
    }
    write_summary(summary, args.out)


if __name__ == "__main__":
    main()
