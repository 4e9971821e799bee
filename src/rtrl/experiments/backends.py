"""Executing a sweep's runs: one run per process, in a local process pool or as Ray tasks.

A run is anything with ``key``, ``spec`` and ``folder`` (:class:`RunLike`; the sweep's
``SweepRun``). Each run trains in its own process (signals, thread count and allocator are
per process, docs/design.md "Running many runs"), through :func:`execute`, which never
raises for the run's failure: it returns a :class:`RunOutcome`. Resuming, skipping finished
runs and the folder lock come from the run folder (:func:`rtrl.training.loop.train`), so
running the same runs again continues them.

Stopping: the first SIGINT/SIGTERM of the caller asks every running run to stop; each
checkpoints at the step where it stopped and reports ``interrupted``; runs not started are
reported ``pending``; a second signal stops the runs at once, each resuming from its last
checkpoint; a third kills the runs that still have not stopped (a run hung in C code).
One signal repeated within :data:`BURST_S` is one request, and a run that a scheduler
signalled itself (scancel and systemd signal every process of a job) gets no second
signal from the pool (:mod:`rtrl.experiments.local_pool`), so it still checkpoints.
Events (:class:`RunEvent`) tell a status display when a run starts and ends.
"""

from __future__ import annotations

import contextlib
import dataclasses
import json
import os
import signal
import socket
import sys
import threading
import time
import traceback
from collections.abc import Callable, Iterator, Mapping, Sequence
from pathlib import Path
from types import FrameType
from typing import Any, Literal, NamedTuple, Protocol, TextIO

from rtrl import resources
from rtrl.experiments.run_folders import clear_failure, mark_failed
from rtrl.realtime.live_config import LiveDiverged
from rtrl.training.checkpoint import checkpoint_step, latest_checkpoint
from rtrl.training.loop import TrainingDiverged, train
from rtrl.training.run_dir import RunDir
from rtrl.training.spec import RunSpec, buffer_bytes

#: Memory of a training process besides its replay buffer: peak RSS 380 MB measured for SAC
#: on Pendulum-v1 and RTAC on HalfCheetah-v5 (256-unit networks, batch 256, a 2 000-row
#: buffer), rounded up for larger MuJoCo models and allocator growth.
RUN_OVERHEAD_BYTES = 512 * 2**20
#: Each run's output (stdout and stderr, Python and C level) is appended to this file.
LOG_FILE = "train.log"
#: Seconds between two checks for signals and events while runs are going.
POLL_S = 0.25
#: Signals of one number this close together are one stop request (:class:`_StopRequests`).
BURST_S = 0.2

Status = Literal["finished", "already finished", "diverged", "interrupted", "failed", "pending"]


class RunLike(Protocol):
    """What the backends need of a run (``rtrl.experiments.sweep.SweepRun`` has it)."""

    @property
    def key(self) -> str: ...  # "setting/env/s<seed>"
    @property
    def spec(self) -> RunSpec: ...  # resolved; spec.train.out is the folder
    @property
    def folder(self) -> Path: ...


class WorkerInfo(NamedTuple):
    """Where a run trained: its process, host, and the CPUs it was given (its threads in
    the local pool; the CPU resource Ray assigned to its task)."""

    pid: int
    node: str
    cpus: float


class RunOutcome(NamedTuple):
    """How one run ended. ``step``: where it stands (resumes from) now; ``error``: one line
    ``ExcType: message`` for ``failed`` (the traceback is in the run's train.log), the stop
    message for an ``interrupted`` run stopped at once; ``seconds``: wall time of this try."""

    key: str
    status: Status
    step: int
    error: str | None = None
    seconds: float = 0.0
    worker: WorkerInfo | None = None


class RunEvent(NamedTuple):
    """For a status display: ``started`` (status ``running``, ``step`` the step it resumes
    from) when a run's process begins it, ``finished`` (the outcome's status and step, and
    the outcome) when it ends. Runs that never start get no event (they end ``pending``)."""

    kind: Literal["started", "finished"]
    key: str
    status: str
    step: int
    outcome: RunOutcome | None = None


EventHandler = Callable[[RunEvent], None]


class BackendError(RuntimeError):
    """A backend cannot run the sweep at all (one line for the CLI)."""


class RayNotInstalled(BackendError):
    """``--backend ray`` without Ray installed."""


class _Run(NamedTuple):
    """The part of a run a worker process receives (it needs no sweep module)."""

    key: str
    spec: RunSpec
    folder: Path
    clock: Mapping[str, Any] | None = None


def worker_run(run: RunLike, spec: RunSpec | None = None, folder: Path | None = None) -> _Run:
    """What a worker needs of ``run`` (its spec and folder replaced where given)."""
    spec = run.spec if spec is None else spec
    return _Run(run.key, spec, run.folder if folder is None else folder, clock_of(run))


def clock_of(run: RunLike) -> Mapping[str, Any] | None:
    """A run's clock settings (None: the turn-based loop; a run without the field too)."""
    return getattr(run, "clock", None)


def _train(run: RunLike, spec: RunSpec) -> Any:
    """Train ``spec``: against the run's clock if it has one, else the turn-based loop."""
    clock = clock_of(run)
    if clock is None:
        return train(spec)
    from rtrl.realtime.live import LiveConfig, train_live

    return train_live(spec, LiveConfig.from_dict(dict(clock)))


def execute(run: RunLike, threads: int) -> RunOutcome:
    """Train ``run`` in this process with ``threads`` update threads; never raises for the
    run's failure (an exception is reported ``failed``, KeyboardInterrupt ``interrupted``,
    a divergence ``diverged``: a run with ``diverged.json`` is not trained again, as a
    finished one, unless its spec has ``force``).

    Markers (:mod:`rtrl.experiments.run_folders`): a ``failed.json`` left by an earlier try
    is removed as the run starts; when the run raises anything but ``TrainingDiverged``
    (which writes ``diverged.json``), ``folder/failed.json`` records ``{"error": the
    outcome's error}``. Both only while no other process runs the folder (its lock).

    The process's stdout and stderr (Python objects and, where possible, file descriptors 1
    and 2) go to ``folder/train.log`` (appended) while it trains; ``threads`` replaces the
    spec's ``TrainConfig.threads``, which changes no result (rtrl.training.threads).
    """
    spec = run.spec
    spec = dataclasses.replace(spec, train=dataclasses.replace(spec.train, threads=threads))
    start = time.monotonic()
    worker = WorkerInfo(os.getpid(), socket.gethostname(), float(threads))
    diverged = RunDir(run.folder).diverged_message()
    if diverged and not spec.train.force:  # an outcome, as finished.json is: nothing to do
        return RunOutcome(run.key, "diverged", _resume_step(run.folder), diverged, 0.0, worker)
    try:
        run.folder.mkdir(parents=True, exist_ok=True)
        log = open(run.folder / LOG_FILE, "a", buffering=1, encoding="utf-8")  # noqa: SIM115
    except OSError as exc:
        return RunOutcome(run.key, "failed", 0, _one_line(exc), 0.0, worker)
    error: str | None = None
    with _output_to(log):
        where = f"on {worker.node}, pid {worker.pid}, {threads} threads"
        print(f"== {run.key}: started {_now()} {where}", file=log)
        clear_failure(run.folder)  # a finished (or interrupted) try keeps no old failure
        try:
            result = _train(run, spec)
            status: Status = result.status
            step = result.step
        except KeyboardInterrupt as interrupt:  # a second signal (StoppedNow), or before train
            status, step, error = "interrupted", _resume_step(run.folder), str(interrupt) or None
        except (TrainingDiverged, LiveDiverged) as exc:  # its diverged.json is written
            status, step, error = "diverged", _resume_step(run.folder), str(exc)
        except Exception as exc:
            traceback.print_exc()
            status, step, error = "failed", _resume_step(run.folder), _one_line(exc)
            mark_failed(run.folder, error)
        seconds = time.monotonic() - start
        print(f"== {run.key}: {status} at step {step} after {seconds:.1f} s", file=log)
    return RunOutcome(run.key, status, step, error, seconds, worker)


@contextlib.contextmanager
def _output_to(log: TextIO) -> Iterator[None]:
    """Point sys.stdout/sys.stderr and, where they exist, fds 1 and 2 at ``log``; close it."""
    for stream in (sys.stdout, sys.stderr):
        with contextlib.suppress(Exception):
            stream.flush()
    saved: list[int] = []
    with contextlib.suppress(OSError):  # no fds 1/2 (a daemon): Python level only
        saved = [os.dup(1), os.dup(2)]
        os.dup2(log.fileno(), 1)
        os.dup2(log.fileno(), 2)
    try:
        with contextlib.redirect_stdout(log), contextlib.redirect_stderr(log):
            yield
    finally:
        log.flush()
        for fd, copy in zip((1, 2), saved, strict=False):
            os.dup2(copy, fd)
            os.close(copy)
        log.close()


def _one_line(error: BaseException) -> str:
    message = " ".join(str(error).split())
    return f"{type(error).__name__}: {message}" if message else type(error).__name__


def _now() -> str:
    return time.strftime("%Y-%m-%d %H:%M:%S")


def _resume_step(folder: Path) -> int:
    """The step of the run folder's latest complete checkpoint (0 without one)."""
    checkpoint = latest_checkpoint(folder / "checkpoint")
    return checkpoint_step(checkpoint) if checkpoint is not None else 0


class Sizing(NamedTuple):
    """How many runs train at once, and the update threads of each."""

    workers: int
    threads: int


def usable_cores() -> int:
    """The cores this process may use: its affinity mask and its cgroup's CPU quota
    (a container, a SLURM job: :func:`rtrl.resources.usable_cores`)."""
    return resources.usable_cores()


_BUFFER_BYTES: dict[tuple[str, int], int] = {}


def run_memory_bytes(run: RunLike) -> int:
    """The memory a run needs: its full replay buffer (cached per env and capacity; the
    first call builds the env once) plus :data:`RUN_OVERHEAD_BYTES`. An env that cannot be
    built here counts the overhead only: its run then fails on its own, stopping no other."""
    spec = run.spec
    key = (json.dumps(dataclasses.asdict(spec.env), sort_keys=True), spec.train.buffer_capacity)
    if key not in _BUFFER_BYTES:
        try:
            _BUFFER_BYTES[key] = buffer_bytes(spec)
        except Exception:  # any env error is the run's own, reported when it runs
            _BUFFER_BYTES[key] = 0
    return _BUFFER_BYTES[key] + RUN_OVERHEAD_BYTES


def default_workers(
    runs: Sequence[RunLike],
    cores: int | None = None,
    available_memory: int | None = None,
    per_run_bytes: Callable[[RunLike], int] | None = None,
) -> Sizing:
    """As many workers as the runs, the cores and the memory allow; the cores shared out.

    ``workers = min(runs, cores, available // largest run)`` (at least 1), ``threads =
    cores // workers`` (at least 1). Defaults: :func:`usable_cores`,
    :func:`~rtrl.resources.available_memory_bytes` (both within the cgroup's limits;
    unknown memory sets no limit) and :func:`run_memory_bytes`.
    """
    cores = usable_cores() if cores is None else cores
    available = resources.available_memory_bytes() if available_memory is None else available_memory
    workers = min(len(runs), cores)
    if available is not None and runs:
        largest = max((per_run_bytes or run_memory_bytes)(run) for run in runs)
        workers = min(workers, available // max(largest, 1))
    workers = max(1, workers)
    return Sizing(workers, max(1, cores // workers))


class _StopRequests:
    """Counts stop requests, SIGINT/SIGTERM while installed (in the main thread; elsewhere,
    none arrive), and forwards each; the third and later as SIGKILL, for a run deaf to the
    first two. The same signal again within ``burst_s`` of the last one counted is part of
    that request (a scheduler's burst: scancel, systemd and srun may each signal the
    process), so it is not counted or forwarded again."""

    def __init__(
        self, forward: Callable[[int], None] = lambda signum: None, burst_s: float = BURST_S
    ) -> None:
        self.count, self._forward, self._burst_s = 0, forward, burst_s
        self._last: tuple[int, float] | None = None  # the signal and time of the last request

    def _on_signal(self, signum: int, frame: FrameType | None) -> None:
        now = time.monotonic()
        if (
            self._last is not None
            and self._last[0] == signum
            and now - self._last[1] < self._burst_s
        ):
            return
        self._last = (signum, now)
        self.count += 1
        self._forward(signal.SIGKILL if self.count >= 3 else signum)

    @contextlib.contextmanager
    def installed(self) -> Iterator[_StopRequests]:
        if threading.current_thread() is not threading.main_thread():
            yield self
            return
        sigs = (signal.SIGINT, signal.SIGTERM)
        previous = {s: signal.signal(s, self._on_signal) for s in sigs}
        try:
            yield self
        finally:
            for s, handler in previous.items():
                signal.signal(s, handler)


def _ignore(event: RunEvent) -> None:
    pass


def run_local(
    runs: Sequence[RunLike], workers: int, threads: int, on_event: EventHandler | None = None
) -> list[RunOutcome]:
    """Train ``runs`` in a pool of ``workers`` processes; the outcomes in the runs' order.

    Each run gets a fresh spawned process with ``threads`` update threads; the runs start
    longest first (:func:`rtrl.experiments.sweep_cost.launch_order`). Stop signals are
    forwarded once per request, also when a scheduler signalled the runs itself: see
    :func:`rtrl.experiments.local_pool.run_pool`.
    """
    from rtrl.experiments.local_pool import run_pool

    return run_pool(runs, workers, threads, on_event)
