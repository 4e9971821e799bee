"""Acting and learning at once: the loop's transitions feed the replay buffer and a learner.

:func:`act_and_learn` runs episodes of a :class:`~rtrl.realtime.loop.RealTimeLoop` until
``steps`` loop steps, writes every transition into the buffer (the loop's thread is its
only writer) with its ``chosen`` flag (RTAC's late rows, docs/realtime.md), records the
timing, and lets the learner update. A step with a non-finite observation or reward is
never stored (:class:`NonFiniteStep` stops the acting); each stored step records its
``ticks``, the world's steps it spans (0 or 2+ after an overrun: the losses leave them out):

- ``updates_per_step = k > 0``: ``k`` updates in the caller's thread after each step:
  deterministic, for the virtual clock (tests, simulation; the control loop waits for them,
  which only a virtual clock can afford);
- ``updates_per_step = 0``: the learner runs in its own thread at full speed
  (:meth:`~rtrl.realtime.learner.Learner.start`) and the loop never waits for it: the wall
  clock's mode. Its failure stops the acting (checked after every step).

It is the core of training while acting; the run folder, checkpoints and evaluation around
it belong to the command that uses it.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

from rtrl.realtime.learner import Learner
from rtrl.realtime.loop import RealTimeLoop, Step
from rtrl.realtime.telemetry import Telemetry
from rtrl.training.finite import data_problem


@dataclass
class ActingStats:
    """What :func:`act_and_learn` did."""

    steps: int = 0
    late: int = 0
    updates: int = 0
    returns: list[float] = field(default_factory=list)
    """Returns of the episodes that ended."""
    wall_s: float = 0.0

    @property
    def updates_per_step(self) -> float:
        """Learner updates per env step."""
        return self.updates / self.steps if self.steps else 0.0


class NonFiniteStep(RuntimeError):
    """The world returned a non-finite observation or reward: the step was not stored."""


def store(buffer: Any, step: Step) -> None:
    """Write ``step``'s transition with its ``chosen`` flag (the applied action, as SAC
    needs) and its ``ticks`` (the world's steps it spans: the losses weigh only 1) when the
    buffer has those columns.

    Raises:
        NonFiniteStep: a non-finite observation or reward (nothing is written).
    """
    problem = data_problem(step.next_obs, step.reward)
    if problem is not None:
        raise NonFiniteStep(problem)
    columns = buffer.layout.extras
    extras = {"chosen": step.chosen, "ticks": step.timing.ticks, "age": step.timing.action_age}
    if "decision_obs" in columns:  # staggered workers: what the applied decision saw
        extras["decision_obs"] = step.obs if step.decision_obs is None else step.decision_obs
    buffer.add(
        step.obs,
        step.action,
        step.reward,
        step.next_obs,
        step.terminated,
        step.truncated,
        extras={name: value for name, value in extras.items() if name in columns},
    )


def act_and_learn(
    loop: RealTimeLoop,
    learner: Learner | None,
    buffer: Any,
    steps: int | None,
    telemetry: Telemetry,
    *,
    updates_per_step: int = 0,
    threads: int = 1,
    seed_of: Callable[[int], int] = lambda episode: episode,
    on_step: Callable[[Step], None] | None = None,
    on_episode: Callable[[int, float, int], None] | None = None,
    first_episode: int = 0,
    should_stop: Callable[[], bool] = lambda: False,
    episodes: int | None = None,
) -> ActingStats:
    """Act for ``steps`` loop steps (whole episodes: the last one ends at ``steps``), storing
    and learning; episodes are numbered from ``first_episode``, episode ``i`` is reset with
    ``seed_of(i)``. ``on_step(step)`` is called after each step is stored, and
    ``on_episode(i, return, length)`` after each episode that ended by itself (the world
    waits for the next reset then: checkpoints and evaluations go there). ``should_stop()``
    is asked after each step and each episode end: True ends the acting there (a stop
    request: the loop sends its safe action as the episode is cut).

    The one loop of both commands: ``rtrl train --clock`` (a learner and a buffer) and
    ``rtrl run`` (:func:`~rtrl.realtime.session.run_episodes`: ``learner`` and ``buffer``
    None, ``steps`` None, ``episodes`` whole episodes).

    Raises:
        ValueError: neither ``steps`` nor ``episodes``, one of them < 1, or
            ``updates_per_step`` < 0.
        RuntimeError: the learner's thread failed (after the safe action is sent).
    """
    counts = [n for n in (steps, episodes) if n is not None]
    if not counts or min(counts) < 1:
        raise ValueError(f"need steps >= 1 or episodes >= 1, got {steps}, {episodes}")
    if updates_per_step < 0:
        raise ValueError(f"need updates_per_step >= 0, got {updates_per_step}")
    stats = ActingStats()
    updates_before = learner.updates if learner is not None else 0
    started = time.perf_counter()
    if learner is not None and updates_per_step == 0:
        learner.start(threads)
    limit = math.inf if steps is None else steps
    try:
        episode = first_episode
        while stats.steps < limit and (episodes is None or episode - first_episode < episodes):
            total, length = 0.0, 0
            for step in loop.episode(seed_of(episode)):
                if buffer is not None:
                    store(buffer, step)
                telemetry.record(step)
                total, length = total + step.reward, length + 1
                stats.steps += 1
                stats.late += not step.on_time
                if learner is not None:
                    if updates_per_step:
                        learner.run(updates_per_step)
                    else:
                        learner.check()
                if on_step is not None:
                    on_step(step)
                if stats.steps >= limit or should_stop():
                    break
            else:
                stats.returns.append(total)
                telemetry.end_episode()
                if on_episode is not None:
                    on_episode(episode, total, length)
            episode += 1
            if should_stop():  # a stop requested at an episode's end
                break
    finally:
        if learner is not None:
            if updates_per_step == 0:
                learner.stop()
            stats.updates = learner.updates - updates_before
        stats.wall_s = time.perf_counter() - started
    return stats
