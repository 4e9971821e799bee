"""The ``rtrl`` command: ``rtrl train``, ``rtrl eval``, ``rtrl export``, ``rtrl sweep``,
``rtrl bench``, ``rtrl plot``, ``rtrl report``.

The CLI only parses typed configs and calls the library; user errors end with one line on
stderr and a non-zero exit status, never a traceback (usage errors: status 2, from the
subcommand that was given the bad argument, :mod:`rtrl.cli.parser`).
"""

from __future__ import annotations

import sys
from collections.abc import Sequence

import rtrl
from rtrl.cli.errors import UserError, user_errors
from rtrl.cli.parser import Parser


def build_parser() -> Parser:
    from rtrl.cli import bench, evaluate, export, plot, report, run, sweep, train

    parser = Parser(
        prog="rtrl",
        description="Real-time reinforcement learning (Ramstedt & Pal, NeurIPS 2019).",
    )
    parser.add_argument("--version", action="version", version=f"rtrl {rtrl.__version__}")
    commands = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    train.add_parser(commands)
    evaluate.add_parser(commands)
    run.add_parser(commands)
    export.add_parser(commands)
    sweep.add_parser(commands)
    bench.add_parser(commands)
    plot.add_parser(commands)
    report.add_parser(commands)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the ``rtrl`` console script; returns the exit status."""
    from rtrl.cli.train import with_resumed_agent

    arguments = list(sys.argv[1:] if argv is None else argv)
    command = arguments[0] if arguments else ""
    try:
        with user_errors():
            arguments = with_resumed_agent(arguments)
            args = build_parser().parse_args(arguments)
            return int(args.run(args))
    except UserError as error:
        label = f" {error.label}:" if error.label else ""
        print(f"rtrl {command}:{label} {error}", file=sys.stderr)
        return error.status
    except KeyboardInterrupt:  # Ctrl-C outside training's own handler (e.g. while starting)
        print(f"rtrl {command}: interrupted", file=sys.stderr)
        return 130


__all__ = ["main"]
