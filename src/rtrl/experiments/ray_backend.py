"""The Ray backend of sweeps: each run a Ray task on a cluster or a local Ray instance.

Ray's public task API only (``ray.init``, ``ray.remote(...).options(num_cpus=, memory=)``,
``ray.wait``, ``ray.cancel``): no scheduler, transport or worker protocol of rtrl's own.
Each task runs :func:`rtrl.experiments.backends.execute` in a fresh worker process. Ray is
an optional extra (``pip install 'rtrl[ray]'``); this module imports it only when called.
"""

from __future__ import annotations

import contextlib
import logging
import os
import socket
from collections.abc import Callable, Sequence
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
)


def run_ray(
    runs: Sequence[RunLike],
    threads: int,
    address: str | None = None,
    memory: Callable[[RunLike], int] | None = None,
    on_event: EventHandler | None = None,
) -> list[RunOutcome]:
    """Train each run as a Ray task; the outcomes in the runs' order.

    ``address``: None starts a local Ray instance (or joins ``RAY_ADDRESS``); "auto" or
    "host:port" joins a running cluster; if Ray is initialised already it is used as is.
    Each task asks for ``num_cpus=threads`` and ``memory=memory(run)`` (default
    :func:`run_memory_bytes`; 0: no request), runs in a fresh worker process
    (``max_calls=1``), and is retried twice if its worker dies (a lost node, Ray's
    out-of-memory killer), each time resuming from the run's last checkpoint.

    Runs write to their folders directly: every node must see the sweep folder at the same
    path (a filesystem shared by the nodes: NFS, Lustre, ...; ``flock`` must work on it)
    and import rtrl, the envs' packages and any ``module:Env`` module (install them on
    every node, or submit the driver as a Ray job with a runtime environment: ``ray job
    submit --working-dir . -- rtrl sweep ... --backend ray --address auto``). Without a
    shared filesystem, run the local backend on each machine with a disjoint part of the
    sweep (``--settings``/``--envs``/``--seeds``) and the same ``--out``, then gather the
    run folders onto one machine with ``rsync -a`` (parts never share a folder).

    Stopping: a SIGINT/SIGTERM cancels the queued tasks (``pending``) and interrupts the
    running ones (``ray.cancel(force=False)`` runs train's SIGINT handler in the task:
    checkpoint and stop; a second signal stops them at once).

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
    owner = not ray.is_initialized()
    if owner:
        try:  # no dashboard for a local instance (and its package is an extra of ray)
            dashboard = False if address is None else None
            ray.init(
                address=address,
                include_dashboard=dashboard,
                log_to_driver=False,  # each run's output is in its train.log
                logging_level=logging.WARNING,
            )
        except (ConnectionError, RuntimeError, ValueError) as error:
            where = f"join Ray at {address!r}" if address else "start a local Ray instance"
            raise BackendError(f"cannot {where}: {_one_line(error)}") from None
    try:
        needs = [(memory or run_memory_bytes)(run) for run in runs]
        if owner and address is None and "RAY_ADDRESS" not in os.environ:
            _check_local_ray(ray, threads, max(needs, default=0))
        return _ray_sweep(ray, runs, threads, needs, on_event or _ignore)
    finally:
        if owner:
            ray.shutdown()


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


def _ray_sweep(
    ray: Any, runs: Sequence[RunLike], threads: int, needs: list[int], emit: EventHandler
) -> list[RunOutcome]:
    log = ray.remote(num_cpus=0)(_EventLog).remote()
    task = ray.remote(max_calls=1, max_retries=2)(_ray_task)
    refs = {}
    for index, (run, need) in enumerate(zip(runs, needs, strict=True)):
        options = {"num_cpus": threads, "name": run.key, **({"memory": need} if need else {})}
        ref = task.options(**options).remote(_Run(run.key, run.spec, run.folder), threads, log)
        refs[ref] = index
    started: set[str] = set()
    outcomes: dict[int, RunOutcome] = {}
    with _StopRequests().installed() as stop:
        cancelled = 0
        while refs:
            ready, _ = ray.wait(list(refs), num_returns=1, timeout=POLL_S)
            with contextlib.suppress(Exception):  # a display is not worth stopping for
                for event in ray.get(log.take.remote(), timeout=10.0):
                    started.add(event.key)
                    emit(event)
            for ref in ready:
                index = refs.pop(ref)
                outcome = outcomes[index] = _ray_outcome(ray, ref, runs[index], started)
                if outcome.status != "pending":
                    emit(RunEvent("finished", outcome.key, outcome.status, outcome.step, outcome))
            if stop.count > cancelled:  # queued tasks are dropped, running ones interrupted
                cancelled = stop.count
                for ref in refs:
                    with contextlib.suppress(Exception):
                        ray.cancel(ref, force=False)
    ray.kill(log)
    return [outcomes[index] for index in range(len(runs))]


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


def _ray_outcome(ray: Any, ref: Any, run: RunLike, started: set[str]) -> RunOutcome:
    from ray.exceptions import RayError, TaskCancelledError

    try:
        outcome: RunOutcome = ray.get(ref)
        return outcome
    except TaskCancelledError:  # cancelled while queued (or, rarely, before it returned)
        status: Status = "interrupted" if run.key in started else "pending"
        return RunOutcome(run.key, status, _resume_step(run.folder))
    except RayError as error:  # its worker died, or could not run it (an import error, ...)
        cause = getattr(error, "cause", None) or error
        first = next((line for line in str(cause).splitlines() if line.strip()), "")
        error_line = f"{type(cause).__name__}: {first.strip()}"
        return RunOutcome(run.key, "failed", _resume_step(run.folder), error_line)


def _ray_task(run: _Run, threads: int, events: Any) -> RunOutcome:
    """One run in a Ray worker process; the outcome records the CPUs Ray assigned."""
    import ray

    with contextlib.suppress(Exception):  # not awaited (see _EventLog); a display is not
        events.add.remote(RunEvent("started", run.key, "running", _resume_step(run.folder)))
    outcome = execute(run, threads)
    cpus = ray.get_runtime_context().get_assigned_resources().get("CPU", 0.0)
    return outcome._replace(worker=WorkerInfo(os.getpid(), socket.gethostname(), float(cpus)))
