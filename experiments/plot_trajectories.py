"""Paper Fig. 3: each method's ego path over the obstacles' tracks, and an episode GIF.

python experiments/plot_trajectories.py --seeds 3 17 --methods mppi --out docs/trajectories.png
python experiments/plot_trajectories.py --seeds 3 --methods mppi --gif docs/episode.gif
"""

from __future__ import annotations

import argparse
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from raytold_jax.env import EnvParams  # noqa: E402
from raytold_jax.evaluate.cli import Method, build_method  # noqa: E402
from raytold_jax.evaluate.runner import run_episodes  # noqa: E402
from raytold_jax.planner import PERCEPTIONS  # noqa: E402
from raytold_jax.reproducibility import pin_xla_cpu  # noqa: E402

METHOD_COLOURS = ["tab:blue", "tab:green", "tab:purple", "tab:orange", "tab:brown", "tab:pink"]


def parse_method(text: str) -> tuple[str, float | None]:
    """'mppi' or 'raytold:0.1' -> (method, alpha); no alpha (None): ``build_method``'s default,
    the regime's shipped one for RAY-TOLD."""
    name, _, alpha = text.partition(":")
    return name, float(alpha) if alpha else None


def record(methods: list[Method], seeds: list[int], params: EnvParams) -> dict[str, dict]:
    return {
        m.name: run_episodes(
            m.plan,
            m.params,
            seeds,
            params,
            m.config.horizon,
            record=True,
            desc=m.name,
            perception=m.config.perception,
        )
        for m in methods
    }


def draw_panel(
    ax, runs: dict[str, dict], labels: dict[str, str], i: int, params: EnvParams
) -> None:
    """One scenario: obstacle tracks fading with time (grey discs: start), each method's path,
    start, goal and, for a crash, the crowd at that moment (outlines in the method's colour)."""
    first = next(iter(runs.values()))
    # The crowd is the same for every method (obstacles ignore the ego): draw it from the
    # longest-running record.
    longest = max(runs.values(), key=lambda r: r["steps"][i])
    steps = int(longest["steps"][i])
    tracks = longest["obstacles"][:steps, i]  # (T, slots, 2)
    active = first["active"][i]
    for t in range(0, steps, 3):
        shade = 0.08 + 0.5 * t / max(steps, 1)
        ax.scatter(tracks[t, active, 0], tracks[t, active, 1], s=4, color="grey", alpha=shade, lw=0)
    start = first["start_obstacles"][i]
    for c in start[active]:
        ax.add_patch(plt.Circle(c, params.obstacle_radius, color="grey", alpha=0.25, lw=0))
    ax.add_patch(
        plt.Circle((params.goal_x, params.goal_y), params.goal_radius, color="gold", alpha=0.6)
    )
    ax.plot(params.start_x, params.start_y, "ks", ms=6)
    for (name, run), colour in zip(runs.items(), METHOD_COLOURS, strict=False):
        n = int(run["steps"][i])
        path = np.concatenate([[[params.start_x, params.start_y]], run["ego"][:n, i, :2]])
        outcome = run["outcome"][i]
        ax.plot(path[:, 0], path[:, 1], color=colour, lw=2, label=f"{labels[name]}: {outcome}")
        if outcome == "collision":
            # The crowd at the moment of the crash, so the X sits on the obstacle it hit.
            for c in run["obstacles"][n - 1, i][active]:
                ax.add_patch(
                    plt.Circle(c, params.obstacle_radius, fill=False, color=colour, lw=0.6)
                )
            ax.plot(*path[-1], marker="X", color="red", ms=12, mec="k")
    ax.set_xlim(params.x_min, params.x_max)
    ax.set_ylim(params.y_min, params.y_max)
    ax.set_aspect("equal")
    ax.set_title(f"seed {int(first['seed'][i])}")
    ax.legend(loc="lower right", fontsize=7)


def plot_trajectories(runs, labels, seeds, params, out: Path, perception: str) -> None:
    cols = 2 if len(seeds) > 1 else 1
    rows = int(np.ceil(len(seeds) / cols))
    fig, axes = plt.subplots(rows, cols, figsize=(7.5 * cols, 4.0 * rows), squeeze=False)
    for i in range(len(seeds)):
        draw_panel(axes.flat[i], runs, labels, i, params)
    for ax in list(axes.flat)[len(seeds) :]:
        ax.axis("off")
    # SPEC §2: every figure says which perception regime made it.
    fig.suptitle(f"perception regime: {perception}")
    fig.tight_layout()
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=110)
    plt.close(fig)


def animate(runs, labels, params: EnvParams, out: Path, perception: str, stride: int = 2) -> None:
    """GIF of scenario 0 with every method's ego moving through the same crowd."""
    from matplotlib.animation import FuncAnimation, PillowWriter

    longest = max(runs.values(), key=lambda r: r["steps"][0])
    steps = int(longest["steps"][0])
    active = longest["active"][0]
    fig, ax = plt.subplots(figsize=(8, 4.3))

    def frame(t):
        ax.clear()
        ax.set_xlim(params.x_min, params.x_max)
        ax.set_ylim(params.y_min, params.y_max)
        ax.set_aspect("equal")
        ax.add_patch(plt.Circle((params.goal_x, params.goal_y), params.goal_radius, color="gold"))
        for c in longest["obstacles"][t, 0][active]:
            ax.add_patch(plt.Circle(c, params.obstacle_radius, color="tab:red", alpha=0.6))
        for (name, run), colour in zip(runs.items(), METHOD_COLOURS, strict=False):
            n = int(run["steps"][0])
            k = min(t, n - 1)
            ax.plot(run["ego"][: k + 1, 0, 0], run["ego"][: k + 1, 0, 1], color=colour, lw=1.5)
            x, y, heading = run["ego"][k, 0, :3]
            ax.arrow(
                x,
                y,
                0.8 * np.cos(heading),
                0.8 * np.sin(heading),
                width=0.12,
                color=colour,
                label=labels[name] + (f" ({run['outcome'][0]})" if t >= n - 1 else ""),
            )
        ax.legend(loc="upper left", fontsize=7)
        seed = int(longest["seed"][0])
        ax.set_title(f"seed {seed}   t = {t * params.dt:.1f} s   ({perception} regime)")

    anim = FuncAnimation(fig, frame, frames=range(0, steps, stride))
    out.parent.mkdir(parents=True, exist_ok=True)
    anim.save(out, writer=PillowWriter(fps=int(round(1 / (params.dt * stride)))))
    plt.close(fig)


def main() -> None:
    pin_xla_cpu()
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2, 3])
    parser.add_argument(
        "--methods",
        nargs="+",
        default=["mppi"],
        help="METHOD[:ALPHA], METHOD one of mppi, raytold, seeded, policy, latent",
    )
    parser.add_argument("--ckpt", default=None)
    parser.add_argument("--perception", default="simulator", choices=PERCEPTIONS)
    parser.add_argument("--out", default="docs/trajectories.png")
    parser.add_argument("--gif", default=None, help="also write a GIF of the first seed")
    args = parser.parse_args()
    params = EnvParams()
    methods = [
        build_method(name, alpha, args.ckpt, perception=args.perception)
        for name, alpha in map(parse_method, args.methods)
    ]
    runs = record(methods, args.seeds, params)
    labels = {m.name: m.label for m in methods}
    plot_trajectories(runs, labels, args.seeds, params, Path(args.out), args.perception)
    print(f"wrote {args.out}")
    if args.gif:
        animate(runs, labels, params, Path(args.gif), args.perception)
        print(f"wrote {args.gif}")


if __name__ == "__main__":
    main()
