"""``rtrl sweep``: dry runs, a tiny sweep end to end, failures reported with a rerun
command, refused definitions, the Ray extra's message, a larger --steps, --drop-buffers."""

from __future__ import annotations

import json
import sys
from pathlib import Path
from typing import Any

import pytest

from tests.cli_runner import run_rtrl
from tests.training.runlib import metrics_without_time

FAILING = "tests.experiments.failing_env:Failing-v0"

#: Two settings on Pendulum, one of them on an env whose 50th step raises.
SWEEP_TOML = f"""
name = "mixed"
description = "one good setting, one on a failing env"
envs = ["Pendulum-v1", "{FAILING}"]
seeds = [0]
steps = 150
[train]
start_training = 60
eval_every = 150
eval_episodes = 1
log_every = 50
checkpoint_every = 100
buffer_capacity = 1000
[[settings]]
label = "sac"
agent = "sac"
[settings.overrides]
hidden_sizes = [16, 16]
batch_size = 16
"""


def test_a_dry_run_lists_the_runs_and_their_cost_without_writing(tmp_path: Path) -> None:
    out = tmp_path / "sweep"
    result = run_rtrl("sweep", "paper-fig1", "--out", str(out), "--dry-run", "--seeds", "0", "1")
    assert result.returncode == 0, result.stderr
    lines = result.stdout.splitlines()
    assert lines[0] == "sweep paper-fig1: 24 runs, 1,000,000 steps each (local)"
    assert sum("/s0 " in line or "/s1 " in line for line in lines) == 24
    assert "sac-e/Hopper-v5/s0" in result.stdout
    assert "sac-rtmdp/Reacher-v5/s1" in result.stdout
    assert lines[-1].startswith("estimated cost: ")
    assert not out.exists()


@pytest.mark.slow  # 23 s; skipping finished runs is also in tests/experiments/test_backends.py
def test_a_tiny_sweep_runs_and_the_same_command_skips_its_finished_runs(tmp_path: Path) -> None:
    out = tmp_path / "tiny"
    first = run_rtrl("sweep", "tiny", "--out", str(out), "--workers", "2", "--threads", "1")
    assert first.returncode == 0, first.stderr
    assert "sweep: 4 finished, 0 diverged, 0 failed" in first.stdout
    grid = json.loads((out / "sweep.json").read_text())
    runs = sorted(p.parent.relative_to(out).as_posix() for p in out.glob("*/*/*/finished.json"))
    assert runs == [
        "rtac/Pendulum-v1/s0",
        "rtac/Pendulum-v1/s1",
        "sac-e/Pendulum-v1/s0",
        "sac-e/Pendulum-v1/s1",
    ]
    assert grid["name"] == "tiny"
    rows = metrics_without_time(out / "sac-e" / "Pendulum-v1" / "s1" / "metrics.csv")
    assert rows[-1]["phase"] == "eval"
    config = json.loads((out / "sac-e" / "Pendulum-v1" / "s1" / "config.json").read_text())
    assert (config["env"]["real_time"], config["train"]["seed"]) == (False, 1)
    assert "finished" in (out / "rtac" / "Pendulum-v1" / "s0" / "train.log").read_text()
    again = run_rtrl("sweep", "tiny", "--out", str(out), "--seeds", "1")
    assert again.returncode == 0, again.stderr
    assert "sweep: 2 finished, 0 diverged, 0 failed" in again.stdout


# 20 s; failure reports are also tested by tests/experiments/test_backends.py
@pytest.mark.slow
def test_a_failing_run_is_reported_with_the_command_that_reruns_it(tmp_path: Path) -> None:
    definition = tmp_path / "mixed.toml"
    definition.write_text(SWEEP_TOML)
    out = tmp_path / "mixed"
    result = run_rtrl("sweep", str(definition), "--out", str(out), "--workers", "2")
    assert result.returncode == 1
    assert "sweep: 1 finished, 0 diverged, 1 failed" in result.stdout
    failed = "sac/tests.experiments.failing_env-Failing-v0/s0"
    assert f"failed {failed}: RuntimeError: the pendulum broke at step 50" in result.stderr
    rerun = f"rtrl sweep {definition} --out {out} --settings sac --envs {FAILING} --seeds 0"
    assert f"rerun: {rerun}" in result.stderr
    assert (out / "sac" / "Pendulum-v1" / "s0" / "finished.json").exists()
    assert "Traceback" in (out / failed / "train.log").read_text()


# 10 s; the refusals are tested without runs in tests/experiments/test_sweep.py
@pytest.mark.slow
def test_a_changed_definition_on_an_existing_folder_is_refused(tmp_path: Path) -> None:
    definition = tmp_path / "mixed.toml"
    definition.write_text(SWEEP_TOML.replace(f', "{FAILING}"', ""))
    out = tmp_path / "mixed"
    assert run_rtrl("sweep", str(definition), "--out", str(out), "--dry-run").returncode == 0
    assert run_rtrl("sweep", str(definition), "--out", str(out), "--steps", "60").returncode == 0
    definition.write_text(definition.read_text().replace("batch_size = 16", "batch_size = 8"))
    refused = run_rtrl("sweep", str(definition), "--out", str(out), "--steps", "60")
    assert refused.returncode == 2
    assert refused.stderr.count("\n") == 1
    assert "'sac'" in refused.stderr


def test_unknown_presets_and_narrowing_names_are_one_line_errors(tmp_path: Path) -> None:
    unknown = run_rtrl("sweep", "paper-fig9", "--out", str(tmp_path / "x"), "--dry-run")
    assert unknown.returncode == 2
    assert "paper-fig1" in unknown.stderr  # the valid names are listed
    narrowed = run_rtrl("sweep", "tiny", "--out", str(tmp_path / "x"), "--envs", "Hopper-v5")
    assert narrowed.returncode == 2
    assert "Hopper-v5" in narrowed.stderr
    assert narrowed.stderr.count("\n") == 1


def test_the_ray_backend_without_ray_says_how_to_install_it(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setitem(sys.modules, "ray", None)  # import ray raises ImportError
    result = run_rtrl("sweep", "tiny", "--out", str(tmp_path / "t"), "--backend", "ray")
    assert result.returncode == 2
    assert "pip install 'rtrl[ray]'" in result.stderr


def test_the_status_counts_runs_and_reads_their_progress_from_the_folders(tmp_path: Path) -> None:
    import io

    from rtrl.cli.sweep_status import SweepStatus, last_step
    from rtrl.experiments import load_sweep
    from rtrl.experiments.backends import RunEvent

    runs = load_sweep("tiny").runs(tmp_path)
    metrics = runs[0].folder / "metrics.csv"
    metrics.parent.mkdir(parents=True)
    metrics.write_text("step,phase\n100,train\n200,train\n250,tra")  # a row being written
    assert last_step(metrics) == 200
    assert last_step(tmp_path / "none.csv") == 0
    stream = io.StringIO()
    status = SweepStatus(runs, "local: 2 workers × 1 threads", stream=stream)
    try:
        status.event(RunEvent("started", runs[0].key, "running", 200))
        status.event(RunEvent("started", runs[1].key, "running", 0))
        status.event(RunEvent("finished", runs[1].key, "failed", 40))
        status.event(RunEvent("finished", runs[2].key, "already finished", 300))
        assert status.counts() == {
            "finished": 1,
            "running": 1,
            "diverged": 0,
            "failed": 1,
            "interrupted": 0,
            "pending": 1,
        }
        line = status.line()
        assert line.startswith("sweep (local: 2 workers × 1 threads): 1 finished, 1 running, ")
        # 200 read from the folder, 40 of the failed run, 300 of the finished one
        assert "540/1,200 steps" in line
        assert line.endswith("ETA ?")  # no rate measured yet
    finally:
        status.close()


def test_an_unusable_sweep_folder_is_a_one_line_error(tmp_path: Path) -> None:
    (tmp_path / "afile").write_text("")
    result = run_rtrl("sweep", "tiny", "--out", str(tmp_path / "afile" / "x"))
    assert result.returncode == 2
    assert "cannot use" in result.stderr
    assert result.stderr.count("\n") == 1


#: One env, one seed, two settings: one keeps its buffer when it finishes, one drops it.
EXTEND_TOML = """
name = "extend"
envs = ["Pendulum-v1"]
seeds = [0]
steps = 150
[train]
start_training = 60
eval_every = 150
eval_episodes = 1
eval_at_start = false
log_every = 50
checkpoint_every = 100
buffer_capacity = 1000
[[settings]]
label = "keep"
agent = "sac"
[settings.overrides]
hidden_sizes = [16, 16]
batch_size = 16
[[settings]]
label = "drop"
agent = "sac"
[settings.overrides]
hidden_sizes = [16, 16]
batch_size = 16
drop_buffer = true
"""


@pytest.fixture
def in_process(monkeypatch: pytest.MonkeyPatch) -> None:
    """The local backend runs each run in this process, one after the other (the pool
    itself is tested in tests/experiments)."""
    from rtrl.experiments import backends

    def run_local(runs: Any, workers: int, threads: int, on_event: Any = None) -> list[Any]:
        return [backends.execute(run, threads=1) for run in runs]

    monkeypatch.setattr(backends, "run_local", run_local)


def finished_steps(out: Path) -> dict[str, int]:
    return {
        path.parent.relative_to(out).parts[0]: json.loads(path.read_text())["steps"]
        for path in out.glob("*/*/*/finished.json")
    }


def test_a_larger_steps_extends_the_sweep_and_a_dropped_buffer_says_how_on(
    tmp_path: Path, in_process: None
) -> None:
    definition = tmp_path / "extend.toml"
    definition.write_text(EXTEND_TOML)
    sweep = ["sweep", str(definition), "--out", str(tmp_path / "out")]
    out = tmp_path / "out"
    assert run_rtrl(*sweep).returncode == 0
    assert finished_steps(out) == {"keep": 150, "drop": 150}
    refused = run_rtrl(*sweep, "--steps", "300")
    assert refused.returncode == 2
    assert refused.stderr.count("\n") == 1
    assert "1 run of this sweep would continue from a checkpoint whose replay buffer was " \
        "dropped (drop/Pendulum-v1/s0)" in refused.stderr  # fmt: skip
    assert "pass --from-empty-buffer" in refused.stderr
    extended = run_rtrl(*sweep, "--steps", "300", "--settings", "keep")
    assert extended.returncode == 0, extended.stderr
    assert finished_steps(out) == {"keep": 300, "drop": 150}
    assert json.loads((out / "sweep.json").read_text())["steps"] == 300
    rows = metrics_without_time(out / "keep" / "Pendulum-v1" / "s0" / "metrics.csv")
    assert [row["step"] for row in rows if row["phase"] == "eval"] == ["150", "300"]
    forced = run_rtrl(*sweep, "--steps", "300", "--from-empty-buffer")
    assert forced.returncode == 0, forced.stderr
    assert finished_steps(out) == {"keep": 300, "drop": 300}
    shorter = run_rtrl(*sweep)  # the definition's 150 steps: the folder's runs have 300
    assert shorter.returncode == 2
    assert "steps 300 -> 150 (runs are extended, never shortened: pass --steps 300" in (
        shorter.stderr
    )


def test_drop_buffers_frees_the_runs_that_did_not_finish_and_says_how_much(
    tmp_path: Path, in_process: None
) -> None:
    definition = tmp_path / "extend.toml"
    definition.write_text(EXTEND_TOML.replace("seeds = [0]", "seeds = [0, 1]"))
    out = tmp_path / "out"
    sweep = ["sweep", str(definition), "--out", str(out), "--settings", "keep"]
    assert run_rtrl(*sweep).returncode == 0
    interrupted = out / "keep" / "Pendulum-v1" / "s0"
    (interrupted / "finished.json").unlink()  # a checkpoint, no marker: interrupted
    chunks = interrupted / "checkpoint" / "buffer"
    size = sum(path.stat().st_size for path in chunks.iterdir())
    result = run_rtrl(*sweep, "--drop-buffers")
    assert result.returncode == 0, result.stderr
    [line, total] = result.stdout.splitlines()
    assert line.split() == [
        *("keep/Pendulum-v1/s0", "interrupted", "at", "step", "150:"),
        *(f"{size:,}", "bytes"),
    ]
    assert total.startswith(f"dropped the replay buffer of 1 run: {size:,} bytes")
    assert list(chunks.iterdir()) == []
    assert any((out / "keep" / "Pendulum-v1" / "s1" / "checkpoint" / "buffer").iterdir())
    again = run_rtrl(*sweep, "--drop-buffers")
    assert again.stdout.startswith("no failed, diverged or interrupted run in ")
    resumed = run_rtrl(*sweep)  # the cleaned run would continue from an empty buffer
    assert resumed.returncode == 2
    assert "(keep/Pendulum-v1/s0)" in resumed.stderr
