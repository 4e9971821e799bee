"""Training while acting vs turn-based training: a table and a figure from run folders.

Each group is a list of run folders (one per seed) of ``rtrl train`` (turn-based) or
``rtrl train --clock wall`` (live). Per run: the final eval return, the eval return's area
under the curve, and for live runs the late steps, the boundary error's p99 and the
learner's updates/s and updates per loop step (from ``realtime/<n>/summary.json`` and
``metrics.csv``); for turn-based runs the updates/s of the train rows. Per group: the
mean and the 95 % t-interval of the final return. The figure plots each group's mean
eval curve with its per-seed curves.

    python benchmarks/live_report.py [--title=TEXT] OUT.md OUT.png NAME=RUN_DIR,... [NAME=...]
"""

from __future__ import annotations

import csv
import json
import math
import statistics
import sys
from pathlib import Path
from typing import Any

import numpy as np
from scipy import stats


def read_rows(run: Path) -> list[dict[str, str]]:
    with (run / "metrics.csv").open() as handle:
        return list(csv.DictReader(handle))


def summarise(run: Path) -> dict[str, Any]:
    rows = read_rows(run)
    evals = [(int(r["step"]), float(r["return_mean"])) for r in rows if r["phase"] == "eval"]
    train = [r for r in rows if r["phase"] == "train"]
    out: dict[str, Any] = {
        "run": run.name,
        "final": evals[-1][1],
        "auc": float(np.mean([v for _, v in evals])),
        "curve": evals,
    }
    timing = (
        sorted((run / "realtime").glob("*/summary.json")) if (run / "realtime").is_dir() else []
    )
    if timing:
        s = json.loads(timing[-1].read_text())
        out.update(
            steps=s["steps"],
            late=s["late_steps"],
            late_pct=100 * s["late_share"],
            err_med_ms=1e3 * s["boundary_error"]["median"],
            err_p99_ms=1e3 * s["boundary_error"]["p99"],
            period_mean_ms=1e3 * s["period"]["mean"],
        )
        updates = int(train[-1]["updates"])
        elapsed = float(train[-1]["time_elapsed_s"])
        out.update(updates=updates, updates_per_s=updates / elapsed, per_step=updates / s["steps"])
    else:
        elapsed = float(train[-1]["time_elapsed_s"])
        steps = int(train[-1]["step"])
        start = json.loads((run / "config.json").read_text())["train"]["start_training"]
        updates = max(steps - start + 1, 0)
        out.update(updates=updates, updates_per_s=updates / elapsed, per_step=updates / steps)
    return out


def interval(values: list[float]) -> tuple[float, float]:
    mean = statistics.fmean(values)
    if len(values) < 2:
        return mean, math.nan
    half = stats.t.ppf(0.975, len(values) - 1) * statistics.stdev(values) / math.sqrt(len(values))
    return mean, half


def main() -> None:
    args = sys.argv[1:]
    title = "RTAC on Pendulum-v1: training while acting vs turn-based"
    if args and args[0].startswith("--title="):
        title = args.pop(0).split("=", 1)[1]
    md, png, *groups = args
    results: dict[str, list[dict[str, Any]]] = {}
    for group in groups:
        name, runs = group.split("=", 1)
        results[name] = [summarise(Path(r)) for r in runs.split(",")]
    lines = [
        "| group | run | final eval | AUC | late | late % | boundary err median / p99 ms | "
        "mean period ms | updates | updates/s | updates per step |",
        "|---" * 11 + "|",
    ]
    for name, runs in results.items():
        for r in runs:
            live = "late" in r
            cells = [
                name,
                r["run"],
                f"{r['final']:.1f}",
                f"{r['auc']:.1f}",
                str(r["late"]) if live else "",
                f"{r['late_pct']:.2f}" if live else "",
                f"{r['err_med_ms']:.3f} / {r['err_p99_ms']:.2f}" if live else "",
                f"{r['period_mean_ms']:.3f}" if live else "",
                str(r["updates"]),
                f"{r['updates_per_s']:.1f}",
                f"{r['per_step']:.2f}",
            ]
            lines.append("| " + " | ".join(cells) + " |")
    lines += ["", "| group | final eval mean ± 95 % CI half-width | AUC mean |", "|---|---|---|"]
    for name, runs in results.items():
        mean, half = interval([r["final"] for r in runs])
        auc = statistics.fmean(r["auc"] for r in runs)
        lines.append(f"| {name} | {mean:.1f} ± {half:.1f} | {auc:.1f} |")
    Path(md).write_text("\n".join(lines) + "\n")
    print("\n".join(lines))

    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(7, 4.2))
    for i, (name, runs) in enumerate(results.items()):
        color = f"C{i}"
        for r in runs:
            steps, values = zip(*r["curve"], strict=True)
            ax.plot(steps, values, color=color, alpha=0.3, linewidth=0.8)
        steps = [s for s, _ in runs[0]["curve"]]
        mean = np.mean([[v for _, v in r["curve"]][: len(steps)] for r in runs], axis=0)
        ax.plot(steps, mean, color=color, linewidth=2, label=f"{name} ({len(runs)} seeds)")
    ax.set_xlabel("env steps (loop steps for live runs)")
    ax.set_ylabel("eval return")
    ax.set_title(title)
    ax.legend()
    fig.tight_layout()
    fig.savefig(png, dpi=100)


if __name__ == "__main__":
    main()
