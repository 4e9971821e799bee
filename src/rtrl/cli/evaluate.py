"""``rtrl eval RUN_DIR [--episodes N]``: evaluate a run's latest checkpoint."""

from __future__ import annotations

import argparse
import json
from pathlib import Path
from typing import Any

from rtrl.cli.errors import UserError


def add_parser(commands: Any) -> None:
    parser = commands.add_parser(
        "eval",
        help="evaluate the latest checkpoint of a run folder",
        description=(
            "Run the deterministic policy of RUN_DIR's latest checkpoint for N episodes, in "
            "the run's own setting (real-time runs are evaluated in real time)."
        ),
    )
    parser.add_argument("run_dir", metavar="RUN_DIR", type=Path, help="a folder of rtrl train")
    parser.add_argument("--episodes", type=int, default=10, help="episodes to run [10]")
    parser.add_argument("--seed", type=int, default=None, help="env seed [the run's seed]")
    parser.add_argument("--json", action="store_true", help="print the result as JSON")
    parser.set_defaults(run=run)


def run(args: argparse.Namespace) -> int:
    from rtrl.training.evaluate_run import evaluate_run

    if args.episodes <= 0:
        raise UserError(f"--episodes must be a positive integer, got {args.episodes}")
    result = evaluate_run(args.run_dir, args.episodes, args.seed)
    if args.json:
        print(json.dumps(result))
    else:
        print(
            f"{result['agent']} on {result['env']} at step {result['step']}: return "
            f"{result['return_mean']:.1f} ± {result['return_std']:.1f} over "
            f"{result['episodes']} episodes (length {result['length_mean']:.0f})"
        )
    return 0
