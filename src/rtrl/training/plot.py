"""The learning curve of one run (``curve.png``): evaluation return ± std and training return."""

from __future__ import annotations

import math
from pathlib import Path

from rtrl.training.metrics import read_metrics


def _series(rows: list[dict[str, str]], phase: str) -> tuple[list[int], list[float], list[float]]:
    steps, means, stds = [], [], []
    for row in rows:
        if row["phase"] == phase and row["return_mean"]:
            steps.append(int(row["step"]))
            means.append(float(row["return_mean"]))
            stds.append(float(row["return_std"] or 0.0))
    return steps, means, stds


def plot_run(metrics_csv: Path, out: Path, title: str = "") -> None:
    """Draw eval return (mean ± std band) and train episode return vs env steps to ``out``."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    rows = read_metrics(metrics_csv)
    fig, ax = plt.subplots(figsize=(6.4, 4.0), dpi=100)
    steps, means, _ = _series(rows, "train")
    if steps:
        ax.plot(steps, means, color="tab:gray", alpha=0.6, lw=1, label="train episodes")
    steps, means, stds = _series(rows, "eval")
    if steps:
        low = [m - s for m, s in zip(means, stds, strict=True)]
        high = [m + s for m, s in zip(means, stds, strict=True)]
        ax.fill_between(steps, low, high, color="tab:blue", alpha=0.2, lw=0)
        ax.plot(steps, means, color="tab:blue", marker="o", ms=3, label="eval (deterministic)")
    ax.set_xlabel("env steps")
    ax.set_ylabel("episode return")
    ax.set_title(title)
    ax.grid(alpha=0.3)
    if not all(math.isnan(v) for v in means):
        ax.legend(loc="lower right")
    fig.tight_layout()
    tmp = out.with_suffix(".tmp.png")
    fig.savefig(tmp)
    plt.close(fig)
    tmp.replace(out)
