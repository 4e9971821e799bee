"""A sweep on a two-node Ray cluster loses a run to preemption and a node to a crash, and
finishes in one command on the surviving node with the metrics of an uninterrupted sweep.

The cluster is Ray's own test cluster (``ray.cluster_utils.Cluster``) on this machine: a
head node and a worker node with 1 CPU each, so each node trains one run of the ``tiny``
sweep (2 settings × 2 seeds of Pendulum-v1, 300 steps, 32-wide networks) at a time. While
the sweep runs, a watcher

1. sends SIGTERM to a run training on the worker node once it has a checkpoint (what a
   preempted or drained node does): it checkpoints, reports ``interrupted``, and the driver
   resubmits it (it never sent a signal itself);
2. then kills the worker node (SIGKILL, no handler runs) while another run trains there
   with a checkpoint: Ray retries that task on the head node, which resumes the checkpoint.

The reference is the same sweep run uninterrupted by the local backend (the session's
``tiny_sweep``); every run's metrics.csv must equal it in all but the ``time_*`` columns.
Takes about a minute (each task starts a fresh worker process that imports torch), so
it is marked ``slow``: ``pytest -m slow`` runs it.
"""

from __future__ import annotations

import contextlib
import inspect
import logging
import os
import signal
import threading
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest

from rtrl.experiments import check_or_write_sweep_json, load_sweep
from rtrl.experiments.backends import RunEvent, _resume_step
from rtrl.experiments.ray_retry import ResubmitPolicy
from rtrl.experiments.sweep import SweepRun
from tests.training.runlib import metrics_without_time

ray = pytest.importorskip("ray")

STAGE_S = 300.0  # generous: two cores shared with other work
SWEEP_S = 900  # the whole sweep, or the test fails instead of hanging


def _ancestors(pid: int) -> Iterator[int]:
    while pid > 1:
        try:
            stat = Path(f"/proc/{pid}/stat").read_text()
        except OSError:
            return
        pid = int(stat.rsplit(")", 1)[1].split()[1])  # the field after the command name
        yield pid


def _pids(folder: Path) -> list[int]:
    """The processes of the run's tries so far (its train.log's started lines)."""
    log = folder / "train.log"
    lines = log.read_text().splitlines() if log.exists() else []
    return [int(line.rsplit("pid ", 1)[1].split(",")[0]) for line in lines if ": started " in line]


def _raylet(node: Any) -> int:
    return int(node.all_processes["raylet"][0].process.pid)


class NodeKiller(threading.Thread):
    """Preempts a run on ``node`` (SIGTERM), then kills ``node`` under another run; meanwhile
    notes the raylet (so the node) of every try, while the try's process lives."""

    def __init__(self, cluster: Any, head: int, node: Any, runs: list[SweepRun]) -> None:
        super().__init__(daemon=True)
        self.cluster, self.node, self.runs = cluster, node, runs
        self.raylets = {head: "head", _raylet(node): "worker"}
        self.tries: dict[int, str] = {}  # pid -> "head" or "worker"
        self.preempted: tuple[str, int] | None = None  # (key, pid)
        self.killed: tuple[str, int, int] | None = None  # (key, pid, resume step)
        self.error: str | None = None
        self.done = threading.Event()  # set by the test once the sweep has ended

    def run(self) -> None:
        try:
            key, pid = self._until(lambda: self._on_worker_at_a_checkpoint(exclude=()))
            self.preempted = key, pid
            os.kill(pid, signal.SIGTERM)
            log = next(run.folder for run in self.runs if run.key == key) / "train.log"
            self._until(lambda: "interrupted at step" in log.read_text())
            key, pid = self._until(lambda: self._on_worker_at_a_checkpoint(exclude=(pid,)))
            self.killed = key, pid, _resume_step(next(r.folder for r in self.runs if r.key == key))
            self.cluster.remove_node(self.node, allow_graceful=False)
            self._until(self.done.is_set, seconds=SWEEP_S)  # noting the tries to the end
        except Exception as error:  # reported by the test
            self.error = f"{type(error).__name__}: {error}"

    def _on_worker_at_a_checkpoint(self, exclude: tuple[int, ...]) -> tuple[str, int] | None:
        """A run training on the worker node with its checkpoint at step 100, not yet 200."""
        for run in self.runs:
            pids = _pids(run.folder)
            if not pids or pids[-1] in exclude or (run.folder / "finished.json").exists():
                continue
            if self.tries.get(pids[-1]) == "worker" and 100 <= _resume_step(run.folder) < 200:
                return run.key, pids[-1]
        return None

    def _note_tries(self) -> None:
        for run in self.runs:
            for pid in _pids(run.folder):
                if pid not in self.tries:
                    node = next(
                        (self.raylets[p] for p in _ancestors(pid) if p in self.raylets), None
                    )
                    if node is not None:  # None: not yet started under a raylet, or gone
                        self.tries[pid] = node

    def _until(self, condition: Any, seconds: float = STAGE_S) -> Any:
        deadline = time.monotonic() + seconds
        while True:
            self._note_tries()
            result = condition()
            if result:
                return result
            if time.monotonic() > deadline:
                raise TimeoutError(f"nothing happened in {seconds:.0f} s")
            time.sleep(0.02)


@contextlib.contextmanager
def deadline(seconds: int) -> Iterator[None]:
    def expired(signum: int, frame: Any) -> None:
        raise TimeoutError(f"the sweep took more than {seconds} s")

    previous = signal.signal(signal.SIGALRM, expired)
    signal.alarm(seconds)
    try:
        yield
    finally:
        signal.alarm(0)
        signal.signal(signal.SIGALRM, previous)


def two_node_cluster() -> Any:
    from ray.cluster_utils import Cluster

    options: dict[str, Any] = {}
    if "enable_token_auth" in inspect.signature(Cluster).parameters:  # Ray >= 2.5x
        options["enable_token_auth"] = False  # no ~/.ray/auth_token written for a test
    return Cluster(**options)


@pytest.mark.slow  # about a minute: it kept the default suite over 5 minutes
def test_a_sweep_survives_a_preempted_run_and_a_dead_node(tmp_path: Path, tiny_sweep: Path) -> None:
    out = tmp_path / "sweep"
    sweep = load_sweep("tiny")
    check_or_write_sweep_json(sweep, out)
    runs = sweep.runs(out)
    events: list[RunEvent] = []
    cluster = two_node_cluster()
    try:
        head = _raylet(cluster.add_node(num_cpus=1))  # where the driver (this process) runs
        worker = cluster.add_node(num_cpus=1)
        ray.init(address=cluster.address, log_to_driver=False, logging_level=logging.WARNING)
        killer = NodeKiller(cluster, head, worker, runs)
        killer.start()
        from rtrl.experiments.ray_backend import run_ray

        with deadline(SWEEP_S):
            outcomes = run_ray(
                runs,
                threads=1,
                memory=lambda run: 0,  # the nodes' memory is this machine's, twice
                on_event=events.append,
                resubmit=ResubmitPolicy(first_delay_s=1.0),
            )
        killer.done.set()
        killer.join(timeout=60)
    finally:
        ray.shutdown()
        cluster.shutdown()
    assert killer.error is None, killer.error
    assert killer.preempted is not None
    assert killer.killed is not None
    assert [(o.key, o.status) for o in outcomes] == [(r.key, "finished") for r in runs]
    # Every run's last try, the one that finished it, trained on the head node, the survivor.
    last_tries = {o.key: killer.tries.get(o.worker.pid if o.worker else 0) for o in outcomes}
    assert set(last_tries.values()) == {"head"}, (last_tries, killer.tries)

    def starts(key: str) -> list[int]:
        return [e.step for e in events if e.key == key and e.kind == "started"]

    preempted, preempted_pid = killer.preempted
    assert killer.tries[preempted_pid] == "worker"
    assert "interrupted at step" in (out / preempted / "train.log").read_text()
    assert ("finished", "pending") in [(e.kind, e.status) for e in events if e.key == preempted]
    assert starts(preempted)[0] == 0
    assert starts(preempted)[1] >= 100  # resubmitted by the driver, resumed its checkpoint
    crashed, crashed_pid, step_at_crash = killer.killed
    assert killer.tries[crashed_pid] == "worker"
    assert len(starts(crashed)) >= 2
    assert starts(crashed)[-1] >= step_at_crash >= 100  # retried by Ray, resumed its checkpoint
    for run in runs:  # the same metrics as the uninterrupted sweep, row for row
        mine = metrics_without_time(run.folder / "metrics.csv")
        assert mine == metrics_without_time(tiny_sweep / run.key / "metrics.csv"), run.key
    assert not (out / ".ray-tokens").exists()  # the driver removed its token
