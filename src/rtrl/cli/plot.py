"""``rtrl plot LABEL=GLOB ... [--out F] [--markdown F] [--band ci95|std]``: compare runs."""

from __future__ import annotations

import argparse
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

from rtrl.cli.errors import UserError


def add_parser(commands: Any) -> None:
    from rtrl.experiments.aggregate import add_arguments

    parser = commands.add_parser(
        "plot",
        help="eval curves of groups of runs (mean and 95%% CI over seeds)",
        description=(
            "Aggregate the eval rows of metrics.csv over the run folders of each group "
            "(e.g. 'RTAC=runs/rtac-Pendulum-v1-s*') and print a steps x (mean ± std) table; "
            "--out also draws the paper-style figure."
        ),
    )
    add_arguments(parser)
    parser.set_defaults(run=run)


def run(args: argparse.Namespace) -> int:
    """Print the table; write the markdown and the plot if asked (as ``aggregate.run``)."""
    from rtrl.experiments.aggregate import load_groups, markdown_table, plot_curves

    try:
        curves = load_groups(args.groups)
    except ValueError as error:
        raise UserError(str(error)) from None
    table = markdown_table(curves)
    print(table, end="")
    if args.markdown:
        with _writing(args.markdown, "--markdown"):
            args.markdown.write_text(table)
    if args.plot:
        with _writing(args.plot, "--out"):
            plot_curves(curves, args.plot, args.title, args.band)
    return 0


@contextmanager
def _writing(path: Path, flag: str) -> Iterator[None]:
    """Turn an ``OSError`` while writing ``path`` into one line naming the flag."""
    try:
        yield
    except OSError as error:
        reason = error.strerror or str(error)
        raise UserError(f"{flag}: cannot write {str(path)!r}: {reason}") from None
