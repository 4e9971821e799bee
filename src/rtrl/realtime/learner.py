"""Learning beside the real-time loop: weight snapshots and a learner that never blocks acting.

- :class:`SnapshotBoard`: the learner publishes a *copy* of the actor's parameters
  (:meth:`~rtrl.agents.common.OffPolicyAgent.numpy_policy`, a torch-free policy) with a
  version number; publishing is one reference assignment, atomic for readers. The actor
  never reads weights that an optimiser step is changing.
- :class:`SnapshotPolicy`: what the loop's actor calls. At the start of each computation
  (so between steps, never within one) it swaps in the newest snapshot and acts with it;
  :meth:`SnapshotPolicy.version` is the version it acts with (recorded per step).
- :class:`Learner`: samples the replay buffer (the loop is its single writer) and updates
  the agent, publishing a snapshot every ``publish_every`` updates. :meth:`Learner.run`
  does ``n`` updates in the caller's thread (deterministic, for tests and the virtual
  clock); :meth:`Learner.start` runs it at full speed in a thread of its own until
  :meth:`Learner.stop`, setting torch's thread count (process-wide) to one unless told
  otherwise. Nothing here takes a lock that
  the acting loop waits on.
"""

from __future__ import annotations

import threading
from typing import Any, NamedTuple

import numpy as np


class Snapshot(NamedTuple):
    """A published policy and its version (0: the weights before any update)."""

    version: int
    policy: Any
    """Anything with ``act(obs, deterministic) -> action`` (a ``NumpyPolicy``)."""


class SnapshotBoard:
    """The newest snapshot; readers take :attr:`latest`, the learner calls :meth:`publish`."""

    def __init__(self, policy: Any) -> None:
        self.latest = Snapshot(0, policy)

    def publish(self, policy: Any) -> int:
        """Make ``policy`` the newest snapshot; its version is one more than the last."""
        self.latest = Snapshot(self.latest.version + 1, policy)  # one atomic assignment
        return self.latest.version


class SnapshotPolicy:
    """The loop's policy: the newest snapshot, swapped in as each computation starts."""

    def __init__(self, board: SnapshotBoard, deterministic: bool = False) -> None:
        self.board, self.deterministic = board, deterministic
        self._current = board.latest

    def __call__(self, obs: Any) -> np.ndarray:
        self._current = self.board.latest
        return self._current.policy.act(obs, self.deterministic)

    def version(self) -> int:
        """The version the next computation will use (read before ``__call__``)."""
        return self.board.latest.version


class Learner:
    """Updates ``agent`` from ``buffer`` and publishes snapshots to ``board``.

    Args:
        agent: an rtrl agent (``update(batch)``, ``numpy_policy(seed=...)``).
        buffer: the replay buffer the loop writes (``size``, ``sample(batch_size)``).
        board: where snapshots go.
        batch_size: transitions per update.
        start_training: no update before the buffer holds this many transitions.
        publish_every: updates between two snapshots.
        seed: seed of each snapshot's own noise generator (stochastic actions).
    """

    def __init__(
        self,
        agent: Any,
        buffer: Any,
        board: SnapshotBoard,
        batch_size: int,
        start_training: int,
        publish_every: int = 1,
        seed: int = 0,
    ) -> None:
        if publish_every < 1:
            raise ValueError(f"publish_every must be >= 1, got {publish_every!r}")
        self.agent, self.buffer, self.board = agent, buffer, board
        self.batch_size, self.start_training = batch_size, start_training
        self.publish_every, self.seed = publish_every, seed
        self.updates = 0
        self.error: BaseException | None = None
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None

    def ready(self) -> bool:
        """The buffer holds enough transitions to train."""
        return len(self.buffer) >= max(self.start_training, 1)

    def run(self, n: int) -> int:
        """Up to ``n`` updates now (none before :meth:`ready`); returns how many were done."""
        done = 0
        while done < n and self.ready():
            self.agent.update(self.buffer.sample(self.batch_size))
            self.updates += 1
            done += 1
            if self.updates % self.publish_every == 0:
                policy = self.agent.numpy_policy(seed=self.seed + self.updates)
                self.board.publish(policy)
        return done

    def _loop(self, threads: int) -> None:
        import torch

        torch.set_num_threads(threads)
        try:
            while not self._stop.is_set():
                if not self.run(1):
                    self._stop.wait(0.001)  # not ready yet: poll without spinning
        except BaseException as error:  # seen by check()
            self.error = error

    def start(self, threads: int = 1) -> None:
        """Update at full speed in a thread of its own with ``threads`` torch threads."""
        if self._thread is not None:
            raise RuntimeError("the learner is already running")
        self._stop.clear()
        self._thread = threading.Thread(
            target=self._loop, args=(threads,), name="rtrl-learner", daemon=True
        )
        self._thread.start()

    def check(self) -> None:
        """Raise RuntimeError if the learner's thread failed."""
        if self.error is not None:
            raise RuntimeError(f"the learner failed: {self.error!r}") from self.error

    def stop(self) -> None:
        """Stop the thread after its current update."""
        self._stop.set()
        if self._thread is not None:
            self._thread.join()
            self._thread = None
        self.check()
