"""``rtrl bench [--quick] [--env ID] [--steps N] [--repeats N] [--agents sb3 sac rtac] ...``
and ``rtrl bench latency RUN_DIR [--calls N]`` (a trained policy's acting latency)."""

from __future__ import annotations

import argparse
import dataclasses
from pathlib import Path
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
        "target",
        nargs="*",
        metavar="latency RUN_DIR",
        help="`latency RUN_DIR`: acting latency of RUN_DIR's policy (median, p99), to choose "
        "rtrl run's --dt; no argument: the training-speed benchmark",
    )
    parser.add_argument(
        "--calls",
        type=int,
        default=20_000,
        metavar="N",
        help="latency: timed calls per acting path [default: 20000]",
    )
    parser.add_argument(
        "--quick", action="store_true", help="a seconds-long smoke run (Pendulum-v1, tiny counts)"
    )
    owners = add_config_flags(parser, [("bench", BenchConfig)])
    parser.set_defaults(run=run, owners=owners)


def latency(args: argparse.Namespace) -> int:
    """Median and p99 µs of one observation → one action, for each acting path."""
    from rtrl.experiments.bench_timing import act_latencies
    from rtrl.training.evaluate_run import load_run_agent

    if len(args.target) != 2 or args.target[0] != "latency":
        raise UserError(f"unknown bench target {' '.join(args.target)!r}: use `latency RUN_DIR`")
    if args.calls <= 0:
        raise UserError(f"--calls must be a positive integer, got {args.calls}")
    spec, agent, step = load_run_agent(Path(args.target[1]))
    print(f"{spec.agent} on {spec.env.id} at step {step}: acting latency, {args.calls} calls")
    print("| path | median µs | p99 µs |\n|---|---|---|")
    found = act_latencies(agent, args.calls)
    for path, (median, p99) in found.items():
        print(f"| {path} | {median:.1f} | {p99:.1f} |")
    print(
        f"rtrl run acts with `act` (p99 {found['act'][1] / 1000:.3f} ms); acting while "
        f"training would use `act_stochastic` (p99 {found['act_stochastic'][1] / 1000:.3f} "
        "ms). Choose --dt well above it plus the world's own step (docs/realtime.md)."
    )
    return 0


def run(args: argparse.Namespace) -> int:
    from rtrl.experiments.bench import QUICK, BenchConfig, run_bench

    if args.target:
        return latency(args)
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
