"""What makes the terminal value differ between the rollouts of one plan call?

    python experiments/value_within_call.py --out docs/value_within_call.json

Along closed-loop RAY-TOLD episodes on calibration seeds (never the suites), every 5th live
state is planned once more: K action sequences are drawn as in the first MPPI iteration (the
first floor(alpha K) around u^pi, the rest around "keep going", AR(1) noise), rolled out against
the scan's hypotheses, and each live rollout's end gets its view x_{k,H} and Phi, exactly as
RAY-TOLD scores it. Within each call, Phi is regressed (standardised) on two features of the
rollout's end: its distance to the goal, which a good value should follow, and the share of
the view's beams that hit nothing, which is partly an artefact of the view (ground the scan at
t did not see looks empty). The coefficients and rank correlations are averaged over calls.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
from value_check import raytold_trace, raytold_trace_arguments, write_summary

from raytold_jax.env import EnvParams, split_observation
from raytold_jax.planner.hypotheses import hypotheses_from_observation
from raytold_jax.planner.latent import policy_sequence, terminal_value
from raytold_jax.planner.mppi import action_bounds, correlated_noise, rollout, terminal_observations

STRIDE = 5


def ranks(x: np.ndarray) -> np.ndarray:
    return np.argsort(np.argsort(x)).astype(float)


def standardised(x: np.ndarray) -> np.ndarray:
    return (x - x.mean()) / x.std()


def main() -> None:
    args = raytold_trace_arguments(__doc__, "docs/value_within_call.json")
    env_params = EnvParams()
    method, trace = raytold_trace(args)
    cfg, model, model_cfg = method.config, method.params, method.model_cfg
    bounds = action_bounds(env_params)
    around_policy = (jnp.arange(cfg.num_samples) < cfg.num_policy_samples)[:, None, None]
    noise_std = jnp.asarray(cfg.noise_std, jnp.float32)

    def one_call(obs: jax.Array, key: jax.Array) -> tuple[jax.Array, ...]:
        ego, goal = obs[:4], obs[:2] + obs[4:6]
        hypotheses = hypotheses_from_observation(obs, env_params)
        u_pi = policy_sequence(model, obs, cfg.horizon, model_cfg)
        noise = noise_std * correlated_noise(
            key, cfg.num_samples, cfg.horizon, cfg.noise_correlation
        )
        centre = jnp.where(around_policy, u_pi, jnp.zeros_like(u_pi))
        actions = jnp.clip(centre + noise, -bounds, bounds)
        _, final, failed, _ = rollout(ego, goal, hypotheses, actions, cfg, env_params)
        views = terminal_observations(final, goal, hypotheses, cfg, env_params)
        phi = terminal_value(model, views, model_cfg, cfg.value_heads)
        ranges = split_observation(views, env_params.n_beams)["ranges"]
        empty = jnp.mean(ranges >= env_params.lidar_range, axis=-1)
        d_goal = jnp.linalg.norm(goal - final[:, :2], axis=-1)
        return phi, empty, d_goal, ~failed

    batched = jax.jit(jax.vmap(one_call))
    live = trace["live"]
    t_idx, n_idx = np.nonzero(live[::STRIDE])
    obs = jnp.asarray(trace["obs"][t_idx * STRIDE, n_idx])
    keys = jax.random.split(jax.random.PRNGKey(0), len(t_idx))
    phi, empty, d_goal, alive = (np.asarray(x) for x in batched(obs, keys))

    coef_goal, coef_empty, rho_goal, rho_empty = [], [], [], []
    for i in range(len(t_idx)):
        keep = alive[i]
        if keep.sum() < 20 or empty[i, keep].std() == 0 or d_goal[i, keep].std() == 0:
            continue
        y = standardised(phi[i, keep])
        features = np.stack([standardised(d_goal[i, keep]), standardised(empty[i, keep])], 1)
        beta, *_ = np.linalg.lstsq(features, y, rcond=None)
        coef_goal.append(beta[0])
        coef_empty.append(beta[1])
        rho_goal.append(np.corrcoef(ranks(phi[i, keep]), ranks(d_goal[i, keep]))[0, 1])
        rho_empty.append(np.corrcoef(ranks(phi[i, keep]), ranks(empty[i, keep]))[0, 1])

    def summary(values: list[float]) -> dict[str, float]:
        v = np.asarray(values)
        return {
            "mean": float(v.mean()),
            "median": float(np.median(v)),
            "share_positive": float((v > 0).mean()),
        }

    result = {
        "seeds": args.seeds,
        "ckpt": method.ckpt,
        "planner": method.label,
        "calls": len(coef_goal),
        "calls_skipped": int(len(t_idx) - len(coef_goal)),
        "live_rollouts_per_call_mean": float(alive.sum(axis=1).mean()),
        "coefficient_distance_to_goal": summary(coef_goal),
        "coefficient_empty_share": summary(coef_empty),
        "spearman_phi_distance_to_goal": summary(rho_goal),
        "spearman_phi_empty_share": summary(rho_empty),
    }
    write_summary(result, args.out)


if __name__ == "__main__":
    main()
