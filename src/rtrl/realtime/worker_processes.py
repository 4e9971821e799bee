"""Staggered workers for a CPU-bound policy: each worker thread's computation runs in a
process of its own, so ``N`` of them use ``N`` cores instead of taking turns under the GIL.

:class:`ProcessPolicies` is the policy that :class:`~rtrl.realtime.staggered.
StaggeredThreadActor` calls: the first call from each worker thread claims one worker
process, and every call sends the observation down that process's pipe and waits for the
action (the thread waits on the pipe, so the GIL is free). Each process builds its policy
once, ``factory(i)`` in worker ``i`` (a picklable callable, e.g.
``functools.partial(run_policy, run_dir)``), with one thread for numpy and torch, and says
it is ready before the loop starts. A policy with a ``version()`` (the snapshot it acts
with, as :class:`~rtrl.realtime.session.WarmupPolicy` has) is asked for it before each
computation, and the version comes back with the action (:meth:`ProcessPolicies.
call_versioned`). A policy's exception comes back as a :class:`WorkerFailed` naming it. Processes
are started with "spawn" and die with their parent (Linux's death signal, or the pipe's
end of file).
"""

from __future__ import annotations

import contextlib
import ctypes
import multiprocessing as mp
import signal
import sys
import threading
from collections.abc import Callable
from multiprocessing.connection import Connection
from typing import Any

from rtrl.realtime.learner_child import PR_SET_PDEATHSIG, thread_variables

#: Seconds a worker process may take to build its policy (import torch, load a checkpoint).
READY_TIMEOUT_S = 120.0


class WorkerFailed(RuntimeError):
    """A worker process's policy raised, or the process died."""


Factory = Callable[[int], Callable[[Any], Any]]


def serve(factory: Factory, index: int, conn: Connection) -> None:
    """Worker ``index``'s main: build the policy, then answer each observation with its
    action and version until ``None`` or the pipe's end."""
    if sys.platform.startswith("linux"):
        with contextlib.suppress(OSError, AttributeError):
            ctypes.CDLL(None, use_errno=True).prctl(PR_SET_PDEATHSIG, signal.SIGTERM)
    try:
        policy = factory(index)
        version = getattr(policy, "version", None)
    except Exception as error:
        conn.send(("error", f"building the policy failed: {error!r}"))
        return
    conn.send(("ready", None))
    while True:
        try:
            obs = conn.recv()
        except (EOFError, OSError):
            return
        if obs is None:
            return
        try:
            current = 0 if version is None else int(version())
            conn.send(("ok", (policy(obs), current)))
        except Exception as error:
            conn.send(("error", repr(error)))


class ProcessPolicies:
    """``workers`` processes, process ``i`` running ``factory(i)``'s policy; a callable
    policy whose calls from different threads run in different processes (one per thread,
    claimed on its first call)."""

    def __init__(self, factory: Factory, workers: int) -> None:
        context = mp.get_context("spawn")
        self._lock = threading.Lock()
        self._local = threading.local()
        self._free: list[Connection] = []
        self._processes: list[Any] = []
        with thread_variables(1):
            for index in range(workers):
                parent, child = context.Pipe()
                args = (factory, index, child)
                process = context.Process(target=serve, args=args, daemon=True)
                process.start()
                child.close()
                self._processes.append(process)
                self._free.append(parent)
        self._conns = list(self._free)
        try:
            for conn in self._free:
                self._ready(conn)
        except BaseException:
            self.close()
            raise

    @staticmethod
    def _ready(conn: Connection) -> None:
        if not conn.poll(READY_TIMEOUT_S):
            raise WorkerFailed(f"a worker process was not ready in {READY_TIMEOUT_S:g} s")
        kind, detail = conn.recv()
        if kind != "ready":
            raise WorkerFailed(detail)

    def _conn(self) -> Connection:
        conn = getattr(self._local, "conn", None)
        if conn is None:
            with self._lock:
                if not self._free:
                    raise WorkerFailed("more worker threads than worker processes")
                conn = self._local.conn = self._free.pop()
        return conn

    def __call__(self, obs: Any) -> Any:
        return self.call_versioned(obs)[0]

    def call_versioned(self, obs: Any) -> tuple[Any, int]:
        """The action for ``obs`` and the version of the snapshot that computed it, from
        this thread's worker process."""
        conn = self._conn()
        try:
            conn.send(obs)
            kind, value = conn.recv()
        except (EOFError, OSError) as error:
            raise WorkerFailed(f"a worker process died: {error!r}") from None
        if kind != "ok":
            raise WorkerFailed(f"the policy failed in a worker process: {value}")
        return value

    def close(self, timeout: float = 5.0) -> None:
        """Ask every process to stop, then end those that do not in ``timeout`` seconds."""
        for conn in self._conns:
            with contextlib.suppress(Exception):
                conn.send(None)
        for process in self._processes:
            process.join(timeout / max(1, len(self._processes)))
            if process.is_alive():
                process.terminate()
                process.join(1.0)
