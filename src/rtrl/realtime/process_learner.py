"""A learner in a process of its own: agent updates beside the real-time loop, without its GIL.

:class:`ProcessLearner` has :class:`~rtrl.realtime.learner.Learner`'s interface and runs
the updates in a child process started with "spawn" (:mod:`rtrl.realtime.learner_child`;
design: docs/realtime.md, "A learner in its own process"). The child samples a
:class:`~rtrl.buffers.SharedReplayBuffer` that the acting process alone writes; it writes a
snapshot (``agent.numpy_policy()``'s layers) into a
:class:`~rtrl.realtime.shared_board.SharedSnapshotBoard`'s block under a seqlock every
``publish_every`` updates; it waits while it has done as many updates as a shared count
allows (``budget()``, evaluated here at each :meth:`~ProcessLearner.check`, or
:meth:`~ProcessLearner.allow`); it sends its metric sums and its failure's traceback
through a pipe, and the agent's whole state when asked (:meth:`~ProcessLearner.sync_agent`,
checkpoints) or stopped. ``stop`` joins with a timeout, then terminates, then kills; the
child ends with its parent, unlinking the shared blocks.

:func:`~rtrl.realtime.learners.make_learner` builds each kind with its buffer and board.
"""

from __future__ import annotations

import math
import multiprocessing as mp
import os
import pickle
import threading
import time
from collections.abc import Callable
from multiprocessing.connection import Connection
from typing import Any, NamedTuple

from rtrl.buffers import SharedReplayBuffer
from rtrl.envs.seeding import derive_seed
from rtrl.realtime.learner import STOP_TIMEOUT_S
from rtrl.realtime.learner_child import Job, serve, thread_variables
from rtrl.realtime.shared_board import SharedSnapshotBoard

#: Seconds between ``terminate`` and ``kill`` of a child that did not stop in time.
KILL_AFTER_S = 2.0


class SyncPoint(NamedTuple):
    """Where the child was when it sent the agent's state: its updates and snapshot version."""

    updates: int
    version: int


class RemoteTraceback(Exception):
    """The child's traceback, as text: the cause of :meth:`ProcessLearner.check`'s error."""

    def __str__(self) -> str:
        return str(self.args[0])


class ProcessLearner:
    """Updates ``agent`` in a child process from ``buffer``, publishing to ``board``.

    Constructed like :class:`~rtrl.realtime.learner.Learner`; ``agent`` is then this
    process's copy, as of the last :meth:`sync_agent` (or :meth:`stop`). :meth:`run` is not
    available: the virtual clock's deterministic updates keep the thread learner.

    Args:
        agent: an rtrl agent with a numpy policy (SAC, RTAC on flat observations); it is
            pickled to the child (its class must be importable there).
        buffer: the shared replay buffer the acting process writes.
        board: where snapshots go; its policy's shapes are the agent's.
        batch_size: transitions per update.
        start_training: no update before the buffer holds this many transitions.
        publish_every: updates between two snapshots.
        seed: seed of the child's sampling generator (derived anew at each start).
        budget: the most updates allowed so far, evaluated here at each :meth:`check`
            (None: no cap).

    Raises:
        TypeError: the buffer or the board is not shared.
        ValueError: ``publish_every`` < 1, or the agent has no numpy policy (conv networks
            on images: their snapshots would need torch in the acting process).
    """

    def __init__(
        self,
        agent: Any,
        buffer: SharedReplayBuffer,
        board: SharedSnapshotBoard,
        batch_size: int,
        start_training: int,
        publish_every: int = 1,
        seed: int = 0,
        budget: Callable[[], float] | None = None,
    ) -> None:
        if publish_every < 1:
            raise ValueError(f"publish_every must be >= 1, got {publish_every!r}")
        if not isinstance(buffer, SharedReplayBuffer):
            raise TypeError(f"the process learner needs a SharedReplayBuffer, got {buffer!r}")
        if not isinstance(board, SharedSnapshotBoard):
            raise TypeError(f"the process learner needs a SharedSnapshotBoard, got {board!r}")
        problem = numpy_policy_problem(agent)
        if problem is not None:
            raise ValueError(f"the process learner publishes numpy policies: {problem}")
        shapes = [array.shape for layer in agent.numpy_policy().layers for array in layer]
        if shapes != [spec.shape for spec in board.handle.specs]:
            raise ValueError("the board's policy has other layer shapes than the agent's")
        self.agent, self.buffer, self.board = agent, buffer, board
        self.batch_size, self.start_training = batch_size, start_training
        self.publish_every, self.seed, self.budget = publish_every, seed, budget
        context = mp.get_context("spawn")
        self._updates = context.RawValue("q", 0)  # written by the child only
        self._allowed = context.RawValue("d", math.inf)  # written here only
        self._process: Any = None
        self._conn: Connection | None = None
        self._starts = 0
        self._lock = threading.Lock()  # one reader of the pipe at a time
        self._sums: dict[str, float] = {}  # of the metrics received since take_metrics
        self._count = 0
        self._error: str | None = None
        self._reply: tuple[dict[str, Any], SyncPoint] | None = None
        self._eof = False  # the child's end of the pipe is closed

    @property
    def updates(self) -> int:
        """Updates done by every child of this learner so far."""
        return int(self._updates.value)

    @property
    def pid(self) -> int | None:
        """The child's process id (None while none runs)."""
        return None if self._process is None else int(self._process.pid)

    @property
    def running(self) -> bool:
        """A child was started and not stopped yet (it may have failed: :meth:`check`)."""
        return self._process is not None

    def ready(self) -> bool:
        """The buffer holds enough transitions to train, and the budget allows an update."""
        enough = len(self.buffer) >= max(self.start_training, 1)
        return enough and self.updates < self._allowed.value

    def run(self, n: int) -> int:
        """Refused: updates in the caller's thread (the virtual clock) need the thread Learner."""
        message = "the process learner updates in its own process only (start/stop); updates"
        raise NotImplementedError(f"{message} in the caller's thread need the thread Learner")

    def allow(self, updates: float) -> None:
        """Let the child do ``updates`` updates in all (a ``budget`` overrides it at ``check``)."""
        self._allowed.value = float(updates)

    def start(self, threads: int = 1) -> None:
        """Start the child, with ``threads`` torch (and OpenMP, MKL, OpenBLAS) threads."""
        if self._process is not None:
            raise RuntimeError("the learner is already running")
        self._publish_budget()
        sampling_seed = derive_seed(self.seed, "learner", self._starts)
        job = Job(
            self.agent, self.buffer.handle, self.board.handle, self.batch_size,
            self.start_training, self.publish_every, sampling_seed,
        )  # fmt: skip
        names = [job.buffer.name, job.board.name]
        context = mp.get_context("spawn")
        conn, child_conn = context.Pipe()
        process = context.Process(
            target=serve,
            args=(pickle.dumps(job), names, child_conn, self._updates, self._allowed, threads),
            kwargs={"parent": os.getpid()},
            name="rtrl-learner",
            daemon=True,  # a normal exit of this process terminates it
        )
        with thread_variables(threads):  # the child imports torch before any code of ours
            process.start()
        child_conn.close()  # the child's end lives in the child only: its exit is our EOF
        self._process, self._conn, self._eof = process, conn, False
        self._starts += 1

    def check(self) -> None:
        """Send the budget to the child; raise RuntimeError if the child failed or died."""
        self._publish_budget()
        self._drain()
        process = self._process
        if self._error is None and process is not None and not process.is_alive():
            self._drain()  # its traceback, sent before it exited
            if self._error is None:
                self._error = f"its process died (exit code {process.exitcode})"
        if self._error is not None:
            last = self._error.strip().splitlines()[-1]
            raise RuntimeError(f"the learner failed: {last}") from RemoteTraceback(self._error)

    def take_metrics(self) -> tuple[dict[str, float], int]:
        """The sums of each metric over the updates since the last call, and their count
        (those the child has sent: at most ``learner_child.METRICS_PERIOD_S`` behind)."""
        self._drain()
        with self._lock:
            sums, count = self._sums, self._count
            self._sums, self._count = {}, 0
        return sums, count

    def finite(self) -> bool:
        """Every metric since the last :meth:`take_metrics` is finite; the sums are kept."""
        self._drain()
        with self._lock:
            return all(math.isfinite(v) for v in self._sums.values())

    def agent_state(self, timeout: float = 60.0) -> dict[str, Any]:
        """The child agent's whole ``state_dict()`` (networks, optimiser, Pop-Art, generator),
        taken between two of its updates; this process's agent's when no child runs.

        Raises:
            RuntimeError: the child failed, or sent nothing within ``timeout`` seconds.
        """
        if self._process is None:
            return dict(self.agent.state_dict())
        return self._fetch(timeout)[0]

    def sync_agent(self, timeout: float = 60.0) -> SyncPoint:
        """Load the child agent's state into :attr:`agent` (for a checkpoint); returns the
        updates and the snapshot version the child had then. Raises as :meth:`agent_state`."""
        if self._process is None:
            return SyncPoint(self.updates, self.board.latest.version)
        state, point = self._fetch(timeout)
        self.agent.load_state_dict(state)
        return point

    def _fetch(self, timeout: float) -> tuple[dict[str, Any], SyncPoint]:
        reply = self._request("state", time.monotonic() + timeout)
        if reply is None:
            self.check()
            raise RuntimeError(f"the learner's process sent no agent state in {timeout} s")
        return reply

    def stop(self, timeout: float = STOP_TIMEOUT_S) -> None:
        """Stop the child after its current update, loading its agent's state into
        :attr:`agent`; after ``timeout`` seconds terminate it, then kill it.

        Raises:
            RuntimeError: the child failed (its error), or had to be killed.
        """
        process, deadline = self._process, time.monotonic() + timeout
        if process is None:
            self.check()
            return
        try:
            reply = None if self._error else self._request("stop", deadline)
            if reply is not None:
                self.agent.load_state_dict(reply[0])
            process.join(max(deadline - time.monotonic(), 0.0))
            if _end(process) and self._error is None:
                self._error = (
                    f"its process did not stop within {timeout} s and was killed; the agent "
                    "holds its state of the last sync"
                )
        finally:
            self._drain()
            if self._conn is not None:
                self._conn.close()
            self._process = self._conn = None
        if self._error is None and process.exitcode != 0:
            self._error = f"its process died (exit code {process.exitcode})"
        self.check()

    # -- the pipe ------------------------------------------------------------------------

    def _publish_budget(self) -> None:
        if self.budget is not None:
            self._allowed.value = float(self.budget())

    def _drain(self) -> None:
        with self._lock:
            while self._receive(0.0):
                pass

    def _request(self, command: str, deadline: float) -> tuple[dict[str, Any], SyncPoint] | None:
        """Send ``command`` ("state" or "stop") and wait for the agent's state (None: the
        child failed, died or did not answer by ``deadline``)."""
        with self._lock:
            self._reply = None
            try:
                assert self._conn is not None
                self._conn.send_bytes(pickle.dumps(command))
            except OSError:  # the child is gone
                return None
            while self._reply is None and self._error is None and not self._eof:
                remaining = deadline - time.monotonic()
                if remaining <= 0:
                    break
                self._receive(min(remaining, 0.1))
            reply, self._reply = self._reply, None
        return reply

    def _receive(self, timeout: float) -> bool:
        """Handle one message of the child if one comes within ``timeout`` s (lock held)."""
        if self._conn is None or self._eof:
            return False
        try:
            if not self._conn.poll(timeout):
                return False
            kind, *body = pickle.loads(self._conn.recv_bytes())
        except (EOFError, OSError):  # the child exited: nothing more will come
            self._eof = True
            return False
        if kind == "metrics":
            sums, count = body
            for key, value in sums.items():
                self._sums[key] = self._sums.get(key, 0.0) + value
            self._count += count
        elif kind == "state":
            state, updates, version = body
            self._reply = (state, SyncPoint(updates, version))
        elif kind == "error":
            self._error = body[0]
        return True


def numpy_policy_problem(agent: Any) -> str | None:
    """Why ``agent`` has no numpy policy to publish (None: it has one)."""
    try:
        agent.numpy_policy()
    except (ValueError, AttributeError, NotImplementedError) as error:
        return str(error)
    return None


def _end(process: Any) -> bool:
    """Terminate, then kill ``process`` if it still runs; whether it had to."""
    if not process.is_alive():
        process.join()
        return False
    process.terminate()
    process.join(KILL_AFTER_S)
    if process.is_alive():
        process.kill()
        process.join()
    return True
