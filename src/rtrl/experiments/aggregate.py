"""Aggregate evaluation curves over seeds: a steps × (mean ± std) table and a comparison plot.

``rtrl plot LABEL=GLOB [LABEL=GLOB ...] [--markdown F] [--out F] [--band ci95|std]`` (or
``python -m rtrl.experiments.aggregate``) reads ``metrics.csv`` of every run folder matching
each glob, takes the eval rows' ``return_mean`` per seed, and reports, per step, the mean and
standard deviation over seeds; the plot shades a 95 % confidence band of the mean (Student t,
as in the paper's figures) or ± one standard deviation.
"""

from __future__ import annotations

import argparse
import glob
import statistics
from collections.abc import Sequence
from pathlib import Path

from rtrl.training.metrics import read_metrics

Curve = dict[int, list[float]]  # step -> eval return of each seed

#: Two-sided 95 % quantiles of Student's t for 1..30 degrees of freedom (then ≈ normal).
T95 = (12.706, 4.303, 3.182, 2.776, 2.571, 2.447, 2.365, 2.306, 2.262, 2.228, 2.201, 2.179,
       2.160, 2.145, 2.131, 2.120, 2.110, 2.101, 2.093, 2.086, 2.080, 2.074, 2.069, 2.064,
       2.060, 2.056, 2.052, 2.048, 2.045, 2.042)  # fmt: skip


def band_halfwidth(values: Sequence[float], band: str) -> float:
    """Half-width of the band around the mean: ``std`` (population) or ``ci95`` of the mean."""
    if len(values) < 2:
        return 0.0
    if band == "std":
        return statistics.pstdev(values)
    t = T95[len(values) - 2] if len(values) - 1 <= len(T95) else 1.960
    return t * statistics.stdev(values) / len(values) ** 0.5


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


def plot_curves(curves: dict[str, Curve], out: Path, title: str = "", band: str = "ci95") -> None:
    """Mean eval return per label with a shaded band (see :func:`band_halfwidth`)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6.4, 4.0), dpi=100)
    for label, curve in curves.items():
        steps = list(curve)
        means = [statistics.fmean(v) for v in curve.values()]
        widths = [band_halfwidth(v, band) for v in curve.values()]
        ax.plot(steps, means, marker="o", ms=3, label=label)
        low = [m - w for m, w in zip(means, widths, strict=True)]
        high = [m + w for m, w in zip(means, widths, strict=True)]
        ax.fill_between(steps, low, high, alpha=0.2, lw=0)
    ax.set_xlabel("env steps")
    shown = "95% CI" if band == "ci95" else "± std"
    ax.set_ylabel(f"eval return (mean, {shown} over seeds)")
    ax.set_title(title)
    ax.grid(alpha=0.3)
    ax.legend(loc="lower right")
    fig.tight_layout()
    fig.savefig(out)
    plt.close(fig)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """The arguments of ``rtrl plot`` (shared with ``python -m rtrl.experiments.aggregate``)."""
    parser.add_argument("groups", nargs="+", metavar="LABEL=GLOB", help="run folders of a curve")
    parser.add_argument("--markdown", type=Path, help="also write the table here")
    parser.add_argument("--out", "--plot", type=Path, dest="plot", help="write the plot here")
    parser.add_argument("--band", choices=("ci95", "std"), default="ci95", help="[ci95]")
    parser.add_argument("--title", default="", help="plot title")


def load_groups(groups: Sequence[str]) -> dict[str, Curve]:
    """``LABEL=GLOB`` strings -> label -> curve; ``ValueError`` for a glob without runs."""
    curves = {}
    for group in groups:
        label, sep, pattern = group.partition("=")
        if not sep:
            label, pattern = Path(group).name, group
        run_dirs = [Path(p) for p in sorted(glob.glob(pattern)) if Path(p, "metrics.csv").exists()]
        if not run_dirs:
            raise ValueError(f"no run folders with a metrics.csv match {pattern!r}")
        curves[label] = eval_curve(run_dirs)
    return curves


def run(args: argparse.Namespace) -> int:
    """Print the table; write the markdown and the plot if asked."""
    curves = load_groups(args.groups)
    table = markdown_table(curves)
    print(table, end="")
    if args.markdown:
        args.markdown.write_text(table)
    if args.plot:
        plot_curves(curves, args.plot, args.title, args.band)
    return 0


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=(__doc__ or "").splitlines()[0])
    add_arguments(parser)
    args = parser.parse_args(argv)
    try:
        return run(args)
    except ValueError as error:
        parser.error(str(error))


if __name__ == "__main__":
    raise SystemExit(main())
