"""Paper Fig. 4: t-SNE of the latent states z_t = h(x_t) met in evaluation rollouts, coloured by
the distance to the nearest obstacle surface. Needs the optional ``viz`` extra (scikit-learn).

    python experiments/plot_tsne.py --seeds 0:16 --out docs/tsne.png
"""

from __future__ import annotations

import argparse
from pathlib import Path

import jax
import jax.numpy as jnp
import matplotlib
import numpy as np

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402

from raytold_jax.env import EnvParams, reset, step  # noqa: E402
from raytold_jax.evaluate.cli import build_method  # noqa: E402
from raytold_jax.evaluate.runner import env_step_key, scenario_keys  # noqa: E402
from raytold_jax.evaluate.suites import parse_seeds  # noqa: E402
from raytold_jax.planner import init_plan_state, observe  # noqa: E402
from raytold_jax.told import encode  # noqa: E402


def collect(method, seeds: list[int], params: EnvParams, steps: int):
    """Observations (T, N, obs), clearances (T, N) and live masks (T, N) of closed-loop runs."""
    keys = jax.vmap(scenario_keys)(jnp.asarray(seeds, jnp.uint32))
    obs, env_state = jax.vmap(reset, in_axes=(0, None))(keys["reset"], params)
    plan_state = init_plan_state(obs, method.config)

    def one(carry, t):
        env_state, plan_state, done = carry
        action, plan_state = jax.vmap(method.plan, in_axes=(None, 0, 0))(
            method.params, plan_state, jax.vmap(lambda p: jax.random.fold_in(p, t))(keys["plan"])
        )
        step_keys = jax.vmap(lambda s: env_step_key(s, t))(keys)
        obs, env_state, _, finished, info = jax.vmap(step, in_axes=(0, 0, 0, None))(
            step_keys, env_state, action, params
        )
        plan_state = observe(plan_state, obs)
        out = (obs, info["clearance"], ~done)
        return (env_state, plan_state, done | finished), out

    init = (env_state, plan_state, jnp.zeros(len(seeds), bool))
    _, (obs, gap, live) = jax.jit(lambda c: jax.lax.scan(one, c, jnp.arange(steps)))(init)
    return np.asarray(obs), np.asarray(gap), np.asarray(live)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--seeds", default="0:16", help="START:STOP (paper-suite scenarios)")
    parser.add_argument("--steps", type=int, default=200)
    parser.add_argument("--max-points", type=int, default=2500)
    parser.add_argument("--ckpt", default=None)
    parser.add_argument("--out", default="docs/tsne.png")
    args = parser.parse_args()
    try:
        from sklearn.manifold import TSNE
    except ImportError:
        raise SystemExit("plot_tsne needs scikit-learn: pip install -e '.[viz]'") from None
    params = EnvParams()
    method = build_method("raytold", 0.1, args.ckpt)
    obs, gap, live = collect(method, parse_seeds(None, args.seeds), params, args.steps)
    obs, gap = obs[live], gap[live]
    rng = np.random.default_rng(0)
    pick = rng.choice(len(obs), size=min(args.max_points, len(obs)), replace=False)
    z = np.asarray(encode(method.params, jnp.asarray(obs[pick]), method.model_cfg))
    embedded = TSNE(n_components=2, perplexity=40, init="pca", random_state=0).fit_transform(z)
    fig, ax = plt.subplots(figsize=(6.4, 5.2))
    shown = np.clip(gap[pick], 0.0, 1.5)  # in this crowd clearances beyond 1.5 m are rare
    points = ax.scatter(
        embedded[:, 0], embedded[:, 1], c=shown, cmap="RdYlBu", s=6, vmin=0, vmax=1.5
    )
    fig.colorbar(points, ax=ax, label="distance to nearest obstacle surface (m, clipped at 1.5)")
    ax.set_title(f"t-SNE of z_t ({len(pick)} states, RAY-TOLD α=0.1 rollouts)")
    ax.set_xticks([])
    ax.set_yticks([])
    fig.tight_layout()
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(args.out, dpi=120)
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
