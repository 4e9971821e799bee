"""Aggregate evaluation curves over seeds: a steps × (mean ± std) table and a comparison plot.

``python -m rtrl.experiments.aggregate LABEL=GLOB [LABEL=GLOB ...] [--markdown F] [--plot F]``
reads ``metrics.csv`` of every run folder matching each glob, takes the eval rows'
``return_mean`` per seed, and reports, per step, the mean and standard deviation over seeds.
"""

from __future__ import annotations

import argparse
import glob
import statistics
from collections.abc import Sequence
from pathlib import Path

from rtrl.training.metrics import read_metrics

Curve = dict[int, list[float]]  # step -> eval return of each seed


def eval_curve(run_dirs: Sequence[Path]) -> Curve:
    """Per step, the eval ``return_mean`` of each run that has that step."""
    curve: Curve = {}
    for run_dir in run_dirs:
        for row in read_metrics(run_dir / "metrics.csv"):
            if row["phase"] == "eval" and row["return_mean"]:
                curve.setdefault(int(row["step"]), []).append(float(row["return_mean"]))
    return dict(sorted(curve.items()))


def _cell(values: list[float]) -> str:
    if not values:
        return ""
    std = statistics.pstdev(values) if len(values) > 1 else 0.0
    return f"{statistics.fmean(values):.0f} ± {std:.0f} (n={len(values)})"


def markdown_table(curves: dict[str, Curve]) -> str:
    """Steps as rows, one column per label: ``mean ± std (n=seeds)`` of the eval return."""
    steps = sorted({step for curve in curves.values() for step in curve})
    lines = ["| steps | " + " | ".join(curves) + " |", "|---" * (len(curves) + 1) + "|"]
    for step in steps:
        cells = [_cell(curve.get(step, [])) for curve in curves.values()]
        lines.append(f"| {step} | " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def plot_curves(curves: dict[str, Curve], out: Path, title: str = "") -> None:
    """Mean eval return with a ± std band per label."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6.4, 4.0), dpi=100)
    for label, curve in curves.items():
        steps = list(curve)
        means = [statistics.fmean(v) for v in curve.values()]
        stds = [statistics.pstdev(v) if len(v) > 1 else 0.0 for v in curve.values()]
        ax.plot(steps, means, marker="o", ms=3, label=label)
        low = [m - s for m, s in zip(means, stds, strict=True)]
        high = [m + s for m, s in zip(means, stds, strict=True)]
        ax.fill_between(steps, low, high, alpha=0.2, lw=0)
    ax.set_xlabel("env steps")
    ax.set_ylabel("eval return (mean ± std over seeds)")
    ax.set_title(title)
    ax.grid(alpha=0.3)
    ax.legend(loc="lower right")
    fig.tight_layout()
    fig.savefig(out)
    plt.close(fig)


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("groups", nargs="+", metavar="LABEL=GLOB", help="runs of one curve")
    parser.add_argument("--markdown", type=Path, help="also write the table here")
    parser.add_argument("--plot", type=Path, help="write a comparison plot here")
    parser.add_argument("--title", default="")
    args = parser.parse_args(argv)
    curves = {}
    for group in args.groups:
        label, _, pattern = group.partition("=")
        run_dirs = [Path(p) for p in sorted(glob.glob(pattern)) if Path(p, "metrics.csv").exists()]
        if not run_dirs:
            parser.error(f"no run folders match {pattern!r}")
        curves[label] = eval_curve(run_dirs)
    table = markdown_table(curves)
    print(table, end="")
    if args.markdown:
        args.markdown.write_text(table)
    if args.plot:
        plot_curves(curves, args.plot, args.title)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
