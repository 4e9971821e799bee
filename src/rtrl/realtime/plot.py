"""The timing distributions of a run of the loop: ``FOLDER/timing.png`` from ``steps.csv``.

Four histograms on log-spaced bins (milliseconds): the world's period between two received
actions, the absolute boundary error, the applied decisions' compute time and the
observation's age, each with its median and p99 marked; and the snapshot version per step
(when the run learned while acting). Late steps are counted in the title.
"""

from __future__ import annotations

import csv
import math
from pathlib import Path

import numpy as np

#: (column, title, log-spaced bins): the period and the observation's age sit near a
#: constant (linear bins over their 0.5-99.5 % range), the others span decades.
PANELS = (
    ("period", "period between received actions", False),
    ("boundary_error", "|boundary error| (at the world)", True),
    ("compute_s", "compute time of applied decisions", True),
    ("obs_age", "observation age", False),
)


def read_steps(path: Path) -> dict[str, np.ndarray]:
    """The columns of a ``steps.csv`` as float arrays (empty cells: NaN)."""
    with path.open(newline="") as handle:
        rows = list(csv.reader(handle))
    header, body = rows[0], rows[1:]
    columns = {name: np.full(len(body), math.nan) for name in header}
    for i, row in enumerate(body):
        for name, cell in zip(header, row, strict=False):
            if cell:
                columns[name][i] = float(cell)
    return columns


def plot_timing(folder: Path, title: str | None = None) -> Path | None:
    """Write ``folder/timing.png``; returns its path (None if there is no step yet)."""
    path = Path(folder) / "steps.csv"
    if not path.exists():
        return None
    steps = read_steps(path)
    if not len(steps["index"]):
        return None
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    learning = bool(np.nanmax(steps["version"]) > 0)
    fig, axes = plt.subplots(1, 5 if learning else 4, figsize=(20 if learning else 16, 3.6))
    for ax, (name, label, log) in zip(axes, PANELS, strict=False):
        values = np.abs(steps[name][np.isfinite(steps[name])]) * 1e3
        ax.set_title(label, fontsize=9)
        ax.set_xlabel("ms")
        if not len(values):
            ax.text(0.5, 0.5, "no value", ha="center", transform=ax.transAxes)
            continue
        if log:
            low = max(values.min(), 1e-4)
            high = max(values.max(), low * 1.01)
            ax.hist(np.clip(values, low, None), bins=np.geomspace(low, high, 60), color="C0")
            ax.set_xscale("log")
        else:
            low, high = np.percentile(values, [0.5, 99.5])
            high = max(high, low + 1e-3)
            ax.hist(np.clip(values, low, high), bins=np.linspace(low, high, 60), color="C0")
            ax.set_title(f"{label} (0.5-99.5 %)", fontsize=9)
        for q, style in ((50, "-"), (99, "--")):
            v = float(np.percentile(values, q))
            ax.axvline(v, color="C3", linestyle=style, label=f"p{q} {v:.3g} ms")
        ax.legend(fontsize=8)
    if learning:
        ax = axes[-1]
        version = np.where(steps["version"] >= 0, steps["version"], np.nan)
        ax.plot(np.arange(len(version)), version, ",")
        ax.set_title("snapshot version per step (gaps: late)", fontsize=9)
        ax.set_xlabel("loop step")
    late = int(np.sum(steps["on_time"] == 0))
    n = len(steps["index"])
    fig.suptitle(title or f"{n} steps, {late} late ({100 * late / n:.2f} %)", fontsize=10)
    fig.tight_layout()
    out = Path(folder) / "timing.png"
    fig.savefig(out, dpi=90)
    plt.close(fig)
    return out
