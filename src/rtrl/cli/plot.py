"""``rtrl plot``: learning curves of a sweep folder, or of groups of runs.

- ``rtrl plot SWEEP_DIR [--figure NAME] --out FIG``: a folder holding ``sweep.json`` is a
  sweep: one panel per env, one line per setting (of the paper figure ``NAME`` of
  :data:`rtrl.experiments.sweep_presets.FIGURES`, default every setting of the sweep),
  smoothed as in the paper (docs/report.md); the table printed is each setting's final
  return per env.
- ``rtrl plot LABEL=GLOB ... [--out F] [--markdown F] [--band ci95|std]``: any other
  argument is a group of run folders, as before (:mod:`rtrl.experiments.aggregate`).
"""

from __future__ import annotations

import argparse
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import TYPE_CHECKING, Any

from rtrl.cli.errors import UserError

if TYPE_CHECKING:
    from rtrl.experiments.curves import SweepCurves


def add_parser(commands: Any) -> None:
    from rtrl.experiments.aggregate import add_arguments
    from rtrl.experiments.sweep_presets import FIGURES

    parser = commands.add_parser(
        "plot",
        help="eval curves of a sweep folder or of groups of runs (mean and 95%% CI)",
        description=(
            "Given a sweep folder (one holding sweep.json): one panel per env, one line per "
            "setting, each run smoothed as in the paper, mean and 95% CI over seeds; "
            "--out fig.png also writes fig.pdf. Otherwise: aggregate the eval rows of "
            "metrics.csv over the run folders of each group (e.g. "
            "'RTAC=runs/rtac-Pendulum-v1-s*') and print a steps x (mean ± std) table; "
            "--out also draws the figure."
        ),
    )
    add_arguments(parser)
    parser.add_argument(
        "--figure",
        choices=sorted(FIGURES),
        help="sweep folders only: the settings of this paper figure [every setting]",
    )
    parser.set_defaults(run=run)


def run(args: argparse.Namespace) -> int:
    """Plot a sweep folder, or groups of runs as ``aggregate.run`` does."""
    from rtrl.experiments.curves import is_sweep_dir

    if len(args.groups) == 1 and is_sweep_dir(args.groups[0]):
        return run_sweep(args, Path(args.groups[0]))
    if args.figure:
        raise UserError("--figure needs a sweep folder (one holding sweep.json)")
    return run_groups(args)


def run_groups(args: argparse.Namespace) -> int:
    """``LABEL=GLOB`` groups: print the table; write the markdown and the plot if asked."""
    from rtrl.experiments.aggregate import load_groups, markdown_table, plot_curves

    try:
        curves = load_groups(args.groups)
    except ValueError as error:
        raise UserError(str(error)) from None
    _table(args, markdown_table(curves))
    if args.plot:
        with _writing(args.plot, "--out"):
            plot_curves(curves, args.plot, args.title, args.band)
    return 0


def _table(args: argparse.Namespace, table: str) -> None:
    """Print the Markdown table; with ``--markdown``, write it there too."""
    print(table, end="")
    if args.markdown:
        with _writing(args.markdown, "--markdown"):
            args.markdown.write_text(table)


def run_sweep(args: argparse.Namespace, sweep_dir: Path) -> int:
    """A sweep folder: print the final-return table; draw the panels with ``--out``."""
    from rtrl.experiments.curves import read_sweep
    from rtrl.experiments.figures import plot_sweep, twin_paths
    from rtrl.experiments.sweep_presets import FIGURES

    if args.band != "ci95":
        raise UserError("a sweep's figure shows the 95% CI over seeds; --band std is for groups")
    try:
        curves = read_sweep(sweep_dir)
        if args.plot:
            twin_paths(args.plot)
    except ValueError as error:  # CurveError, or a figure suffix
        raise UserError(str(error)) from None
    settings, title = curves.settings, args.title or curves.name
    if args.figure:
        figure_title, figure_settings, _ = FIGURES[args.figure]
        settings = [s.label for s in figure_settings if s.label in curves.settings]
        if not any(curves.of(s, env) for s in settings for env in curves.envs):
            wanted = ", ".join(s.label for s in figure_settings)
            raise UserError(f"{args.figure} plots {wanted}: none has runs in {str(sweep_dir)!r}")
        title = args.title or f"{args.figure}: {figure_title}"
    _table(args, final_table(curves, settings))
    if args.plot:
        with _writing(args.plot, "--out"):
            for path in plot_sweep(curves, settings, args.plot, title):
                print(f"wrote {path}")
    return 0


def final_table(curves: SweepCurves, settings: list[str]) -> str:
    """Env rows, setting columns: final return ``mean ± 95 % CI (n=seeds)``."""
    from rtrl.experiments.curves import final_return, summarise

    lines = ["| env | " + " | ".join(settings) + " |", "|---" * (len(settings) + 1) + "|"]
    for env in curves.envs:
        cells = []
        for setting in settings:
            runs = curves.of(setting, env)
            s = summarise([final_return(r) for r in runs]) if runs else None
            cells.append(f"{s.mean:.1f} ± {s.ci95:.1f} (n={s.n})" if s else "")
        lines.append(f"| {env} | " + " | ".join(cells) + " |")
    return "final return (mean of the last 10 % of evaluations; mean ± 95 % CI):\n\n" + (
        "\n".join(lines) + "\n"
    )


@contextmanager
def _writing(path: Path, flag: str) -> Iterator[None]:
    """Turn an ``OSError`` while writing ``path`` into one line naming the flag."""
    try:
        yield
    except OSError as error:
        reason = error.strerror or str(error)
        raise UserError(f"{flag}: cannot write {str(path)!r}: {reason}") from None
