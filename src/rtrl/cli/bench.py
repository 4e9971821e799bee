"""``rtrl bench [--quick] [--env ID] [--steps N] [--repeats N] [--agents sb3 sac rtac] ...``."""

from __future__ import annotations

import argparse
import dataclasses
from typing import Any

from rtrl.cli.errors import UserError
from rtrl.cli.options import add_config_flags, explicit_fields, with_flag_names


def add_parser(commands: Any) -> None:
    from rtrl.experiments.bench import BenchConfig

    parser = commands.add_parser(
        "bench",
        help="training speed of rtrl SAC/RTAC vs Stable-Baselines3 SAC on this machine",
        description=(
            "Alternating training runs of SB3 SAC and rtrl SAC/RTAC (same settings, one "
            "update per env step): steps/s, ratio to SB3, ms/update, fraction of the FLOP "
            "floor and acting latency. Needs stable-baselines3 for the sb3 contestant."
        ),
    )
    parser.add_argument(
        "--quick", action="store_true", help="a seconds-long smoke run (Pendulum-v1, tiny counts)"
    )
    owners = add_config_flags(parser, [("bench", BenchConfig)])
    parser.set_defaults(run=run, owners=owners)


def run(args: argparse.Namespace) -> int:
    from rtrl.experiments.bench import QUICK, BenchConfig, run_bench

    base = QUICK if args.quick else BenchConfig()
    try:
        config = dataclasses.replace(base, **explicit_fields(args, args.owners, "bench"))
    except (ValueError, TypeError) as error:
        raise UserError(with_flag_names(str(error), BenchConfig)) from None
    if "sb3" in config.agents:
        try:
            import stable_baselines3  # noqa: F401
        except ImportError:
            raise UserError(
                "the sb3 contestant needs stable-baselines3 (pip install 'rtrl[bench]'), "
                "or pass --agents sac rtac"
            ) from None
    try:
        run_bench(config)
    except ValueError as error:
        raise UserError(str(error)) from None
    return 0
