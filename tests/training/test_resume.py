"""Resume after a crash reproduces the uninterrupted run exactly (DESIGN.md, issue 4)."""

from __future__ import annotations

import csv
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

from tests.cli_runner import TINY, rtrl_command, run_rtrl

STEPS = "1600"


def metrics_without_time(path: Path) -> list[dict[str, str]]:
    with open(path, newline="") as handle:
        rows = list(csv.DictReader(handle))
    return [{k: v for k, v in row.items() if not k.startswith("time_")} for row in rows]


def tensorboard_points(run_dir: Path) -> list[tuple[str, int, float]]:
    """Every scalar (tag, step, value) in the run's event files, in file order."""
    from tensorboard.backend.event_processing.event_file_loader import EventFileLoader

    points = []
    for path in sorted((run_dir / "tensorboard").iterdir()):
        for event in EventFileLoader(str(path)).Load():
            for value in event.summary.value:
                if not value.tag.startswith("time/"):
                    points.append((value.tag, event.step, value.tensor.float_val[0]))
    return points


def checkpoint_steps(run_dir: Path) -> list[int]:
    folder = run_dir / "checkpoint"
    if not folder.is_dir():
        return []
    return [int(p.name.split("-")[1]) for p in folder.glob("step-*") if (p / "state.pt").exists()]


def start(run_dir: Path, *extra: str) -> subprocess.Popen[str]:
    env = {**os.environ, "OMP_NUM_THREADS": "1", "MKL_NUM_THREADS": "1"}
    args = ["train", "sac", *TINY, "--steps", STEPS, "--out", str(run_dir), *extra]
    return subprocess.Popen(
        rtrl_command(*args), stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env
    )


def kill_after_checkpoint(process: subprocess.Popen[str], run_dir: Path, step: int) -> None:
    deadline = time.monotonic() + 120
    while not any(s >= step for s in checkpoint_steps(run_dir)):
        assert process.poll() is None, process.communicate()
        assert time.monotonic() < deadline, "no checkpoint in time"
        time.sleep(0.005)
    process.send_signal(signal.SIGKILL)
    process.wait()


def test_sigkill_then_resume_reproduces_metrics(tmp_path: Path) -> None:
    reference, crashed = tmp_path / "reference", tmp_path / "crashed"
    full = start(reference)
    _out, err = full.communicate(timeout=300)
    assert full.returncode == 0, err

    victim = start(crashed)
    kill_after_checkpoint(victim, crashed, 400)
    assert victim.returncode == -signal.SIGKILL
    killed_at = max(checkpoint_steps(crashed))
    assert 400 <= killed_at < int(STEPS), "the kill must land mid-training"
    assert (crashed / "metrics.csv").exists()

    resumed = run_rtrl("train", "sac", *TINY, "--steps", STEPS, "--out", str(crashed))
    assert resumed.returncode == 0, resumed.stderr
    expected = metrics_without_time(reference / "metrics.csv")
    got = metrics_without_time(crashed / "metrics.csv")
    assert [r["step"] for r in got] == [r["step"] for r in expected]
    assert got == expected
    # TensorBoard: the events after the checkpoint were dropped, none is duplicated.
    assert sorted(tensorboard_points(crashed)) == sorted(tensorboard_points(reference))
    # Updates happened before and after the kill, so the test exercises the agent state.
    trained = [r for r in expected if r["phase"] == "train" and r["loss_critic"]]
    assert int(trained[0]["step"]) < killed_at < int(trained[-1]["step"])


def test_sigterm_finishes_episode_checkpoints_and_resumes(tmp_path: Path) -> None:
    run_dir = tmp_path / "run"
    process = start(run_dir)
    deadline = time.monotonic() + 120
    while not (run_dir / "metrics.csv").exists() or not checkpoint_steps(run_dir):
        assert process.poll() is None
        assert time.monotonic() < deadline
        time.sleep(0.005)
    process.send_signal(signal.SIGTERM)
    out, err = process.communicate(timeout=120)
    assert process.returncode == 130, err
    assert "resume" in out
    stopped = max(checkpoint_steps(run_dir))
    assert stopped % 200 == 0  # Pendulum episodes are 200 steps: an episode boundary
    assert stopped < int(STEPS)
    again = run_rtrl("train", "sac", *TINY, "--steps", STEPS, "--out", str(run_dir))
    assert again.returncode == 0, again.stderr
    assert (run_dir / "finished.json").exists()


def test_finished_run_says_so_and_larger_steps_extends(tmp_path: Path) -> None:
    run_dir = tmp_path / "run"
    args = ["train", "sac", *TINY, "--out", str(run_dir)]
    first = run_rtrl(*args, "--steps", "400")
    assert first.returncode == 0, first.stderr
    again = run_rtrl(*args, "--steps", "400")
    assert again.returncode == 0
    assert "already finished" in again.stdout
    longer = run_rtrl(*args, "--steps", "800")
    assert longer.returncode == 0, longer.stderr
    steps = [int(r["step"]) for r in metrics_without_time(run_dir / "metrics.csv")]
    assert max(steps) == 800
    assert len(steps) == len(set(zip(steps, range(len(steps)), strict=True)))


def test_changed_config_is_refused_unless_forced(tmp_path: Path) -> None:
    run_dir = tmp_path / "run"
    args = ["train", "sac", *TINY, "--out", str(run_dir), "--steps", "200"]
    assert run_rtrl(*args).returncode == 0
    changed = run_rtrl(*args, "--lr", "0.001", "--steps", "400")
    assert changed.returncode == 2
    assert "lr" in changed.stderr
    assert "--force" in changed.stderr
    assert "Traceback" not in changed.stderr
    forced = run_rtrl(*args, "--lr", "0.001", "--steps", "400", "--force")
    assert forced.returncode == 0, forced.stderr


def test_lock_stops_a_second_process(tmp_path: Path) -> None:
    run_dir = tmp_path / "run"
    process = start(run_dir)
    deadline = time.monotonic() + 60
    while not (run_dir / "config.json").exists():
        assert process.poll() is None
        assert time.monotonic() < deadline
        time.sleep(0.005)
    second = run_rtrl("train", "sac", *TINY, "--steps", STEPS, "--out", str(run_dir))
    process.kill()
    process.wait()
    assert second.returncode == 2
    assert "in use" in second.stderr


def test_python_dash_m_is_the_cli() -> None:
    done = subprocess.run([sys.executable, "-m", "rtrl", "--help"], capture_output=True, text=True)
    assert done.returncode == 0
    assert "train" in done.stdout


def test_fields_added_since_the_run_compare_at_their_defaults(tmp_path: Path) -> None:
    import json

    run_dir = tmp_path / "run"
    args = ["train", "sac", *TINY, "--out", str(run_dir)]
    assert run_rtrl(*args, "--steps", "200").returncode == 0
    config = json.loads((run_dir / "config.json").read_text())
    del config["agent_config"]["bf16"]  # as written by an rtrl without that field
    (run_dir / "config.json").write_text(json.dumps(config))
    resumed = run_rtrl(*args, "--steps", "400")
    assert resumed.returncode == 0, resumed.stderr
    refused = run_rtrl(*args, "--steps", "600", "--bf16")
    assert refused.returncode == 2
    assert "bf16" in refused.stderr
