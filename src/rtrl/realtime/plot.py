"""The timing distributions of a run of the loop: ``FOLDER/timing.png`` from ``steps.csv``.

Four histograms on log-spaced bins (milliseconds): the world's period between two received
actions, the absolute boundary error, the applied decisions' compute time and the
observation's age, each with its median and p99 marked; with decisions older than a step
(staggered workers) also the applied action's age in steps and the interval between new
actions (its spread: the jitter); with measured delays (a random-delay observation on a
clock) the shares of ``α``, ``κ`` and ``β``; and the snapshot version per step (when the
run learned while acting). Late steps are counted in the title.
"""

from __future__ import annotations

import csv
import math
from pathlib import Path
from typing import Any

import numpy as np

#: (column, title, log-spaced bins): the period and the observation's age sit near a
#: constant (linear bins over their 0.5-99.5 % range), the others span decades.
PANELS = (
    ("period", "period between received actions", False),
    ("boundary_error", "|boundary error| (at the world)", True),
    ("compute_s", "compute time of applied decisions", True),
    ("obs_age", "observation age", False),
)


#: With staggered workers: the applied action's age and the interval between new actions.
AGED_PANELS = (
    ("action_age_s", "age of the applied action", False),
    ("action_interval", "interval between new actions", False),
)
DELAY_COLUMNS = ("alpha", "kappa", "beta")


def _age_panel(ax: Any, ages: np.ndarray) -> None:
    """The applied actions' ages in steps (late steps, age 0, left out)."""
    landed = ages[np.isfinite(ages) & (ages > 0)].astype(int)
    ax.set_title("action age (steps)", fontsize=9)
    ax.set_xlabel("steps")
    if len(landed):
        values, counts = np.unique(landed, return_counts=True)
        ax.bar(values, counts, color="C0")
        ax.set_xticks(values)


def _delays_panel(ax: Any, steps: dict[str, np.ndarray]) -> None:
    """The shares of the steps at each measured delay, ``α``, ``κ`` and ``β`` side by side."""
    ax.set_title("measured delays", fontsize=9)
    ax.set_xlabel("steps")
    ax.set_ylabel("share of steps")
    for offset, (name, symbol) in enumerate(zip(DELAY_COLUMNS, "ακβ", strict=True)):
        column = steps[name]
        values, counts = np.unique(column[np.isfinite(column)].astype(int), return_counts=True)
        ax.bar(values + 0.27 * (offset - 1), counts / counts.sum(), 0.27, label=symbol)
    ax.legend(fontsize=8)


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


def _histogram_panel(ax: Any, column: np.ndarray, label: str, log: bool) -> None:
    """A histogram of ``|column|`` in ms with its median and p99 (log bins, or the central
    99 % on linear bins)."""
    values = np.abs(column[np.isfinite(column)]) * 1e3
    ax.set_title(label, fontsize=9)
    ax.set_xlabel("ms")
    if not len(values):
        ax.text(0.5, 0.5, "no value", ha="center", transform=ax.transAxes)
        return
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
    ages = steps.get("action_age", np.zeros(1))
    aged = bool(np.nanmax(ages) > 1)
    panels = PANELS + (AGED_PANELS if aged else ())
    delayed = all(name in steps for name in DELAY_COLUMNS) and bool(
        np.isfinite(steps["alpha"]).any()
    )
    count = len(panels) + learning + aged + delayed
    rows = 1 if count <= 5 else 2
    columns = math.ceil(count / rows)
    fig, grid = plt.subplots(rows, columns, figsize=(4 * columns, 3.6 * rows), squeeze=False)
    axes = list(grid.reshape(-1))
    for spare in axes[count:]:
        spare.set_visible(False)
    axes = axes[:count]
    if aged:
        _age_panel(axes[len(panels)], ages)
    if delayed:
        _delays_panel(axes[len(panels) + aged], steps)
    for ax, (name, label, log) in zip(axes, panels, strict=False):
        _histogram_panel(ax, steps[name], label, log)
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
