"""The learner's side of :class:`~rtrl.realtime.ray_learner.RayLearner`: a Ray actor.

:class:`LearnerActor` runs on the learner's node (placed by resources, e.g. a GPU
workstation). It owns a copy of the agent and a replay buffer of its own, which the acting
side fills through :meth:`LearnerActor.exchange`; a thread of its own updates the agent at
full speed (within the budget the acting side sends) and keeps the newest snapshot's
layers as copies. Its methods run in the actor's one method thread, the updates in the
other; a lock held for one update (and its snapshot) makes :meth:`LearnerActor.state` a
state between two updates. Nothing here imports Ray: the acting side wraps the class with
``ray.remote`` (so tests may call it in-process, too).
"""

from __future__ import annotations

import math
import pickle
import threading
import time
import traceback
from typing import Any, NamedTuple

import numpy as np

from rtrl.buffers import ReplayBuffer
from rtrl.buffers.windows import sample_batch

#: Seconds the idle update thread waits before it looks at the buffer again.
IDLE_S = 0.001
#: Seconds :meth:`LearnerActor.stop` waits for the update under way.
STOP_TIMEOUT_S = 60.0

#: One transition as ``ReplayBuffer.add`` takes it: ``(obs, action, reward, next_obs,
#: terminated, truncated, extras)``.
Row = tuple[Any, Any, float, Any, bool, bool, dict[str, Any]]


class BufferArgs(NamedTuple):
    """How to build a replay buffer like the acting side's (its seed is the learner's)."""

    observation_space: Any
    action_space: Any
    capacity: int
    extras: dict[str, Any]


class Settings(NamedTuple):
    """How the actor learns (as :class:`~rtrl.realtime.learner.Learner`'s arguments)."""

    batch_size: int
    start_training: int
    publish_every: int
    seed: int
    """Of the actor's sampling generator."""
    threads: int
    """Torch threads of the updates."""


class Reply(NamedTuple):
    """What one :meth:`LearnerActor.exchange` returns."""

    updates: int
    version: int
    """Of the newest snapshot (the starting version before the first)."""
    layers: list[np.ndarray] | None
    """The newest snapshot's arrays (weight, bias, ...), or None if not newer than asked."""
    snapshot_age_s: float
    """Seconds since the newest snapshot was made, on the actor's clock (a duration: the
    two machines' clocks need not agree)."""
    sums: dict[str, float]
    metric_count: int
    error: str | None
    """The update thread's traceback, once it failed."""


class LearnerActor:
    """Updates ``agent`` from the rows it is sent; see the module's docstring.

    Args:
        agent: the agent, as of the acting side's last sync (its ``state_dict`` included).
        buffer: the buffer's spaces, capacity and extra columns.
        settings: batch size, start of training, snapshot period, seed, threads.
        version: the snapshot version to continue from.
        updates: the updates done before (a restarted learner continues the count).
        allowed: the updates allowed in all until the first exchange says otherwise.
    """

    def __init__(
        self,
        agent: Any,
        buffer: BufferArgs,
        settings: Settings,
        version: int,
        updates: int,
        allowed: float = math.inf,
    ) -> None:
        import torch

        torch.set_num_threads(settings.threads)
        self.agent, self.settings = agent, settings
        self.buffer = ReplayBuffer(
            buffer.observation_space,
            buffer.action_space,
            buffer.capacity,
            device=getattr(agent, "device", "cpu"),
            seed=settings.seed,
            extras=buffer.extras,
        )
        self.version, self.updates, self.allowed = version, updates, allowed
        self._latest: tuple[int, list[np.ndarray], float] | None = None
        self._lock = threading.Lock()  # one update and its snapshot; state() between two
        self._metrics_lock = threading.Lock()
        self._sums: dict[str, float] = {}
        self._count = 0
        self._error: str | None = None
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._loop, name="rtrl-ray-learner", daemon=True)
        self._thread.start()

    def exchange(self, rows: list[Row], allowed: float, known: int) -> Reply:
        """Store ``rows`` (oldest first), take the budget ``allowed`` (updates in all), and
        return the counts, the metric sums since the last call and the newest snapshot's
        layers if its version is above ``known``."""
        for row in rows:
            obs, action, reward, next_obs, terminated, truncated, extras = row
            self.buffer.add(obs, action, reward, next_obs, terminated, truncated, extras=extras)
        self.allowed = allowed
        updates = self.updates  # first: the sums below hold at least these updates' metrics
        latest = self._latest
        with self._metrics_lock:
            sums, count = self._sums, self._count
            self._sums, self._count = {}, 0
        version, layers, age = self.version, None, 0.0
        if latest is not None:  # the snapshot's own version, whatever came since
            version, age = latest[0], time.monotonic() - latest[2]
            if latest[0] > known:
                layers = latest[1]
        return Reply(updates, version, layers, age, sums, count, self._error)

    def state(self) -> bytes:
        """The pickled ``(agent.state_dict(), updates, version)``, taken between two updates."""
        with self._lock:
            return pickle.dumps((self.agent.state_dict(), self.updates, self.version))

    def held(self) -> int:
        """Transitions in the actor's buffer."""
        return len(self.buffer)

    def stop(self, timeout: float = STOP_TIMEOUT_S) -> bytes:
        """Stop updating after the update under way; the state as :meth:`state`."""
        self._stop.set()
        self._thread.join(timeout)
        if self._thread.is_alive():
            raise RuntimeError(f"the learner is still in an update after {timeout:g} s")
        return self.state()

    def _loop(self) -> None:
        try:
            while not self._stop.is_set():
                ready = len(self.buffer) >= max(self.settings.start_training, 1)
                if not (ready and self.updates < self.allowed):
                    self._stop.wait(IDLE_S)
                    continue
                self._update()
        except BaseException:  # reported by the next exchange
            self._error = traceback.format_exc()

    def _update(self) -> None:
        with self._lock:
            batch = sample_batch(self.agent, self.buffer, self.settings.batch_size)
            metrics = {key: float(value) for key, value in self.agent.update(batch).items()}
            if (self.updates + 1) % self.settings.publish_every == 0:
                layers = self.agent.numpy_policy().layers  # views of the live parameters
                arrays = [np.array(array, copy=True) for layer in layers for array in layer]
                self._latest = (self.version + 1, arrays, time.monotonic())
                self.version += 1
            with self._metrics_lock:
                for key, value in metrics.items():
                    self._sums[key] = self._sums.get(key, 0.0) + value
                self._count += 1
            self.updates += 1  # last: a reply's count comes with its metrics and snapshot
