"""The child process of :class:`~rtrl.realtime.process_learner.ProcessLearner`.

:func:`serve` is the child's main (started with "spawn"): it maps the shared replay buffer
and the snapshot block, then loops: a command from the parent first (``"state"``: send the
agent's ``state_dict()``; ``"stop"``: send it and exit), else an update when the buffer
holds ``start_training`` transitions and the shared budget allows one, publishing a
snapshot every ``publish_every`` updates and sending the metric sums now and then. Its
parent's death (Linux's death signal, the pipe's end of file, ``os.getppid()``) makes it
unlink the blocks and exit; any other failure sends its traceback.

Messages are pickled with the standard pickler (``send_bytes``): tensors travel by value,
not through torch's shared-memory reductions (which would leave blocks of their own).
"""

from __future__ import annotations

import contextlib
import ctypes
import math
import os
import pickle
import select
import signal
import sys
import threading
import time
import traceback
from collections.abc import Iterator
from multiprocessing import shared_memory
from multiprocessing.connection import Connection
from typing import Any, NamedTuple

from rtrl.buffers import SharedReplayBuffer
from rtrl.buffers.shared import SharedBufferHandle
from rtrl.buffers.windows import sample_batch
from rtrl.realtime.shared_board import SnapshotBlock, SnapshotHandle

#: Seconds between two sends of the metric sums (a non-finite one is sent at once).
METRICS_PERIOD_S = 0.1
#: Seconds the idle child waits for a command before it looks at the buffer again.
IDLE_S = 0.001
#: Linux's ``prctl`` option: a signal for the child when its parent dies.
PR_SET_PDEATHSIG = 1
_THREAD_VARIABLES = ("OMP_NUM_THREADS", "MKL_NUM_THREADS", "OPENBLAS_NUM_THREADS")
_ENVIRON_LOCK = threading.Lock()


class Job(NamedTuple):
    """What the child needs (pickled by the parent, unpickled after the child set its
    threads: unpickling the agent imports torch)."""

    agent: Any
    buffer: SharedBufferHandle
    board: SnapshotHandle
    batch_size: int
    start_training: int
    publish_every: int
    seed: int
    """Of the child's sampling generator."""


@contextlib.contextmanager
def thread_variables(threads: int) -> Iterator[None]:
    """Sets the thread-count variables that a child started now inherits (it imports torch
    before any code of ours runs), then restores them."""
    with _ENVIRON_LOCK:
        saved = {name: os.environ.get(name) for name in _THREAD_VARIABLES}
        os.environ.update(dict.fromkeys(_THREAD_VARIABLES, str(threads)))
        try:
            yield
        finally:
            for name, value in saved.items():
                if value is None:
                    os.environ.pop(name, None)
                else:
                    os.environ[name] = value


class _Orphaned(Exception):
    """The acting process died."""


def serve(
    job: bytes, names: list[str], conn: Connection, updates: Any, allowed: Any, threads: int,
    *, parent: int,
) -> None:  # fmt: skip
    """The child's main: update until told to stop; unlink ``names`` if the parent dies."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # a terminal's Ctrl-C is the parent's to act on
    code = 0
    try:
        _watch(parent)
        import torch

        torch.set_num_threads(threads)
        updater = _Updater(pickle.loads(job), conn, updates, allowed, parent)
        try:
            updater.run()
        finally:
            updater.close()
    except BaseException as error:
        if isinstance(error, _Orphaned) or os.getppid() != parent:  # a send to the dead, say
            signal.signal(signal.SIGUSR1, signal.SIG_IGN)
            _unlink(names)
        else:
            code = 1
            with contextlib.suppress(OSError):
                conn.send_bytes(pickle.dumps(("error", traceback.format_exc())))
    conn.close()
    sys.stdout.flush()
    sys.stderr.flush()
    os._exit(code)  # everything is closed: skip the interpreter's teardown (a second with torch)


def _unlink(names: list[str]) -> None:
    """Unlinks the shared blocks ``names``: nobody else will, their creator is dead."""
    for name in names:
        with contextlib.suppress(FileNotFoundError):
            block = shared_memory.SharedMemory(name)  # its unlink() tells the resource tracker
            block.unlink()
            block.close()


def _watch(parent: int) -> None:
    """Raise :class:`_Orphaned` in this process when ``parent`` dies (Linux's death signal
    arrives even while an update runs; elsewhere the loop's checks notice it)."""

    def orphaned(signum: int, frame: Any) -> None:
        if os.getppid() != parent:  # not the death of the parent's starting thread alone
            raise _Orphaned

    signal.signal(signal.SIGUSR1, orphaned)
    if sys.platform.startswith("linux"):
        with contextlib.suppress(OSError, AttributeError):
            ctypes.CDLL(None, use_errno=True).prctl(PR_SET_PDEATHSIG, signal.SIGUSR1)
    if os.getppid() != parent:  # it died before the signal was set up
        raise _Orphaned


class _Updater:
    """The child's loop: commands first, then an update if the buffer and budget allow."""

    def __init__(self, job: Job, conn: Connection, updates: Any, allowed: Any, parent: int):
        self.job, self.agent, self.conn, self.parent = job, job.agent, conn, parent
        self.updates, self.allowed = updates, allowed
        self.buffer = SharedReplayBuffer.attach(job.buffer, seed=job.seed)
        self.block = SnapshotBlock.attach(job.board)
        self.version = self.block.version
        self.sums: dict[str, float] = {}
        self.count, self.sent = 0, time.monotonic()

    def run(self) -> None:
        while True:
            if os.getppid() != self.parent:
                raise _Orphaned
            ready = len(self.buffer) >= max(self.job.start_training, 1) and (
                self.updates.value < self.allowed.value
            )
            if self.conn.poll(0.0 if ready else IDLE_S):
                try:
                    command = pickle.loads(self.conn.recv_bytes())
                except EOFError:  # the parent closed its end, or died
                    if os.getppid() != self.parent:
                        raise _Orphaned from None
                    return
                self._send_metrics(force=True)
                self._send(("state", self.agent.state_dict(), self.updates.value, self.version))
                if command == "stop":
                    return
            elif ready:
                self._update()
            self._send_metrics(force=False)

    def _update(self) -> None:
        batch = sample_batch(self.agent, self.buffer, self.job.batch_size)
        metrics = {key: float(value) for key, value in self.agent.update(batch).items()}
        for key, value in metrics.items():
            self.sums[key] = self.sums.get(key, 0.0) + value
        self.count += 1
        self.updates.value += 1
        if self.updates.value % self.job.publish_every == 0:
            self.version += 1
            arrays = [a for layer in self.agent.numpy_policy().layers for a in layer]
            self.block.write(arrays, self.version)
        if not all(math.isfinite(v) for v in metrics.values()):
            self._send_metrics(force=True)  # a diverged run stops at the next check

    def _send_metrics(self, force: bool) -> None:
        """Send the sums if due and the pipe has room (forced: at once, waiting for room)."""
        now = time.monotonic()
        if not self.count or not (force or now - self.sent >= METRICS_PERIOD_S):
            return
        if not force and not select.select([], [self.conn.fileno()], [], 0)[1]:
            return  # the parent reads nothing now: keep summing, never block on the pipe
        self._send(("metrics", self.sums, self.count))
        self.sums, self.count, self.sent = {}, 0, now

    def _send(self, message: tuple[Any, ...]) -> None:
        self.conn.send_bytes(pickle.dumps(message))

    def close(self) -> None:
        self.buffer.close()
        self.block.close()
