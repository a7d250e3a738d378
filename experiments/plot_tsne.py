"""Paper Fig. 4: t-SNE of the latent states z_t = h(x_t) met in evaluation rollouts, coloured by
the distance to the nearest obstacle surface. Needs the optional ``viz`` extra (scikit-learn).

    python experiments/plot_tsne.py --seeds 0:16 --out docs/tsne.png
"""

from __future__ import annotations

import argparse
from pathlib import Path

import jax.numpy as jnp
import matplotlib
import numpy as np

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402

from raytold_jax.env import EnvParams  # noqa: E402
from raytold_jax.evaluate.cli import build_method, default_alpha  # noqa: E402
from raytold_jax.evaluate.runner import closed_loop_trace  # noqa: E402
from raytold_jax.evaluate.suites import parse_seeds  # noqa: E402
from raytold_jax.planner import PERCEPTIONS  # noqa: E402
from raytold_jax.reproducibility import pin_xla_cpu  # noqa: E402
from raytold_jax.told import encode  # noqa: E402


def main() -> None:
    pin_xla_cpu()
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--seeds", default="0:16", help="START:STOP (paper-suite scenarios)")
    parser.add_argument("--steps", type=int, default=200)
    parser.add_argument("--max-points", type=int, default=2500)
    parser.add_argument("--ckpt", default=None)
    parser.add_argument(
        "--alpha", type=float, default=None, help="RAY-TOLD's α (default: the regime's shipped α)"
    )
    parser.add_argument("--perception", default="simulator", choices=PERCEPTIONS)
    parser.add_argument("--out", default="docs/tsne.png")
    args = parser.parse_args()
    try:
        from sklearn.manifold import TSNE
    except ImportError:
        raise SystemExit("plot_tsne needs scikit-learn: pip install -e '.[viz]'") from None
    params = EnvParams()
    alpha = default_alpha("raytold", args.perception) if args.alpha is None else args.alpha
    method = build_method("raytold", alpha, args.ckpt, perception=args.perception)
    trace = closed_loop_trace(
        method.plan,
        method.params,
        parse_seeds(None, args.seeds),
        params,
        method.config.horizon,
        args.steps,
        perception=args.perception,
    )
    # obs[t + 1] is the observation taken after step t, where clearance[t] was measured.
    live = trace["live"][1:]
    obs, gap = trace["obs"][1:][live], trace["clearance"][:-1][live]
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
    title = f"t-SNE of z_t ({len(pick)} states, RAY-TOLD α={alpha:g}, {args.perception} regime)"
    ax.set_title(title)
    ax.set_xticks([])
    ax.set_yticks([])
    fig.tight_layout()
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(args.out, dpi=120)
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
