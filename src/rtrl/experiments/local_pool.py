"""The local backend of sweeps: a pool of spawned processes, one per run.

Each run gets a fresh spawned process (its own signals, threads and allocator) in a process
group of its own, so that a terminal's Ctrl-C reaches only the pool, which forwards it.
Runs start longest first (:func:`rtrl.experiments.sweep_cost.launch_order`).

Stop signals, one request at a time (:class:`rtrl.experiments.backends._StopRequests`
counts them): the first asks every run to checkpoint and stop, the second to stop at once,
the third kills the runs. A scheduler may signal the runs itself as well as the pool
(SLURM's ``scancel`` and systemd send SIGTERM to every process of the job); forwarding on
top of that would make each run see two signals and stop without a checkpoint. So each
child reports every SIGINT/SIGTERM it receives, from anyone, through a pipe that is its
``signal.set_wakeup_fd`` (written by the interpreter's C-level handler the moment a
signal arrives, whatever Python handler the run installed), and the pool forwards a
request only after :data:`FORWARD_GRACE_S`, only to the children that have not received as
many stop signals as there are requests. A user's second Ctrl-C a moment later is a second
request, forwarded in turn.
"""

from __future__ import annotations

import contextlib
import dataclasses
import multiprocessing
import os
import signal
import threading
import time
from collections import deque
from collections.abc import Sequence
from multiprocessing.connection import Connection, wait
from typing import Any

from rtrl.experiments.backends import (
    POLL_S,
    EventHandler,
    RunEvent,
    RunLike,
    RunOutcome,
    Status,
    _ignore,
    _resume_step,
    _Run,
    _StopRequests,
    execute,
    worker_run,
)
from rtrl.experiments.run_folders import mark_failed
from rtrl.experiments.sweep_cost import launch_order

#: Seconds between a stop request and its forwarding to the runs that did not receive it.
FORWARD_GRACE_S = 1.0
_STOP_SIGNALS = frozenset({signal.SIGINT, signal.SIGTERM})


@dataclasses.dataclass
class _Child:
    process: Any  # a spawned multiprocessing Process
    conn: Connection  # the read end of its pipe: a started RunEvent, then the RunOutcome
    signals: Connection  # the read end of its wakeup fd: one byte per signal it received
    outcome: RunOutcome | None = None
    received: int = 0  # SIGINT/SIGTERM it received, from anyone
    forwarded: int = 0  # of those, sent by the pool


class _Forwarder:
    """Forwards the pool's stop requests to the running children (see the module
    docstring); called by :class:`_StopRequests` in the signal handler, and by the pool's
    loop for the requests whose grace has passed."""

    def __init__(self, running: dict[int, _Child], grace_s: float = FORWARD_GRACE_S) -> None:
        self.running, self.grace_s = running, grace_s
        self.requests: list[tuple[float, int]] = []  # (when, signal)

    def __call__(self, signum: int) -> None:
        if signum == signal.SIGKILL:  # the third request: at once, to every run
            for child in list(self.running.values()):
                _kill(child, signum)
        else:
            self.requests.append((time.monotonic(), signum))

    def forward_due(self) -> None:
        """Send one signal to each child that has received fewer stop signals than the
        requests whose grace has passed (and was sent fewer by the pool)."""
        now = time.monotonic()
        due = [signum for when, signum in self.requests if now - when >= self.grace_s]
        if not due:
            return
        for child in list(self.running.values()):
            _read_signals(child)
            if child.received < len(due) and child.forwarded < len(due):
                child.forwarded += 1
                _kill(child, due[-1])


def run_pool(
    runs: Sequence[RunLike], workers: int, threads: int, on_event: EventHandler | None = None
) -> list[RunOutcome]:
    """Train ``runs`` in a pool of ``workers`` processes; the outcomes in the runs' order.

    Each run gets ``threads`` update threads (and ``OMP_NUM_THREADS``). A run that fails,
    or whose process dies, is reported ``failed`` (its ``failed.json`` written) and the
    others go on. On a stop request the pool starts no more runs, waits for the running
    ones and reports the rest ``pending``. A child whose parent dies stops as on SIGTERM.
    (Spawned children import the caller's ``__main__``: a script that calls this needs the
    ``if __name__ == "__main__":`` guard.)
    """
    if workers < 1 or threads < 0:
        raise ValueError(f"workers must be >= 1 and threads >= 0, got {workers} and {threads}")
    emit, context = on_event or _ignore, multiprocessing.get_context("spawn")
    pending, running = deque(launch_order(runs)), dict[int, _Child]()
    outcomes: dict[int, RunOutcome] = {}
    forwarder = _Forwarder(running)
    with _StopRequests(forwarder).installed() as stop:
        try:
            while running or (pending and not stop.count):
                while pending and len(running) < workers and not stop.count:
                    index = pending.popleft()  # no request so far (the loop's condition)
                    running[index] = _spawn(context, runs[index], threads)
                wait(
                    [c.conn for c in running.values()]
                    + [c.process.sentinel for c in running.values()],
                    POLL_S,
                )
                forwarder.forward_due()  # a child started as a request came gets it too
                for index, child in list(running.items()):
                    if _poll(child, runs[index], bool(stop.count), emit):
                        outcomes[index] = running.pop(index).outcome  # type: ignore[assignment]
        finally:  # only when on_event raised: stop the children as on SIGTERM
            for child in running.values():
                child.process.terminate()
                child.process.join()
    for index in pending:
        outcomes[index] = RunOutcome(runs[index].key, "pending", _resume_step(runs[index].folder))
    return [outcomes[index] for index in range(len(runs))]


def _spawn(context: Any, run: RunLike, threads: int) -> _Child:
    reader, writer = context.Pipe(duplex=False)
    signals, signals_writer = context.Pipe(duplex=False)
    args = (worker_run(run), threads, writer, signals_writer, os.getpid())
    process = context.Process(target=_child_main, args=args, name=f"rtrl {run.key}")
    process.start()
    writer.close()  # the child holds the write ends: EOF when it exits
    signals_writer.close()
    return _Child(process, reader, signals)


def _kill(child: _Child, signum: int) -> None:
    with contextlib.suppress(ProcessLookupError):
        os.kill(child.process.pid, signum)


def _read_signals(child: _Child) -> None:
    """Count the stop signals the child reported (its wakeup fd's bytes) since last time."""
    with contextlib.suppress(OSError, EOFError):
        while child.signals.poll():
            data = os.read(child.signals.fileno(), 256)
            if not data:  # the child exited
                return
            child.received += sum(number in _STOP_SIGNALS for number in data)


def _poll(child: _Child, run: RunLike, stopping: bool, emit: EventHandler) -> bool:
    """Read the child's messages; True once it has exited (its outcome then set)."""
    _drain(child, emit)
    if child.process.is_alive():
        return False
    child.process.join()
    _drain(child, emit)  # what it sent between the drain above and its exit
    child.conn.close()
    child.signals.close()
    if child.outcome is None:  # it died without reporting: killed, or crashed in C code
        code = child.process.exitcode or 0
        why = f"killed by {_signal_name(-code)}" if code < 0 else f"exited with {code}"
        status: Status = "interrupted" if stopping else "failed"
        child.outcome = RunOutcome(run.key, status, _resume_step(run.folder), f"its process {why}")
        if status == "failed":
            mark_failed(run.folder, f"its process {why}")
        emit(RunEvent("finished", run.key, status, child.outcome.step, child.outcome))
    return True


def _drain(child: _Child, emit: EventHandler) -> None:
    with contextlib.suppress(EOFError, OSError):
        while child.conn.poll():
            message = child.conn.recv()
            if isinstance(message, RunOutcome):
                child.outcome = message
                emit(RunEvent("finished", message.key, message.status, message.step, message))
            else:
                emit(message)


def _signal_name(number: int) -> str:
    try:
        return signal.Signals(number).name
    except ValueError:  # a real-time signal has no name
        return f"signal {number}"


def _child_main(
    run: _Run, threads: int, conn: Connection, signals: Connection, parent: int
) -> None:
    """A spawned worker: own process group, signal reports, thread limits, a parent
    watchdog, one run."""
    os.setpgid(0, 0)  # a terminal's Ctrl-C goes to the parent only, which forwards it once
    # Until the run installs its own handler, SIGTERM stops it as SIGINT does; every stop
    # signal, before or during the run, is reported to the pool through the wakeup fd.
    signal.signal(signal.SIGTERM, signal.default_int_handler)
    os.set_blocking(signals.fileno(), False)
    signal.set_wakeup_fd(signals.fileno(), warn_on_full_buffer=False)
    if threads > 0:  # for libraries and subprocesses started from here; train sets torch's
        os.environ["OMP_NUM_THREADS"] = os.environ["MKL_NUM_THREADS"] = str(threads)
    watchdog = threading.Thread(target=_watch_parent, args=(parent, signals.fileno()))
    watchdog.daemon = True
    watchdog.start()
    try:
        conn.send(RunEvent("started", run.key, "running", _resume_step(run.folder)))
        outcome = execute(run, threads)
    except KeyboardInterrupt:  # stopped before the run began
        outcome = RunOutcome(run.key, "interrupted", _resume_step(run.folder))
    conn.send(outcome)
    conn.close()


def _watch_parent(parent: int, wakeup_fd: int) -> None:
    while os.getppid() == parent:
        time.sleep(POLL_S)
    # The pool is gone: nobody reads the signal reports (/dev/null takes them without a
    # broken-pipe warning in train.log); checkpoint and stop.
    devnull = os.open(os.devnull, os.O_WRONLY)
    os.dup2(devnull, wakeup_fd)
    os.close(devnull)
    os.kill(os.getpid(), signal.SIGTERM)
