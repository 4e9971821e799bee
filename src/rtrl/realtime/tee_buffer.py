"""A replay buffer that also queues every transition it is given, for a learner elsewhere.

:class:`TeeBuffer` is the acting side's buffer of record under ``--learner ray``
(:mod:`rtrl.realtime.ray_learner`): the loop writes it as any
:class:`~rtrl.buffers.ReplayBuffer`; each ``add`` also queues a copy of the transition,
which the link thread takes (:meth:`TeeBuffer.take_pending`) and sends on.
"""

from __future__ import annotations

import threading
from collections import deque
from collections.abc import Mapping
from typing import Any

import numpy as np

from rtrl.buffers import ReplayBuffer
from rtrl.realtime.ray_actor import BufferArgs, Row

#: Rows per exchange when a buffer's contents are sent to a new actor.
RESEND_ROWS = 4096


class TeeBuffer(ReplayBuffer):
    """A :class:`~rtrl.buffers.ReplayBuffer` that also queues a copy of every transition
    added (taken by :meth:`take_pending`, from any thread); :attr:`args` builds its like."""

    def __init__(self, observation_space: Any, action_space: Any, capacity: int, **kwargs: Any):
        super().__init__(observation_space, action_space, capacity, **kwargs)
        extras = dict(kwargs.get("extras") or {})
        self.args = BufferArgs(observation_space, action_space, capacity, extras)
        self.pending: deque[Row] = deque()
        self.stored = threading.Event()
        """Set by each ``add``: the link thread exchanges right after the loop stores a
        step, so that its work falls early in the step, away from the next boundary."""

    def add(
        self,
        obs: Any,
        action: Any,
        reward: float,
        next_obs: Any,
        terminated: bool,
        truncated: bool,
        extras: Mapping[str, Any] | None = None,
    ) -> None:
        super().add(obs, action, reward, next_obs, terminated, truncated, extras)
        self.pending.append(
            (
                _copy(obs),
                np.array(action, np.float32),
                float(reward),
                _copy(next_obs),
                bool(terminated),
                bool(truncated),
                {name: np.array(value) for name, value in (extras or {}).items()},
            )
        )
        self.stored.set()

    def take_pending(self, limit: int = RESEND_ROWS) -> list[Row]:
        """Up to ``limit`` queued transitions, oldest first (``popleft`` is atomic)."""
        rows: list[Row] = []
        while len(rows) < limit:
            try:
                rows.append(self.pending.popleft())
            except IndexError:
                break
        return rows

    def all_rows(self) -> list[Row]:
        """Every held transition as rows, oldest first; the queue is emptied (it holds no
        transition the rows lack). Call it from the writer, as ``contents``."""
        contents = self.contents()
        self.pending.clear()
        obs, next_obs, extras = contents["obs"], contents["next_obs"], contents["extras"]
        return [
            (
                _pick(obs, i),
                contents["action"][i],
                float(contents["reward"][i]),
                _pick(next_obs, i),
                bool(contents["terminated"][i]),
                bool(contents["truncated"][i]),
                {name: column[i] for name, column in extras.items()},
            )
            for i in range(len(contents["reward"]))
        ]


def _copy(obs: Any) -> Any:
    if isinstance(obs, Mapping):
        return {key: np.array(value) for key, value in obs.items()}
    return np.array(obs)


def _pick(obs: Any, i: int) -> Any:
    return {key: value[i] for key, value in obs.items()} if isinstance(obs, dict) else obs[i]
