"""Learning beside the real-time loop: weight snapshots and a learner that never blocks acting.

- :class:`SnapshotBoard`: the learner publishes a *copy* of the acting policy with a version
  (:func:`~rtrl.realtime.snapshots.snapshot_policy`; one reference assignment, atomic for
  readers): the actor never reads weights that an optimiser step is changing.
- :class:`SnapshotPolicy`: what the loop's actor calls. At the start of each computation
  (so between steps, never within one) it swaps in the newest snapshot and acts with it;
  :meth:`SnapshotPolicy.version` is the version it acts with (recorded per step).
- :class:`Learner`: samples the replay buffer (the loop is its single writer) and updates
  the agent, publishing a snapshot every ``publish_every`` updates. :meth:`Learner.run`
  does ``n`` updates in the caller's thread (deterministic, for tests and the virtual
  clock); :meth:`Learner.start` runs it at full speed in a thread of its own until
  :meth:`Learner.stop`, setting torch's thread count (process-wide) to one unless told
  otherwise. Nothing here takes a lock that the acting loop waits on. ``budget`` caps the
  pace (``--max-updates-per-step``); each metric is summed until
  :meth:`Learner.take_metrics` takes the sums (for the log rows).
- The board in shared memory, for a learner in another process, is
  :class:`~rtrl.realtime.shared_board.SharedSnapshotBoard`.
"""

from __future__ import annotations

import math
import threading
from collections.abc import Callable
from typing import Any, NamedTuple, Protocol

import numpy as np

from rtrl.buffers.windows import sample_batch
from rtrl.realtime.snapshots import snapshot_policy

#: Seconds :meth:`Learner.stop` waits for the update under way (a conv update on a CPU
#: takes seconds; the process learner's ``stop`` has the same default).
STOP_TIMEOUT_S = 60.0


class LearnerStuck(RuntimeError):
    """The learner did not stop in time: its agent's state may be mid-update."""


class Snapshot(NamedTuple):
    """A published policy and its version (0: the weights before any update)."""

    version: int
    policy: Any
    """Anything with ``act(obs, deterministic) -> action`` (a ``NumpyPolicy``)."""


class SnapshotBoard:
    """The newest snapshot; readers take :attr:`latest`, the learner calls :meth:`publish`."""

    def __init__(self, policy: Any, version: int = 0) -> None:
        self.latest = Snapshot(version, policy)

    def publish(self, policy: Any) -> int:
        """Make ``policy`` the newest snapshot; its version is one more than the last."""
        self.latest = Snapshot(self.latest.version + 1, policy)  # one atomic assignment
        return self.latest.version


class Board(Protocol):
    """What a policy reads: :class:`SnapshotBoard`, or the shared one of
    :mod:`rtrl.realtime.shared_board` (its original or a reading copy in another process)."""

    @property
    def latest(self) -> Snapshot: ...


class SnapshotPolicy:
    """The loop's policy: the newest snapshot, swapped in as each computation starts."""

    def __init__(self, board: Board, deterministic: bool = False) -> None:
        self.board, self.deterministic = board, deterministic
        self._current = board.latest
        self._next: Snapshot | None = None

    def take(self) -> Snapshot:
        """The snapshot the next computation uses: the one :meth:`version` reported, if it
        was called since the last computation, else the newest."""
        snapshot, self._next = self._next or self.board.latest, None
        return snapshot

    def __call__(self, obs: Any) -> np.ndarray:
        self._current = self.take()
        return self._current.policy.act(obs, self.deterministic)

    def version(self) -> int:
        """The version the next computation will use (read before ``__call__``, which then
        acts with that very snapshot even if a newer one is published in between)."""
        self._next = self.board.latest
        return self._next.version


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
        budget: the most updates allowed so far (called before each update; None: no cap).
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
        budget: Callable[[], float] | None = None,
    ) -> None:
        if publish_every < 1:
            raise ValueError(f"publish_every must be >= 1, got {publish_every!r}")
        self.agent, self.buffer, self.board = agent, buffer, board
        self.batch_size, self.start_training = batch_size, start_training
        self.publish_every, self.seed, self.budget = publish_every, seed, budget
        self.updates = 0
        self._sums: dict[str, float] = {}
        self._count = 0
        self._metrics_lock = threading.Lock()  # held for a few additions, never by the loop
        self.error: BaseException | None = None
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None

    def ready(self) -> bool:
        """The buffer holds enough transitions to train, and the budget allows an update."""
        if len(self.buffer) < max(self.start_training, 1):
            return False
        return self.budget is None or self.updates < self.budget()

    def run(self, n: int) -> int:
        """Up to ``n`` updates now (none unless :meth:`ready`); returns how many were done."""
        done = 0
        while done < n and self.ready():
            metrics = self.agent.update(sample_batch(self.agent, self.buffer, self.batch_size))
            values = {key: float(value) for key, value in metrics.items()}  # syncs here
            with self._metrics_lock:
                for key, value in values.items():
                    self._sums[key] = self._sums.get(key, 0.0) + value
                self._count += 1
            self.updates += 1
            done += 1
            if self.updates % self.publish_every == 0:
                # seeded by the version it gets, which a resume continues (not updates)
                policy = snapshot_policy(self.agent, self.seed + self.board.latest.version + 1)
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

    def take_metrics(self) -> tuple[dict[str, float], int]:
        """The sums of each metric over the updates since the last call, and their count."""
        with self._metrics_lock:
            sums, count = self._sums, self._count
            self._sums, self._count = {}, 0
        return sums, count

    def finite(self) -> bool:
        """Every metric since the last :meth:`take_metrics` is finite (sums propagate NaN
        and inf); the sums are kept."""
        with self._metrics_lock:
            return all(math.isfinite(v) for v in self._sums.values())

    @property
    def running(self) -> bool:
        """The learner's thread is running (between :meth:`start` and :meth:`stop`)."""
        return self._thread is not None

    def check(self) -> None:
        """Raise RuntimeError if the learner's thread failed."""
        if self.error is not None:
            raise RuntimeError(f"the learner failed: {self.error!r}") from self.error

    def stop(self, timeout: float = STOP_TIMEOUT_S) -> None:
        """Stop the thread after its current update, waiting at most ``timeout`` seconds.

        Raises:
            LearnerStuck: the update outlasted ``timeout`` (a thread cannot be killed: it
                goes on, and the agent may be mid-update; calling again waits again).
            RuntimeError: the learner's thread failed.
        """
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout)
            if self._thread.is_alive():
                raise LearnerStuck(
                    f"the learner thread is still in an update after {timeout:g} s; the agent "
                    "may be mid-update, so its state was not saved"
                )
            self._thread = None
        self.check()
