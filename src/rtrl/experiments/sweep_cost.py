"""What a sweep costs, estimated from measured training rates (``rtrl sweep --dry-run``).

A run's CPU-hours are its training steps at the measured one-thread rate of its env and
agent (:mod:`rtrl.experiments.sweep_cost_table`, written by ``benchmarks/sweep_cost.py``)
plus its evaluation steps at the measured acting rate, times the threads it is given
(more threads buy less than proportionally: the estimate is an upper bound for them).
Envs without a measured rate are counted as unknown, not guessed.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any, NamedTuple

from rtrl.experiments.sweep_cost_table import ACT_STEPS_PER_S, MACHINE, STEPS_PER_S

#: Episode length assumed for episode-count evaluations (the MuJoCo tasks' time limit).
EPISODE_STEPS = 1000


class Cost(NamedTuple):
    """Per-run CPU-hours (None: no measured rate), their total, and the machine measured."""

    hours: list[float | None]
    total_hours: float
    unknown: int
    machine: str


def evaluation_steps(train: Any) -> int:
    """Test steps of a run's evaluations: every ``eval_every`` steps and at the end."""
    evaluations = train.steps // train.eval_every + (train.steps % train.eval_every != 0)
    per_evaluation = getattr(train, "eval_steps", 0) or train.eval_episodes * EPISODE_STEPS
    return evaluations * per_evaluation


def run_hours(run: Any, threads: int) -> float | None:
    """CPU-hours of one run, or None when its env and agent have no measured rate."""
    key = (run.spec.env.id, run.spec.agent)
    if key not in STEPS_PER_S:
        return None
    train = run.spec.train
    seconds = train.steps / STEPS_PER_S[key]
    seconds += evaluation_steps(train) / ACT_STEPS_PER_S.get(run.spec.env.id, STEPS_PER_S[key])
    return seconds * threads / 3600


def estimate(runs: Sequence[Any], threads: int) -> Cost:
    """The cost of ``runs`` given ``threads`` each."""
    hours = [run_hours(run, threads) for run in runs]
    known = [h for h in hours if h is not None]
    return Cost(hours, sum(known), len(hours) - len(known), MACHINE)
