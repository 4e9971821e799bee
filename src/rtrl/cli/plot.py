"""``rtrl plot LABEL=GLOB ... [--out F] [--markdown F] [--band ci95|std]``: compare runs."""

from __future__ import annotations

import argparse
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
    from rtrl.experiments import aggregate

    try:
        return aggregate.run(args)
    except ValueError as error:
        raise UserError(str(error)) from None
