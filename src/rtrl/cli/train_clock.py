"""The clock flags of ``rtrl train``: where the learner runs, and the
:class:`~rtrl.realtime.live.LiveConfig` of a command line (or of the run it resumes)."""

from __future__ import annotations

import argparse
import dataclasses
import math
from typing import Any, Literal

from rtrl.cli.errors import UserError
from rtrl.cli.options import explicit_fields
from rtrl.cli.run import workers


def add_learner_flags(group: Any) -> None:
    """``--learner``, its Ray placement and ``--max-updates-per-step``."""
    group.add_argument(
        "--learner",
        choices=("thread", "process", "ray"),
        default=None,
        help="wall clock: where the learner runs, beside the loop in a process of its own "
        "(shared-memory buffer and snapshots), in a thread, or as an actor on a node of "
        "a Ray cluster [default: process; the virtual clock updates in the loop's thread]",
    )
    group.add_argument(
        "--ray-address",
        default=None,
        metavar="ADDR",
        help="--learner ray: the Ray cluster to join, e.g. 10.0.0.2:6379 "
        "[default: $RAY_ADDRESS, else the cluster ray start runs here, else a new local one]",
    )
    group.add_argument(
        "--learner-resources",
        type=_resources,
        default=None,
        metavar="RESOURCES",
        help="--learner ray: NAME=N[,NAME=N], the resources its actor asks for, which place "
        "it on a node that offers them, e.g. GPU=1 or gpu_box=1 [default: 1 CPU, anywhere]",
    )
    group.add_argument(
        "--max-updates-per-step",
        type=float,
        default=None,
        metavar="R",
        help="wall clock: at most R learner updates per loop step on average "
        "[default: none, the learner runs at full speed]",
    )


#: The flags of training against a clock (argparse names).
CLOCK_FLAGS = (
    "clock",
    "dt",
    "world",
    "late",
    "safe_action",
    "compute_ms",
    "max_updates_per_step",
    "learner",
    "ray_address",
    "learner_resources",
    "rt_priority",
    "inference_workers",
    "inference_processes",
)


def live_config(args: argparse.Namespace, spec: Any) -> Any:
    """The :class:`~rtrl.realtime.live.LiveConfig` of the command line, the one stored by a
    resumed live run, or None (the turn-based training loop)."""
    from rtrl.realtime.live import LiveConfig, read_live_config

    given = [name for name in CLOCK_FLAGS if getattr(args, name, None) is not None]
    if args.resume is not None:
        return resumed_live_config(args, given)
    if not given:
        if read_live_config(spec.run_dir) is not None:
            raise UserError(
                f"{str(spec.run_dir)!r} holds a run trained against a clock: give its --clock "
                f"flags again, or rtrl train --resume {spec.run_dir}"
            )
        return None
    if args.clock is None:
        raise UserError(f"--{given[0].replace('_', '-')} needs --clock wall or --clock virtual")
    if args.dt is None:
        raise UserError("--clock needs --dt S, the seconds per loop step")
    if args.clock == "wall" and "updates_per_step" in explicit_fields(args, args.owners, "train"):
        raise UserError(
            "--updates-per-step sets the updates after each step on the virtual clock; on the "
            "wall clock the learner runs at full speed or --max-updates-per-step R"
        )
    try:
        return LiveConfig(
            dt=args.dt,
            clock=args.clock,
            world=args.world,
            late=args.late or "repeat",
            safe_action=None if args.safe_action is None else tuple(args.safe_action),
            compute_ms=args.compute_ms or 0.0,
            max_updates_per_step=args.max_updates_per_step,
            learner=args.learner,
            ray_address=args.ray_address,
            learner_resources=args.learner_resources or (),
            rt_priority=_priority(args.rt_priority),
            inference_workers=workers(args.inference_workers),
            inference_processes=bool(args.inference_processes),
        )
    except ValueError as error:
        raise UserError(str(error)) from None


#: Clock flags that say where and how a live run executes, not what it learns: a resume
#: may change them.
PLACEMENT_FLAGS = (
    "learner", "ray_address", "learner_resources", "rt_priority", "inference_processes"
)  # fmt: skip


def resumed_live_config(args: argparse.Namespace, given: list[str]) -> Any:
    """The clock settings of the run in ``--resume RUN_DIR``, with the placement flags
    (``--learner`` and its Ray placement, ``--rt-priority``, ``--inference-processes``)
    applied over them; any other clock flag is refused. A new ``--learner`` drops the
    stored Ray placement unless ``--ray-address`` / ``--learner-resources`` are given."""
    from rtrl.realtime.live import read_live_config

    flag = next((f"--{n.replace('_', '-')}" for n in given if n not in PLACEMENT_FLAGS), None)
    if flag is not None:
        raise UserError(
            f"--resume continues {str(args.resume)!r} with its own clock settings "
            f"(realtime.json): drop {flag}"
        )
    stored = read_live_config(args.resume)
    if stored is None or not given:
        if given:
            raise UserError(
                f"--{given[0].replace('_', '-')} applies to training against a clock, and "
                f"{str(args.resume)!r} holds a turn-based run"
            )
        return stored
    changes: dict[str, Any] = {}
    if args.learner is not None:
        changes["learner"] = args.learner
        changes.setdefault("ray_address", None)  # a stored placement goes with its learner
        changes.setdefault("learner_resources", ())
    if args.ray_address is not None:
        changes["ray_address"] = args.ray_address
    if args.learner_resources is not None:
        changes["learner_resources"] = args.learner_resources
    if args.rt_priority is not None:
        changes["rt_priority"] = _priority(args.rt_priority)
    if args.inference_processes is not None:
        changes["inference_processes"] = args.inference_processes
    try:
        return dataclasses.replace(stored, **changes)
    except ValueError as error:
        raise UserError(str(error)) from None


def _priority(flag: str | None) -> int | Literal["auto", "off"]:
    """``--rt-priority`` as LiveConfig takes it (:func:`rtrl.realtime.priority.parse`)."""
    from rtrl.realtime.priority import parse

    try:
        return parse(flag)
    except ValueError as error:
        raise UserError(str(error)) from None


def _resources(text: str) -> tuple[tuple[str, float], ...]:
    """``NAME=N[,NAME=N]`` as ``((NAME, N), ...)`` (argparse's type: one line if bad)."""
    pairs = []
    for part in text.split(","):
        name, sep, amount = part.strip().partition("=")
        try:
            value = float(amount)
        except ValueError:
            value = math.nan
        if not (sep and name.strip() and math.isfinite(value) and value > 0):
            raise argparse.ArgumentTypeError(f"expected NAME=N with N > 0, got {part!r}")
        pairs.append((name.strip(), value))
    return tuple(pairs)
