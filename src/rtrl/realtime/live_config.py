"""What a run trained against a clock is configured with, keeps and returns.

:class:`LiveConfig` (the ``rtrl train --clock`` flags, stored as ``realtime.json`` beside
``config.json``), :class:`LiveState` (the counters a checkpoint keeps), :class:`LiveResult`
(how a call ended), the errors, and the columns a live run adds to ``metrics.csv`` and to
its replay buffer.
"""

from __future__ import annotations

import dataclasses
import json
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal

import numpy as np
from gymnasium import spaces

from rtrl.realtime.loop import LateRule
from rtrl.realtime.staggered import Workers, check_workers
from rtrl.training.run_dir import RunDirError
from rtrl.training.spec import SpecError

#: The clock settings of a run trained against a clock, beside config.json.
LIVE_FILE = "realtime.json"
#: Columns of metrics.csv that only live runs fill (train rows).
LIVE_KEYS = (
    "live/late_steps",
    "live/off_tick_steps",
    "live/updates",
    "live/updates_per_s",
    "live/version",
    "live/time_snapshot_behind",
    "live/time_snapshot_age_s",
    "live/time_snapshot_age_max_s",
)
#: The replay buffer's columns beyond a transition: RTAC's late rows (``chosen``) and the
#: world's steps each transition spans (``ticks``: the losses weigh only 1).
LIVE_EXTRAS: dict[str, tuple[tuple[int, ...], Any]] = {
    "chosen": ((), bool),
    "ticks": ((), np.int32),
}
#: With staggered workers: the applied decision's age in steps (1: from ``x_t`` itself; 0: a
#: late rule chose the action), and for a flat observation the one the decision was
#: computed from (``x_t`` itself for age 0 and 1), from which RTAC's policy loss learns.
STAGGERED_EXTRAS: dict[str, tuple[tuple[int, ...], Any]] = {"age": ((), np.int16)}


class LiveFailed(RuntimeError):
    """The world, the policy or the learner failed; the data so far is kept (one line)."""


class LiveDiverged(LiveFailed):
    """A non-finite loss: no checkpoint is written, the last good one is kept."""


class LiveStopped(KeyboardInterrupt):
    """Ctrl-C or SIGTERM stopped the run; the message says where it resumes."""


@dataclass(frozen=True)
class LiveConfig:
    """How a live run keeps time (the ``rtrl train --clock`` flags)."""

    dt: float
    """Seconds per loop step (> 0)."""
    clock: Literal["wall", "virtual"] = "wall"
    world: Literal["moving", "stepped"] | None = None
    """Default: ``moving`` on the wall clock, ``stepped`` on the virtual one."""
    late: LateRule = "repeat"
    safe_action: tuple[float, ...] | None = None
    compute_ms: float = 0.0
    """Modelled compute time per action (virtual clock only)."""
    max_updates_per_step: float | None = None
    """Wall clock: at most this many updates per loop step on average, i.e. after ``n`` loop
    steps at most ``ceil(R * (n - start_training + 1))`` updates (None: full speed)."""
    learner: Literal["thread", "process", "ray"] | None = None
    """Where the wall clock's learner runs: process (the default: beside the loop, not
    sharing its interpreter), thread, or ray (an actor on a node of a Ray cluster,
    :mod:`rtrl.realtime.ray_learner`). The virtual clock's updates run in the loop's
    thread. Not part of the run's identity: a resume may change it."""
    ray_address: str | None = None
    """``--learner ray``: the cluster's address (None: ``RAY_ADDRESS``, else the cluster
    ``ray start`` runs on this machine, else a new local instance). Not part of the run's
    identity."""
    learner_resources: tuple[tuple[str, float], ...] = ()
    """``--learner ray``: the resources the learner's actor asks for, e.g.
    ``(("GPU", 1.0),)`` (none: one CPU anywhere). Not part of the run's identity."""
    rt_priority: int | Literal["auto", "off"] = "auto"
    """Wall clock: the loop's thread under ``SCHED_FIFO`` at this priority while an episode
    runs (:mod:`rtrl.realtime.priority`); ``auto``: 10 where allowed, else the normal
    priority with a note. Not part of the run's identity."""
    inference_workers: Workers | None = None
    """Staggered workers for a policy slower than a step (:mod:`rtrl.realtime.staggered`):
    ``N`` or ``"auto"``; None: one actor, whose decision from ``x_k`` lands at boundary
    ``k + 1`` or not at all."""
    inference_processes: bool = False
    """Wall clock with workers: each worker computes in a process of its own, reading the
    process learner's snapshots (:mod:`rtrl.realtime.worker_processes`). Not part of the
    run's identity."""

    def __post_init__(self) -> None:
        """One ``ValueError`` per bad field, naming the flag."""
        if not (isinstance(self.dt, int | float) and math.isfinite(self.dt) and self.dt > 0):
            raise ValueError(f"--dt must be a number of seconds > 0, got {self.dt!r}")
        if self.clock not in ("wall", "virtual"):
            raise ValueError(f"--clock must be wall or virtual, got {self.clock!r}")
        if self.world not in (None, "moving", "stepped"):
            raise ValueError(f"--world must be moving or stepped, got {self.world!r}")
        if self.late == "wait" and self.world_name == "moving":
            raise ValueError("--late wait needs --world stepped: a moving world does not wait")
        if self.late == "safe" and self.safe_action is None:
            raise ValueError("--late safe needs --safe-action")
        if not (math.isfinite(self.compute_ms) and self.compute_ms >= 0):
            raise ValueError(f"--compute-ms must be >= 0, got {self.compute_ms}")
        if self.compute_ms and self.clock == "wall":
            raise ValueError("--compute-ms models compute time on --clock virtual only")
        self._check_workers()
        self._check_learner()
        self._check_pacing()

    def _check_workers(self) -> None:
        if self.inference_workers is not None:
            try:
                check_workers(self.inference_workers)
            except ValueError:
                raise ValueError(
                    f"--inference-workers must be 1-64 or auto, got {self.inference_workers!r}"
                ) from None
            if self.late == "wait":
                raise ValueError(
                    "--late wait waits for the decision from the step's own observation; "
                    "--inference-workers apply the newest finished one: use repeat or safe"
                )
        if self.inference_processes and (
            self.inference_workers is None
            or self.clock != "wall"
            or self.learner in ("thread", "ray")
        ):
            raise ValueError(
                "--inference-processes needs --inference-workers on the wall clock, with the "
                "process learner (whose shared snapshots the workers read)"
            )

    def _check_pacing(self) -> None:
        priority = self.rt_priority
        if priority not in ("auto", "off") and not (
            isinstance(priority, int) and not isinstance(priority, bool) and 1 <= priority <= 99
        ):
            raise ValueError(f"--rt-priority must be auto, off or 1-99, got {priority!r}")
        if isinstance(priority, int) and self.clock == "virtual":
            raise ValueError("--rt-priority P needs --clock wall: virtual time never waits")
        cap = self.max_updates_per_step
        if cap is not None:
            if self.clock == "virtual":
                raise ValueError(
                    "--max-updates-per-step paces the learner on the wall clock; on the "
                    "virtual clock --updates-per-step updates follow each step"
                )
            if not (math.isfinite(cap) and cap > 0):
                raise ValueError(f"--max-updates-per-step must be > 0, got {cap}")

    def _check_learner(self) -> None:
        if self.learner not in (None, "thread", "process", "ray"):
            raise ValueError(f"--learner must be thread, process or ray, got {self.learner!r}")
        if self.learner in ("process", "ray") and self.clock == "virtual":
            raise ValueError(
                f"--learner {self.learner} needs --clock wall: on the virtual clock the "
                "updates run in the loop's thread, after each step (deterministic)"
            )
        if self.learner != "ray" and (self.ray_address is not None or self.learner_resources):
            raise ValueError("--ray-address and --learner-resources place --learner ray")
        for name, amount in self.learner_resources:
            if not (isinstance(name, str) and name and math.isfinite(amount) and amount > 0):
                raise ValueError(
                    f"--learner-resources takes NAME=AMOUNT with AMOUNT > 0, got {name}={amount}"
                )

    @property
    def learner_kind(self) -> Literal["thread", "process", "ray"]:
        """The learner, its default filled in."""
        return self.learner or ("process" if self.clock == "wall" else "thread")

    @property
    def world_name(self) -> Literal["moving", "stepped"]:
        """The world, its default filled in."""
        return self.world or ("moving" if self.clock == "wall" else "stepped")

    def to_dict(self) -> dict[str, Any]:
        data = dataclasses.asdict(self)
        data["world"] = self.world_name
        data["learner"] = self.learner_kind
        if self.safe_action is not None:
            data["safe_action"] = list(self.safe_action)
        data["learner_resources"] = [list(pair) for pair in self.learner_resources]
        return data

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> LiveConfig:
        data = dict(data)
        if data.get("safe_action") is not None:
            data["safe_action"] = tuple(float(a) for a in data["safe_action"])
        data["learner_resources"] = tuple(
            (str(name), float(amount)) for name, amount in data.get("learner_resources", ())
        )
        return cls(**data)


def buffer_extras(
    live: LiveConfig, observation_space: Any
) -> dict[str, tuple[tuple[int, ...], Any]]:
    """The replay buffer's columns beyond a transition for a run of these clock settings
    and observations (``decision_obs`` for a flat ``Box`` only: a dict of images would
    double the buffer)."""
    if live.inference_workers is None:
        return LIVE_EXTRAS
    extras = {**LIVE_EXTRAS, **STAGGERED_EXTRAS}
    if isinstance(observation_space, spaces.Box) and len(observation_space.shape) == 1:
        extras["decision_obs"] = (observation_space.shape, np.float32)
    return extras


def check_live_spec(spec: Any) -> None:
    """Refuse a run spec that cannot train against a clock (one line, naming the flag).

    Raises:
        SpecError: the turn-based env, dcac without delays, or ``--update-every``.
    """
    if not spec.env.real_time:
        raise SpecError(
            "training against a clock is real time by nature: the loop gives the agent "
            "x = (s, a); drop --no-real-time (the turn-based env E has no clock)"
        )
    if spec.agent == "dcac" and not spec.env.random_delays:
        raise SpecError(
            "dcac on a clock reads the measured delays of the random-delay observation: "
            "add --observation-delay and/or --action-transfer (a network link's delays, "
            "in steps; late steps add to them)"
        )
    if spec.train.update_every != 1:
        raise SpecError(
            "--update-every paces the turn-based loop; against a clock the learner runs at "
            "full speed or --max-updates-per-step R"
        )


def read_live_config(folder: Path) -> LiveConfig | None:
    """The clock settings stored in run folder ``folder`` (None: not a live run)."""
    path = Path(folder) / LIVE_FILE
    if not path.exists():
        return None
    try:
        return LiveConfig.from_dict(json.loads(path.read_text()))
    except (ValueError, TypeError) as error:
        raise RunDirError(f"{str(path)!r} does not hold clock settings: {error}") from None


@dataclass(frozen=True)
class LiveResult:
    """How a call to :func:`train_live` ended."""

    run_dir: str
    step: int
    status: str  # "finished" or "already finished"
    last_eval: dict[str, Any] | None
    timing: dict[str, Any] | None
    """The telemetry summary of this call's loop steps (None when nothing ran)."""
    timing_folder: str | None
    updates: int = 0
    updates_per_s: float = 0.0
    updates_per_step: float = 0.0


@dataclass
class LiveState:
    """The counters a live checkpoint keeps (``state.pt``'s ``loop``)."""

    step: int = 0
    episode: int = 0
    evaluation: int = 0
    last_checkpoint: int = 0
    last_eval: int = 0
    elapsed: float = 0.0
    updates: int = 0
    version: int = 0

    def to_dict(self) -> dict[str, Any]:
        return {**dataclasses.asdict(self), "live": True}

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> LiveState:
        names = {f.name for f in dataclasses.fields(cls)}
        return cls(**{k: v for k, v in data.items() if k in names})
