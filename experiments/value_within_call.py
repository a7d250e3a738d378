"""What makes the terminal value differ between the rollouts of one plan call?

    python experiments/value_within_call.py --out docs/value_within_call.json

Along closed-loop RAY-TOLD episodes on calibration seeds (never the suites), every 5th live
state is planned once more: K action sequences are drawn as in that call's first MPPI
iteration (``sample_actions`` around u^pi and the call's own warm-start mean, with the anchors;
only the key differs), rolled out against the scan's hypotheses, and each live rollout's end
gets its view x_{k,H} and Phi, exactly as RAY-TOLD scores it. Within each call with enough live
rollouts, Phi is regressed (all standardised) on two features of the rollout's end: its
distance to the goal, which a good value should follow, and the share of the view's beams that
hit nothing, which is partly an artefact of the view (ground the scan at t did not see looks
empty). The coefficients and the rank correlations (ties averaged) are summarised over calls.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
from value_check import average_ranks, raytold_trace, raytold_trace_arguments, write_summary

from raytold_jax.env import EnvParams, action_bounds, split_observation
from raytold_jax.planner.hypotheses import Hypotheses
from raytold_jax.planner.mppi import (
    physics_scores,
    proposal_setup,
    sample_actions,
    shift_mean,
)

STRIDE = 5
MIN_LIVE = 20  # live rollouts a call needs for a within-call regression


def standardised(x: np.ndarray) -> np.ndarray:
    """Zero mean, unit standard deviation."""
    return (x - x.mean()) / x.std()


def spread(values: list[float]) -> dict[str, float]:
    """Mean, median and share of positive values."""
    v = np.asarray(values)
    return {
        "mean": float(v.mean()),
        "median": float(np.median(v)),
        "share_positive": float((v > 0).mean()),
    }


def main() -> None:
    args = raytold_trace_arguments(__doc__, "docs/value_within_call.json")
    env_params = EnvParams()
    method, trace = raytold_trace(args)
    cfg, model, model_cfg = method.config, method.params, method.model_cfg
    bounds = action_bounds(env_params)

    def one_call(
        obs: jax.Array, snapshot: Hypotheses | None, warm_mean: jax.Array, key: jax.Array
    ) -> tuple[jax.Array, ...]:
        ego, goal, hypotheses, u_pi, anchors = proposal_setup(
            model, obs, snapshot, cfg, env_params, model_cfg
        )
        actions = sample_actions(shift_mean(warm_mean), u_pi, anchors, key, cfg, bounds)
        _, parts = physics_scores(model, ego, goal, hypotheses, actions, cfg, env_params, model_cfg)
        ranges = split_observation(parts["terminal_obs"], env_params.n_beams)["ranges"]
        empty = jnp.mean(ranges >= env_params.lidar_range, axis=-1)
        d_goal = jnp.linalg.norm(goal - parts["final"][:, :2], axis=-1)
        return parts["value"], empty, d_goal, ~parts["failed"]

    batched = jax.jit(jax.vmap(one_call))
    t_idx, n_idx = np.nonzero(trace["live"][::STRIDE])
    t_idx = t_idx * STRIDE
    obs, warm = jnp.asarray(trace["obs"][t_idx, n_idx]), jnp.asarray(trace["mean"][t_idx, n_idx])
    # The simulator regime's snapshot seen with each observation (None in the lidar regime).
    snapshots = jax.tree.map(lambda x: jnp.asarray(x[t_idx, n_idx]), trace["obstacles"])
    keys = jax.random.split(jax.random.PRNGKey(0), len(t_idx))
    phi, empty, d_goal, alive = (np.asarray(x) for x in batched(obs, snapshots, warm, keys))

    coef_goal, coef_empty, rho_goal, rho_empty, live_kept = [], [], [], [], []
    too_few_live = no_spread = 0
    for i in range(len(t_idx)):
        keep = alive[i]
        if keep.sum() < MIN_LIVE:
            too_few_live += 1
            continue
        if empty[i, keep].std() == 0 or d_goal[i, keep].std() == 0:
            no_spread += 1
            continue
        live_kept.append(keep.sum())
        y = standardised(phi[i, keep])
        features = np.stack([standardised(d_goal[i, keep]), standardised(empty[i, keep])], 1)
        beta, *_ = np.linalg.lstsq(features, y, rcond=None)
        coef_goal.append(beta[0])
        coef_empty.append(beta[1])
        phi_ranks = average_ranks(phi[i, keep])
        rho_goal.append(np.corrcoef(phi_ranks, average_ranks(d_goal[i, keep]))[0, 1])
        rho_empty.append(np.corrcoef(phi_ranks, average_ranks(empty[i, keep]))[0, 1])

    result = {
        "seeds": args.seeds,
        "ckpt": method.ckpt,
        "planner": method.label,
        "calls_planned": len(t_idx),
        "calls_used": len(coef_goal),
        f"calls_skipped_fewer_than_{MIN_LIVE}_live": too_few_live,
        "calls_skipped_no_spread": no_spread,
        "live_rollouts_per_call_all_calls": float(alive.sum(axis=1).mean()),
        "live_rollouts_per_call_used_calls": float(np.mean(live_kept)),
        "coefficient_distance_to_goal": spread(coef_goal),
        "coefficient_empty_share": spread(coef_empty),
        "spearman_phi_distance_to_goal": spread(rho_goal),
        "spearman_phi_empty_share": spread(rho_empty),
    }
    write_summary(result, args.out)


if __name__ == "__main__":
    main()
