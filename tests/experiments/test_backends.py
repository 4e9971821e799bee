"""Sweep backends: a local process pool and Ray tasks running tiny Pendulum sweeps.

The reference sweep (2 settings × 2 seeds, 400 steps, 2 workers) runs once per module; the
interrupted-and-resumed sweeps are compared with it, metric by metric (all but ``time_*``).
"""

from __future__ import annotations

import contextlib
import csv
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import pytest

from rtrl import resources
from rtrl.experiments import backends, ray_backend
from rtrl.experiments.backends import RunEvent, RunOutcome, default_workers, execute, run_local
from rtrl.experiments.sweep import SweepRun
from rtrl.training.spec import RunSpec, buffer_bytes
from tests.training.runlib import checkpoint_steps, metrics_without_time, tiny_spec

ROOT = Path(__file__).resolve().parents[2]
STEPS = 400  # checkpoints at 170, 340 and 400
FAILING = "tests.experiments.failing_env:Failing-v0"
CRASHING = "tests.experiments.failing_env:Crashing-v0"


Run = SweepRun  # what the sweep data model gives a backend


def tiny_runs(
    root: Path,
    settings: tuple[str, ...] = ("sac", "rtac"),
    seeds: tuple[int, ...] = (0, 1),
    env: str = "Pendulum-v1",
    steps: int = STEPS,
) -> list[Run]:
    """The tiny run (tests/training/runlib.py) for each setting (an agent) and seed."""
    runs = []
    for agent in settings:
        for seed in seeds:
            name = env.rsplit(":", 1)[-1]
            folder = root / agent / name / f"s{seed}"
            spec = tiny_spec(folder, agent, env=env, steps=steps, seed=seed)
            runs.append(Run(agent, name, seed, spec, folder))
    return runs


@pytest.fixture(scope="module")
def reference(tmp_path_factory: pytest.TempPathFactory) -> tuple[list[Run], list[Any]]:
    """The uninterrupted tiny sweep, its outcomes and its events."""
    runs = tiny_runs(tmp_path_factory.mktemp("reference"))
    events: list[RunEvent] = []
    outcomes = run_local(runs, workers=2, threads=1, on_event=events.append)
    return runs, [outcomes, events]


def test_a_local_sweep_trains_every_run_in_its_own_process(reference: Any) -> None:
    runs, (outcomes, events) = reference
    assert [o.key for o in outcomes] == [r.key for r in runs]
    assert [(o.status, o.step, o.error) for o in outcomes] == [("finished", STEPS, None)] * 4
    pids = {o.worker.pid for o in outcomes}
    assert len(pids) == 4
    assert os.getpid() not in pids
    assert {o.worker.cpus for o in outcomes} == {1.0}
    for run in runs:
        assert (run.folder / "metrics.csv").exists()
        assert checkpoint_steps(run.folder)[-1] == STEPS
        assert f"{run.key}: finished at step {STEPS}" in (run.folder / "train.log").read_text()
        kinds = [(e.kind, e.status, e.step) for e in events if e.key == run.key]
        assert kinds == [("started", "running", 0), ("finished", "finished", STEPS)]
    # seed-major among runs of about one cost: both settings' seed 0 start first
    started = [event.key for event in events if event.kind == "started"]
    assert sorted(started[:2]) == ["rtac/Pendulum-v1/s0", "sac/Pendulum-v1/s0"]


# 12 s; skipping finished runs is also tested by tests/cli/test_sweep.py's tiny sweep
@pytest.mark.slow
def test_a_finished_sweep_run_again_skips_every_run(reference: Any) -> None:
    runs = reference[0][:2]
    outcomes = run_local(runs, workers=2, threads=1)
    assert [(o.key, o.status, o.step) for o in outcomes] == [
        (r.key, "already finished", STEPS) for r in runs
    ]


def test_failing_and_crashing_runs_are_reported_while_the_others_finish(tmp_path: Path) -> None:
    runs = [
        *tiny_runs(tmp_path, ("sac",), (0,), env=FAILING),
        *tiny_runs(tmp_path, ("sac",), (0,), env=CRASHING),
        *tiny_runs(tmp_path, ("sac",), (0,), steps=200),
    ]
    runs[2].folder.mkdir(parents=True)
    (runs[2].folder / "failed.json").write_text('{"error": "an earlier try"}')  # stale
    failing, crashing, good = run_local(runs, workers=2, threads=2)
    marker = [json.loads((run.folder / "failed.json").read_text()) for run in runs[:2]]
    assert marker == [{"error": failing.error}, {"error": "its process killed by SIGKILL"}]
    assert not (runs[2].folder / "failed.json").exists()  # a finished run keeps none
    assert failing == failing._replace(
        status="failed", step=0, error="RuntimeError: the pendulum broke at step 50"
    )
    log = (runs[0].folder / "train.log").read_text()
    assert "Traceback (most recent call last)" in log
    assert "failed at step 0" in log
    assert (crashing.status, crashing.step) == ("failed", 0)
    assert crashing.error == "its process killed by SIGKILL"
    assert (good.status, good.step) == ("finished", 200)
    with open(runs[2].folder / "metrics.csv", newline="") as handle:
        rows = [row for row in csv.DictReader(handle) if row["phase"] == "train"]
    assert {row["time_threads"] for row in rows} == {"2"}  # the spec's 1 replaced


def test_execute_reports_a_failure_and_gives_the_process_its_output_back(
    tmp_path: Path, capfd: pytest.CaptureFixture[str]
) -> None:
    (run,) = tiny_runs(tmp_path, ("sac",), (0,), env=FAILING)
    outcome = execute(run, threads=1)
    print("after the run")
    os.write(2, b"fd 2 after the run\n")
    assert (outcome.status, outcome.error) == (
        "failed",
        "RuntimeError: the pendulum broke at step 50",
    )
    assert outcome.worker is not None
    assert outcome.worker.pid == os.getpid()
    captured = capfd.readouterr()
    assert "after the run" in captured.out
    assert "fd 2 after the run" in captured.err
    assert "Traceback" not in captured.err
    assert "RuntimeError: the pendulum broke" in (run.folder / "train.log").read_text()


SWEEP_SCRIPT = """
import json, sys
from pathlib import Path
from rtrl.experiments import backends, ray_backend
from tests.experiments.test_backends import tiny_runs
runs = tiny_runs(Path(sys.argv[1]))
if sys.argv[2] == "ray":
    outcomes = ray_backend.run_ray(runs, threads=1)
else:
    outcomes = backends.run_local(runs, workers=2, threads=1)
print(json.dumps([[o.key, o.status, o.step] for o in outcomes]))
sys.exit(130 if any(o.status in ("interrupted", "pending") for o in outcomes) else 0)
"""


def start_script(script: str, *args: str, **env: str) -> subprocess.Popen[str]:
    """``python -c script args`` from the repository root (``tests`` importable), with
    ``env`` added to this process's environment; stdout and stderr piped."""
    return subprocess.Popen(
        [sys.executable, "-c", script, *args],
        cwd=ROOT,
        env={**os.environ, "PYTHONPATH": str(ROOT), **env},
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )


def interrupted_sweep(root: Path, backend: str) -> list[list[Any]]:
    """Run the tiny sweep in a subprocess, SIGINT it once a run has a checkpoint, and
    return its outcomes (key, status, step)."""
    process = start_script(SWEEP_SCRIPT, str(root), backend)
    try:
        deadline = time.monotonic() + 120
        while not any(root.glob("*/*/*/checkpoint/step-*/state.pt")):
            assert process.poll() is None, process.communicate()
            assert time.monotonic() < deadline, "no checkpoint appeared"
            time.sleep(0.05)
        process.send_signal(signal.SIGINT)
        out, err = process.communicate(timeout=120)
    finally:  # the sweep catches SIGTERM (to checkpoint), so a hung one is killed
        if process.poll() is None:
            process.kill()
            process.communicate()
    assert process.returncode == 130, err
    return json.loads(out.strip().splitlines()[-1])


def check_resumes_to_the_reference(
    root: Path, stopped: list[list[Any]], reference: Any, workers: int, threads: int = 1
) -> None:
    runs, _ = reference
    assert {status for _, status, _ in stopped} <= {"interrupted", "pending", "finished"}
    # the run that had checkpointed at 170 when the signal came checkpointed where it stopped
    assert any(status == "interrupted" and 170 < step < STEPS for _, status, step in stopped)
    resumed = tiny_runs(root)
    for (key, status, step), run in zip(stopped, resumed, strict=True):
        assert key == run.key
        if status == "interrupted":  # 0: stopped before its first checkpoint
            assert step == ([0, *checkpoint_steps(run.folder)])[-1]
    outcomes = run_local(resumed, workers=workers, threads=threads)
    assert {o.status for o in outcomes} <= {"finished", "already finished"}
    for run, done in zip(runs, resumed, strict=True):
        expected = metrics_without_time(run.folder / "metrics.csv")
        assert metrics_without_time(done.folder / "metrics.csv") == expected, run.key


# 27 s; SIGINT forwarding is also tested by test_a_third_signal_kills_a_run_deaf_to_the
# _first_two, exact resumes by tests/training/test_resume.py
@pytest.mark.slow
def test_a_local_sweep_stopped_by_sigint_resumes_to_the_uninterrupted_metrics(
    tmp_path: Path, reference: Any
) -> None:
    stopped = interrupted_sweep(tmp_path, "local")
    assert "pending" in {status for _, status, _ in stopped}  # 2 workers, 4 runs
    check_resumes_to_the_reference(tmp_path, stopped, reference, workers=4)


def test_default_workers_takes_as_many_as_cores_and_memory_allow(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    runs: list[Any] = [object()] * 8
    gb = 10**9

    def sizing(cores: int, memory: int | None, runs: list[Any] = runs) -> tuple[int, int]:
        return default_workers(runs, cores, memory, per_run_bytes=lambda run: 3 * gb)

    assert sizing(16, 10 * gb) == (3, 5)  # memory: 10 // 3 workers, 16 // 3 threads each
    assert sizing(4, 100 * gb) == (4, 1)  # cores
    assert sizing(16, 100 * gb, runs[:2]) == (2, 8)  # runs
    assert sizing(16, 2 * gb) == (1, 16)  # not even one fits: one at a time
    monkeypatch.setattr(backends, "usable_cores", lambda: 6)
    monkeypatch.setattr(resources, "available_memory_bytes", lambda: None)  # unknown: no limit
    assert default_workers(runs, per_run_bytes=lambda run: 3 * gb) == (6, 1)


def test_default_workers_fit_a_containers_cgroup_limits_not_the_host(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """A pod of 4 CPUs and 16 GB on a 64-core host with 256 GB available: 4 workers, and
    with 3 GB runs, 16 GB // 3 GB = 5 would fit the memory, so the cores decide."""
    files = {
        "proc/self/cgroup": "0::/\n",
        "proc/meminfo": f"MemAvailable: {256 * 10**6} kB\n",
        "sys/fs/cgroup/cpu.max": "400000 100000\n",
        "sys/fs/cgroup/memory.max": f"{16 * 10**9}\n",
        "sys/fs/cgroup/memory.current": "0\n",
    }
    for name, text in files.items():
        (tmp_path / name).parent.mkdir(parents=True, exist_ok=True)
        (tmp_path / name).write_text(text)
    monkeypatch.setattr(resources, "SYSTEM_ROOT", tmp_path)
    monkeypatch.setattr(os, "cpu_count", lambda: 64)
    monkeypatch.setattr(os, "sched_getaffinity", lambda pid: set(range(64)))
    runs: list[Any] = [object()] * 64
    assert backends.usable_cores() == 4
    assert default_workers(runs, per_run_bytes=lambda run: 3 * 10**9) == (4, 1)
    assert default_workers(runs, per_run_bytes=lambda run: 6 * 10**9) == (2, 2)  # memory


def test_run_memory_bytes_is_the_buffer_plus_overhead_measured_once_per_env(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    runs = tiny_runs(tmp_path)
    expected = buffer_bytes(runs[0].spec) + backends.RUN_OVERHEAD_BYTES
    calls: list[RunSpec] = []
    monkeypatch.setattr(backends, "_BUFFER_BYTES", {})
    monkeypatch.setattr(backends, "buffer_bytes", lambda spec: calls.append(spec) or 1000)
    assert [backends.run_memory_bytes(run) for run in runs] == [
        1000 + backends.RUN_OVERHEAD_BYTES
    ] * 4
    assert len(calls) == 1  # one env, one capacity
    monkeypatch.undo()
    assert backends.run_memory_bytes(runs[0]) == expected


def test_the_ray_backend_without_ray_says_how_to_install_it(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    monkeypatch.setitem(sys.modules, "ray", None)  # import ray raises ImportError
    with pytest.raises(backends.RayNotInstalled, match=r"pip install 'rtrl\[ray\]'"):
        ray_backend.run_ray([], threads=1)


def test_a_local_ray_instance_too_small_for_a_run_is_refused_up_front() -> None:
    class Ray:  # a local instance with 2 CPUs and 4 GB for tasks
        @staticmethod
        def cluster_resources() -> dict[str, float]:
            return {"CPU": 2.0, "memory": 4e9}

    ray_backend._check_local_ray(Ray, threads=2, need=4 * 10**9)  # fits exactly
    with pytest.raises(backends.BackendError, match="asks for 3 CPUs; this machine has 2"):
        ray_backend._check_local_ray(Ray, threads=3, need=10**9)
    with pytest.raises(backends.BackendError, match=r"needs 5.0 GB; .* offers 4.0"):
        ray_backend._check_local_ray(Ray, threads=1, need=5 * 10**9)


@pytest.mark.slow
def test_ray_runs_each_run_as_a_task_with_its_cpus(tmp_path: Path) -> None:
    pytest.importorskip("ray")
    runs = [
        *tiny_runs(tmp_path, ("sac",), (0, 1), steps=200),
        *tiny_runs(tmp_path, ("sac",), (0,), env=FAILING),
        *tiny_runs(tmp_path, ("sac",), (0,), env=CRASHING),
    ]
    events: list[RunEvent] = []
    outcomes: list[RunOutcome] = ray_backend.run_ray(runs, threads=2, on_event=events.append)
    first, second, failing, crashing = outcomes
    assert [(o.status, o.step) for o in (first, second)] == [("finished", 200)] * 2
    assert failing.error == "RuntimeError: the pendulum broke at step 50"
    assert (crashing.status, crashing.worker) == ("failed", None)
    assert crashing.error is not None
    assert crashing.error.startswith("WorkerCrashedError"), crashing.error
    workers = [o.worker for o in outcomes[:3]]
    assert all(w is not None and w.cpus == 2.0 for w in workers)  # Ray's assigned CPU
    pids = {w.pid for w in workers if w is not None}
    assert len(pids) == 3  # a fresh worker process per run
    assert os.getpid() not in pids
    for run in runs[:3]:
        kinds = [e.kind for e in events if e.key == run.key]
        assert kinds == ["started", "finished"]


@pytest.mark.slow
def test_a_ray_sweep_stopped_by_sigint_resumes_to_the_uninterrupted_metrics(
    tmp_path: Path, reference: Any
) -> None:
    pytest.importorskip("ray")
    stopped = interrupted_sweep(tmp_path, "ray")
    check_resumes_to_the_reference(tmp_path, stopped, reference, workers=1, threads=2)


HANG_SCRIPT = """
import json, sys
from pathlib import Path
from rtrl.experiments import backends
from tests.experiments.test_backends import tiny_runs
runs = tiny_runs(Path(sys.argv[1]), ("sac",), (0,), env="tests.experiments.failing_env:Hanging-v0")
outcomes = backends.run_local(runs, workers=1, threads=1)
print(json.dumps([[o.key, o.status, o.error] for o in outcomes]))
"""


def test_a_third_signal_kills_a_run_deaf_to_the_first_two(tmp_path: Path) -> None:
    hang = tmp_path / "hanging"
    process = start_script(HANG_SCRIPT, str(tmp_path / "sweep"), RTRL_TEST_HANG_FILE=str(hang))
    try:
        deadline = time.monotonic() + 120
        while not hang.exists():  # the run is in its step, SIGINT and SIGTERM blocked
            assert process.poll() is None, process.communicate()
            assert time.monotonic() < deadline, "the run never reached its hanging step"
            time.sleep(0.05)
        for _ in range(3):
            process.send_signal(signal.SIGINT)
            time.sleep(0.5)
        out, err = process.communicate(timeout=60)
    finally:
        if process.poll() is None:
            process.kill()
        if hang.exists():  # never leave the deaf run behind, whatever happened
            with contextlib.suppress(ProcessLookupError, ValueError):
                os.kill(int(hang.read_text()), signal.SIGKILL)
    [[key, status, error]] = json.loads(out.strip().splitlines()[-1])
    assert (key, status) == ("sac/Hanging-v0/s0", "interrupted"), err
    assert error == "its process killed by SIGKILL"


def test_a_diverged_run_is_reported_diverged_and_not_trained_again(tmp_path: Path) -> None:
    from tests.training.test_divergence import make_spec

    spec = make_spec(tmp_path, "obs", float("nan"), calm=300)
    run = Run("sac", "BlowUp", 0, spec, tmp_path / "run")
    outcome = execute(run, threads=1)
    assert outcome.status == "diverged"
    assert "non-finite observation at env step 301" in (outcome.error or "")
    assert (run.folder / "diverged.json").is_file()
    assert not (run.folder / "failed.json").exists()  # an outcome, not a failure
    log = (run.folder / "train.log").read_text()
    again = execute(run, threads=1)  # the sweep run again: an outcome, as finished is
    assert again.status == "diverged"
    assert "diverged at env step 300" in (again.error or "")
    assert (run.folder / "train.log").read_text() == log  # nothing was started
