"""``rtrl train {sac,rtac} [--preset NAME] [--env ID] [--steps N] ...``."""

from __future__ import annotations

import argparse
import dataclasses
from typing import Any

from rtrl.cli.errors import UserError
from rtrl.cli.options import add_config_flags, explicit_fields
from rtrl.envs import EnvConfig
from rtrl.experiments import PRESETS
from rtrl.training import TrainConfig

EPILOG = """\
Every config field is a flag; defaults are the paper's (Table "Hyperparameters").
The run folder (--out, default runs/<agent>-<env>-s<seed>) holds config.json,
metrics.csv, TensorBoard events, curve.png and checkpoint/. Running the same command
again resumes from the last checkpoint; a larger --steps extends a finished run.

presets (--preset NAME; explicit flags override):
"""


def add_parser(commands: Any) -> None:
    from rtrl.training.spec import AGENTS

    epilog = EPILOG + "\n".join(f"  {p.name:14} {p.description}" for p in PRESETS.values())
    parser = commands.add_parser(
        "train",
        help="train SAC or RTAC (rtrl train rtac --env Pendulum-v1)",
        description="Train an agent; the same command resumes an interrupted run.",
        epilog=epilog,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    agents = parser.add_subparsers(dest="agent", required=True, metavar="AGENT")
    for name, (agent_class, config_class) in AGENTS.items():
        summary = (agent_class.__doc__ or name).splitlines()[0].replace("``", "")
        sub = agents.add_parser(
            name,
            help=summary,
            description=f"Train {name}: {summary}",
            epilog=epilog,
            formatter_class=argparse.RawDescriptionHelpFormatter,
        )
        sub.add_argument(
            "--preset", choices=sorted(PRESETS), default="paper", help="starting configs [paper]"
        )
        owners = add_config_flags(
            sub, [("env", EnvConfig), ("agent", config_class), ("train", TrainConfig)]
        )
        sub.set_defaults(run=run, owners=owners)


def resolve(args: argparse.Namespace) -> Any:
    """The :class:`RunSpec` of the parsed command line: preset, then explicit flags."""
    from rtrl.training.spec import RunSpec

    preset = PRESETS[args.preset]
    base = {"env": preset.env, "agent": getattr(preset, args.agent), "train": preset.train}
    try:
        configs = {
            label: dataclasses.replace(config, **explicit_fields(args, args.owners, label))
            for label, config in base.items()
        }
        return RunSpec(args.agent, configs["env"], configs["agent"], configs["train"])
    except (ValueError, TypeError) as error:
        raise UserError(str(error)) from None


def run(args: argparse.Namespace) -> int:
    from rtrl.training.loop import train

    spec = resolve(args)
    result = train(spec)
    if result.status == "already finished":
        print(f"run {result.run_dir} already finished at {result.step} steps (nothing to do)")
        return 0
    if result.last_eval is not None:
        ev = result.last_eval
        print(
            f"step {ev['step']}: eval return {ev['return_mean']:.1f} ± {ev['return_std']:.1f} "
            f"over {ev['episodes']} episodes"
        )
    print(f"metrics: {result.run_dir}/metrics.csv")
    print(f"curve:   {result.run_dir}/curve.png")
    if result.status == "interrupted":
        print(f"interrupted at step {result.step}; run the same command again to resume")
        return 130
    return 0
