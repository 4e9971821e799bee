"""The ``rtrl`` command: ``rtrl train``, ``rtrl eval``, ``rtrl export``, ``rtrl bench``,
``rtrl plot``.

The CLI only parses typed configs and calls the library; user errors end with one line on
stderr and a non-zero exit status, never a traceback.
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence

from rtrl.cli.errors import UserError, user_errors


def build_parser() -> argparse.ArgumentParser:
    from rtrl.cli import bench, evaluate, export, plot, train

    parser = argparse.ArgumentParser(
        prog="rtrl",
        description="Real-time reinforcement learning (Ramstedt & Pal, NeurIPS 2019).",
    )
    commands = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    train.add_parser(commands)
    evaluate.add_parser(commands)
    export.add_parser(commands)
    bench.add_parser(commands)
    plot.add_parser(commands)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the ``rtrl`` console script; returns the exit status."""
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        with user_errors():
            return int(args.run(args))
    except UserError as error:
        print(f"rtrl {args.command}: error: {error}", file=sys.stderr)
        return error.status


__all__ = ["main"]
