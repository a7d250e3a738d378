"""Learning curves of a training run from its ``RUN_DIR/metrics.jsonl``.

    python experiments/plot_learning_curves.py --run-dir runs/cpu --out docs/learning_curves.png

Four panels against env steps: training episode outcomes (success / collision / out of bounds /
timeout rates over the episodes that ended in each logging interval, smoothed), the mean
undiscounted episode return, the model losses (log scale) and the policy's Q estimate.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

OUTCOMES = {
    "success_rate": "success",
    "collision_rate": "collision",
    "out_of_bounds_rate": "out of bounds",
    "timeout_rate": "timeout",
}
LOSSES = {
    "consistency_loss": "latent consistency",
    "reward_loss": "reward CE",
    "value_loss": "value CE",
}


def read_metrics(run_dir: Path) -> list[dict]:
    """The JSON lines of ``run_dir/metrics.jsonl``; a resumed run's repeated steps keep the
    last entry."""
    rows = {}
    for line in (run_dir / "metrics.jsonl").read_text().splitlines():
        row = json.loads(line)
        rows[row["step"]] = row
    return [rows[s] for s in sorted(rows)]


def series(rows: list[dict], key: str) -> tuple[np.ndarray, np.ndarray]:
    """(env_steps, values) where ``key`` was logged and not null."""
    pts = [(r["env_steps"], r[key]) for r in rows if r.get(key) is not None]
    if not pts:
        return np.zeros(0), np.zeros(0)
    x, y = zip(*pts, strict=True)
    return np.asarray(x, float), np.asarray(y, float)


def smooth(y: np.ndarray, window: int) -> np.ndarray:
    """Trailing moving average over ``window`` points (shorter at the start)."""
    if len(y) == 0:
        return y
    c = np.cumsum(np.insert(y, 0, 0.0))
    n = np.minimum(np.arange(1, len(y) + 1), window)
    return (c[1:] - c[np.arange(1, len(y) + 1) - n]) / n


def plot(run_dir: Path, out: Path, window: int) -> None:
    rows = read_metrics(run_dir)
    fig, axes = plt.subplots(2, 2, figsize=(11, 7), sharex=True)
    ax = axes[0, 0]
    for key, label in OUTCOMES.items():
        x, y = series(rows, key)
        ax.plot(x, smooth(y, window), label=label)
    ax.set_ylabel("rate over ended episodes")
    ax.set_ylim(-0.02, 1.02)
    ax.legend(loc="upper right", fontsize=8)
    ax.set_title("training episodes (behaviour policy)")
    ax = axes[0, 1]
    x, y = series(rows, "episode_return")
    ax.plot(x, y, alpha=0.3, color="C0")
    ax.plot(x, smooth(y, window), color="C0")
    ax.set_ylabel("episode return (undiscounted)")
    ax.set_title("return")
    ax = axes[1, 0]
    for key, label in LOSSES.items():
        x, y = series(rows, key)
        ax.plot(x, y, label=label)
    ax.set_yscale("log")
    ax.set_ylabel("loss")
    ax.legend(fontsize=8)
    ax.set_title("model losses")
    ax = axes[1, 1]
    x, y = series(rows, "q_mean")
    ax.plot(x, y, label="Q(z, π(z)) mean")
    x, y = series(rows, "td_target_mean")
    ax.plot(x, y, label="TD target mean")
    ax.set_ylabel("return estimate")
    ax.legend(fontsize=8)
    ax.set_title("value")
    for ax in axes[1]:
        ax.set_xlabel("env steps")
    last = rows[-1]
    fig.suptitle(
        f"{run_dir}: {last['step']} steps, {last['env_steps']} env steps, "
        f"{last['updates']} updates (smoothing window {window} logs)"
    )
    fig.tight_layout()
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=110)
    print(f"wrote {out}")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--run-dir", type=Path, default=Path("runs/cpu"))
    parser.add_argument("--out", type=Path, default=Path("docs/learning_curves.png"))
    parser.add_argument("--window", type=int, default=5, help="moving-average window, in logs")
    args = parser.parse_args()
    plot(args.run_dir, args.out, args.window)


if __name__ == "__main__":
    main()
