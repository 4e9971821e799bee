"""The Ray backend of sweeps: each run a Ray task on a cluster or a local Ray instance.

Ray's public task API only (``ray.init``, ``ray.remote(...).options(num_cpus=, memory=)``,
``ray.wait``, ``ray.cancel``): no scheduler, transport or worker protocol of rtrl's own.
Each task runs :func:`rtrl.experiments.backends.execute` in a fresh worker process, after
checking that its node sees the sweep folder (:mod:`.shared_fs`); the driver resubmits the
tries that ended without the run failing (:mod:`.ray_retry`). Ray is an optional extra
(``pip install 'rtrl[ray]'``); this module imports it only when called.
"""

from __future__ import annotations

import contextlib
import dataclasses
import heapq
import os
import socket
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

from rtrl.experiments.backends import (
    POLL_S,
    BackendError,
    EventHandler,
    RayNotInstalled,
    RunEvent,
    RunLike,
    RunOutcome,
    Status,
    WorkerInfo,
    _ignore,
    _one_line,
    _resume_step,
    _Run,
    _StopRequests,
    execute,
    run_memory_bytes,
    worker_run,
)
from rtrl.experiments.ray_retry import ResubmitPolicy, TaskReport, final_outcome, resubmit_delay
from rtrl.experiments.shared_fs import (
    SharedFolderError,
    Token,
    absolute,
    check_token,
    probe_lock,
    remove_token,
    sweep_folder,
    write_token,
)
from rtrl.experiments.sweep_cost import launch_order
from rtrl.realtime.ray_cluster import init_ray

#: Ray's own retries of a task whose worker process or node died (each resumes the run).
RAY_RETRIES = 2
#: Seconds the driver waits for the tasks' started events in one turn of its loop.
EVENTS_WAIT_S = 10.0


def run_ray(
    runs: Sequence[RunLike],
    threads: int,
    address: str | None = None,
    memory: Callable[[RunLike], int] | None = None,
    on_event: EventHandler | None = None,
    *,
    sweep_dir: Path | None = None,
    resubmit: ResubmitPolicy | None = None,
) -> list[RunOutcome]:
    """Train each run as a Ray task; the outcomes in the runs' order.

    ``address``: None starts a local Ray instance (or joins ``RAY_ADDRESS``); "auto" or
    "host:port" joins a running cluster; if Ray is initialised already it is used as is.
    Each task asks for ``num_cpus=threads`` and ``memory=memory(run)`` (default
    :func:`run_memory_bytes`; 0: no request) and runs in a fresh worker process
    (``max_calls=1``); Ray retries it :data:`RAY_RETRIES` times if its worker or node dies,
    each time resuming from the run's last checkpoint.

    Runs write to their folders directly: every node must see the sweep folder at the same
    path (a filesystem shared by the nodes, with ``flock``) and import rtrl and the envs'
    packages. The folders are made absolute here, on the driver; the driver writes a token
    into ``sweep_dir`` (default: :func:`~rtrl.experiments.shared_fs.sweep_folder` of the
    runs) and a task on a node that does not see it fails at once, naming the node.

    Resubmission (``resubmit``, default :class:`ResubmitPolicy`): a run interrupted by a
    signal the driver did not send (a preempted node) or whose folder's lock was held is
    submitted again after a backoff, a bounded number of times (its try then ends with a
    ``finished`` event of status ``pending``, and a new ``started`` event follows).

    Stopping: a SIGINT/SIGTERM cancels the queued tasks (``pending``) and interrupts the
    running ones (``ray.cancel(force=False)`` runs train's SIGINT handler in the task:
    checkpoint and stop; a second signal stops them at once); a run the user stopped is
    never resubmitted.

    Raises:
        RayNotInstalled: Ray is not importable.
        BackendError: Ray cannot start or connect, or the local instance is too small.
    """
    try:
        import ray
    except ImportError:
        raise RayNotInstalled("the ray backend needs Ray: pip install 'rtrl[ray]'") from None
    if not runs:
        return []
    prepared = [_absolute_run(run) for run in runs]
    owner = not ray.is_initialized()
    if owner:
        _init(ray, address)
    token: Token | None = None
    try:
        needs = [(memory or run_memory_bytes)(run) for run in runs]
        if owner and address is None and "RAY_ADDRESS" not in os.environ:
            _check_local_ray(ray, threads, max(needs, default=0))
        token = _token(sweep_dir, prepared)
        driver = _Driver(ray, prepared, threads, needs, token, resubmit or ResubmitPolicy())
        return driver.run(on_event or _ignore)
    finally:
        if token is not None:
            remove_token(token)
        if owner:
            ray.shutdown()


def _token(sweep_dir: Path | None, runs: list[_Run]) -> Token:
    """Write the driver's token into the sweep folder (the tasks' shared-filesystem check)."""
    folder = absolute(sweep_dir) if sweep_dir else sweep_folder(run.folder for run in runs)
    try:
        return write_token(folder)
    except OSError as error:
        reason = error.strerror or str(error)
        raise BackendError(
            f"cannot write the driver's token into {str(folder)!r}: {reason}"
        ) from None


def _init(ray: Any, address: str | None) -> None:
    init_ray(ray, address, BackendError)


def _absolute_run(run: RunLike) -> _Run:
    """``run`` with its folder and its spec's ``out`` absolute on the driver (a Ray worker's
    working folder is its own, on another node)."""
    folder, train = absolute(run.folder), run.spec.train
    out = str(absolute(train.out)) if train.out is not None else str(folder)
    spec = dataclasses.replace(run.spec, train=dataclasses.replace(train, out=out))
    return worker_run(run, spec, folder)


def _check_local_ray(ray: Any, threads: int, need: int) -> None:
    """Refuse tasks the local instance can never schedule (Ray would wait forever)."""
    resources = ray.cluster_resources()
    cpus, offered = resources.get("CPU", 0.0), resources.get("memory", 0.0)
    if threads > cpus:
        raise BackendError(f"a run asks for {threads} CPUs; this machine has {cpus:g} for Ray")
    if need > offered:
        raise BackendError(
            f"a run needs {need / 1e9:.1f} GB; the local Ray instance offers {offered / 1e9:.1f}"
        )


class _Driver:
    """Submits the runs' tasks, collects their reports, resubmits the tries that ask for it."""

    def __init__(
        self,
        ray: Any,
        runs: list[_Run],
        threads: int,
        needs: list[int],
        token: Token,
        policy: ResubmitPolicy,
    ) -> None:
        self.ray, self.runs, self.threads, self.needs = ray, runs, threads, needs
        self.token, self.policy = token, policy
        self.task = ray.remote(max_calls=1, max_retries=RAY_RETRIES)(_ray_task)
        self.log = _event_log(ray)
        self.taking: Any = None  # the reply of the event log's take(), while it is late
        self.refs: dict[Any, int] = {}  # a running or queued try -> its run's index
        self.waiting: list[tuple[float, int]] = []  # (when, index): a resubmission, a heap
        self.resubmits = [0] * len(runs)
        self.last: dict[int, TaskReport] = {}  # the latest try of each waiting run
        self.outcomes: dict[int, RunOutcome] = {}
        self.started: set[str] = set()

    def run(self, emit: EventHandler) -> list[RunOutcome]:
        for index in launch_order(self.runs):  # longest first, as the local pool starts them
            self._submit(index)
        with _StopRequests().installed() as stop:
            cancelled = 0
            while self.refs or (self.waiting and not stop.count):
                self._submit_due(bool(stop.count))
                ready = self._wait()
                self._take_events(emit)
                for ref in ready:
                    self._finished(self.refs.pop(ref), ref, bool(stop.count), emit)
                if stop.count > cancelled:  # queued tasks are dropped, running ones interrupted
                    cancelled = stop.count
                    for ref in self.refs:
                        with contextlib.suppress(Exception):
                            self.ray.cancel(ref, force=False)
        for _, index in self.waiting:  # stopped by the user while waiting to be resubmitted
            self.outcomes[index] = final_outcome(self.last[index], self.resubmits[index], True)
        self.ray.kill(self.log)
        return [self.outcomes[index] for index in range(len(self.runs))]

    def _submit(self, index: int) -> None:
        run, need = self.runs[index], self.needs[index]
        options = {"num_cpus": self.threads, "name": run.key, **({"memory": need} if need else {})}
        ref = self.task.options(**options).remote(run, self.threads, self.log, self.token)
        self.refs[ref] = index

    def _submit_due(self, stopping: bool) -> None:
        while self.waiting and not stopping and self.waiting[0][0] <= time.monotonic():
            self._submit(heapq.heappop(self.waiting)[1])

    def _wait(self) -> list[Any]:
        if not self.refs:  # only resubmissions to wait for
            time.sleep(POLL_S)
            return []
        ready, _ = self.ray.wait(list(self.refs), num_returns=1, timeout=POLL_S)
        return list(ready)

    def _take_events(self, emit: EventHandler) -> None:
        """Emit the tasks' started events. A late reply is kept for the next call: its events
        have left the actor already, so a busy machine delays them but loses none."""
        from ray.exceptions import GetTimeoutError

        try:
            if self.taking is None:
                self.taking = self.log.take.remote()
            events = self.ray.get(self.taking, timeout=EVENTS_WAIT_S)
        except GetTimeoutError:
            return
        except Exception:  # a display is not worth stopping for
            self.taking = None
            return
        self.taking = None
        for event in events:
            self.started.add(event.key)
            emit(event)

    def _finished(self, index: int, ref: Any, stopping: bool, emit: EventHandler) -> None:
        report = _ray_report(self.ray, ref, self.runs[index], self.started)
        delay = resubmit_delay(report, self.resubmits[index], stopping, self.policy)
        outcome = report.outcome
        if delay is not None:
            self.resubmits[index] += 1
            self.last[index] = report
            heapq.heappush(self.waiting, (time.monotonic() + delay, index))
            emit(RunEvent("finished", outcome.key, "pending", outcome.step))
            return
        outcome = self.outcomes[index] = final_outcome(report, self.resubmits[index], stopping)
        if outcome.status != "pending":
            emit(RunEvent("finished", outcome.key, outcome.status, outcome.step, outcome))


def _event_log(ray: Any) -> Any:
    """The event log actor, on the driver's node: it lives as long as the driver does."""
    from ray.util.scheduling_strategies import NodeAffinitySchedulingStrategy

    here = NodeAffinitySchedulingStrategy(ray.get_runtime_context().get_node_id(), soft=False)
    return ray.remote(num_cpus=0, scheduling_strategy=here)(_EventLog).remote()


class _EventLog:
    """A Ray actor that collects the tasks' started events until the driver takes them.

    Tasks call :meth:`add` without waiting for it: a task blocked in ``ray.get`` lends its
    CPUs back to Ray, which would then start more runs than there are CPUs.
    """

    def __init__(self) -> None:
        self.events: list[RunEvent] = []

    def add(self, event: RunEvent) -> None:
        self.events.append(event)

    def take(self) -> list[RunEvent]:
        events, self.events = self.events, []
        return events


def _ray_report(ray: Any, ref: Any, run: RunLike, started: set[str]) -> TaskReport:
    from ray.exceptions import RayError, TaskCancelledError

    try:
        report: TaskReport = ray.get(ref)
        return report
    except TaskCancelledError:  # cancelled while queued (or, rarely, before it returned)
        status: Status = "interrupted" if run.key in started else "pending"
        return TaskReport(RunOutcome(run.key, status, _resume_step(run.folder)))
    except RayError as error:  # its worker died, or could not run it (an import error, ...)
        cause = getattr(error, "cause", None) or error
        first = next((line for line in str(cause).splitlines() if line.strip()), "")
        error_line = f"{type(cause).__name__}: {first.strip()}"
        return TaskReport(RunOutcome(run.key, "failed", _resume_step(run.folder), error_line))


def _ray_task(run: _Run, threads: int, events: Any, token: Token) -> TaskReport:
    """One try of a run in a Ray worker process: check the sweep folder, then train."""
    node = _node_name()
    try:
        check_token(token, node)  # before the run folder is created
        lock = probe_lock(run.folder, node)
    except SharedFolderError as error:
        return TaskReport(RunOutcome(run.key, "failed", 0, _one_line(error), 0.0), "refused")
    if lock == "held":
        return TaskReport(RunOutcome(run.key, "pending", _resume_step(run.folder)), "locked")
    with contextlib.suppress(Exception):  # not awaited (see _EventLog); a display is not
        events.add.remote(RunEvent("started", run.key, "running", _resume_step(run.folder)))
    outcome = execute(run, threads)
    return TaskReport(outcome._replace(worker=_worker_info()))


def _node_name() -> str:
    """This node for a message: its host name, and its IP and Ray node id where known."""
    import ray

    parts = []
    with contextlib.suppress(Exception):
        parts.append(ray.util.get_node_ip_address())
    if ray.is_initialized():
        with contextlib.suppress(Exception):
            parts.append(f"Ray node {ray.get_runtime_context().get_node_id()[:12]}")
    return f"{socket.gethostname()} ({', '.join(parts)})" if parts else socket.gethostname()


def _worker_info() -> WorkerInfo:
    """This process, host and the CPUs Ray assigned to the task."""
    import ray

    cpus = ray.get_runtime_context().get_assigned_resources().get("CPU", 0.0)
    return WorkerInfo(os.getpid(), socket.gethostname(), float(cpus))
