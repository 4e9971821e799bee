"""Bad input ends with one clear line on stderr and a non-zero exit, never a traceback."""

from __future__ import annotations

import os
from pathlib import Path

import pytest

from tests.cli_runner import TINY, run_rtrl


def assert_one_line_error(result: object, *needles: str) -> None:
    stderr = result.stderr  # type: ignore[attr-defined]
    assert result.returncode != 0  # type: ignore[attr-defined]
    assert "Traceback" not in stderr
    for needle in needles:
        assert needle in stderr, stderr


def test_unknown_env_suggests_close_matches(tmp_path: Path) -> None:
    result = run_rtrl("train", "sac", "--env", "Pendulum-v9", "--out", str(tmp_path / "r"))
    assert_one_line_error(result, "Pendulum-v9", "Pendulum-v1")


def test_discrete_action_env_is_refused(tmp_path: Path) -> None:
    result = run_rtrl("train", "sac", "--env", "CartPole-v1", "--out", str(tmp_path / "r"))
    assert_one_line_error(result, "CartPole-v1", "Discrete")


@pytest.mark.parametrize("steps", ["0", "-5"])
def test_non_positive_steps(tmp_path: Path, steps: str) -> None:
    result = run_rtrl("train", "sac", "--steps", steps, "--out", str(tmp_path / "r"))
    assert_one_line_error(result, "steps", steps)


def test_wrong_type_for_a_field(tmp_path: Path) -> None:
    result = run_rtrl("train", "sac", "--lr", "fast", "--out", str(tmp_path / "r"))
    assert_one_line_error(result, "--lr", "fast")


def test_rtac_refuses_no_real_time(tmp_path: Path) -> None:
    result = run_rtrl("train", "rtac", "--no-real-time", "--out", str(tmp_path / "r"))
    assert_one_line_error(result, "real-time")


@pytest.mark.skipif(os.geteuid() == 0, reason="root can write anywhere")
def test_unwritable_out(tmp_path: Path) -> None:
    locked = tmp_path / "locked"
    locked.mkdir(mode=0o500)
    result = run_rtrl("train", "sac", "--out", str(locked / "run"))
    assert_one_line_error(result, "cannot write")


def test_out_under_a_file_is_unwritable(tmp_path: Path) -> None:
    blocker = tmp_path / "file"
    blocker.write_text("")
    result = run_rtrl("train", "sac", "--out", str(blocker / "run"))
    assert_one_line_error(result, "cannot write", str(blocker))


def test_corrupt_checkpoint(tmp_path: Path) -> None:
    run_dir = tmp_path / "run"
    args = ["train", "sac", *TINY, "--out", str(run_dir)]
    assert run_rtrl(*args, "--steps", "400").returncode == 0
    (state,) = (run_dir / "checkpoint").glob("step-*/state.pt")
    state.write_bytes(state.read_bytes()[:100])
    result = run_rtrl(*args, "--steps", "800")
    assert_one_line_error(result, "corrupt or truncated checkpoint")
    eval_result = run_rtrl("eval", str(run_dir))
    assert_one_line_error(eval_result, "corrupt or truncated checkpoint")


def test_eval_of_a_run_folder(tmp_path: Path) -> None:
    run_dir = tmp_path / "run"
    assert run_rtrl("train", "sac", *TINY, "--out", str(run_dir), "--steps", "400").returncode == 0
    result = run_rtrl("eval", str(run_dir), "--episodes", "2")
    assert result.returncode == 0, result.stderr
    assert "over 2 episodes" in result.stdout
    assert_one_line_error(run_rtrl("eval", str(tmp_path)), "not an rtrl run folder")


def test_help_lists_flags_with_docs() -> None:
    result = run_rtrl("train", "rtac", "--help")
    assert result.returncode == 0
    for flag in ("--env", "--steps", "--seed", "--start-training", "--real-time", "--beta"):
        assert flag in result.stdout
    assert "Total env steps" in result.stdout
