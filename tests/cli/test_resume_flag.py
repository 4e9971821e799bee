"""``rtrl train --resume RUN_DIR``: a run continues from its config.json alone."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import pytest

from tests.cli_runner import TINY, run_rtrl


@pytest.fixture
def run_dir(tmp_path: Path) -> Path:
    """A finished tiny RTAC run of 400 steps with a non-default learning rate."""
    out = tmp_path / "run"
    result = run_rtrl("train", "rtac", *TINY, "--lr", "0.001", "--steps", "400", "--out", str(out))
    assert result.returncode == 0, result.stderr
    return out


def config(run_dir: Path) -> dict[str, Any]:
    return json.loads((run_dir / "config.json").read_text())


def test_resume_continues_with_the_stored_config(run_dir: Path) -> None:
    before = config(run_dir)
    result = run_rtrl("train", "--resume", str(run_dir), "--steps", "600", "--threads", "1")
    assert result.returncode == 0, result.stderr
    assert "resuming from step 400" in result.stderr
    assert "step 600: eval return" in result.stdout
    after = config(run_dir)
    assert after["agent"] == "rtac"
    assert after["agent_config"] == before["agent_config"]  # lr 0.001, 16-unit networks
    assert after["train"] == {**before["train"], "steps": 600, "threads": 1}
    assert json.loads((run_dir / "finished.json").read_text()) == {"steps": 600}
    again = run_rtrl("train", "rtac", f"--resume={run_dir}", "--steps", "600")
    assert again.returncode == 0
    assert "already finished at 600 steps" in again.stdout


def test_resume_refuses_other_flags_unless_forced(run_dir: Path) -> None:
    refused = run_rtrl("train", "--resume", str(run_dir), "--steps", "600", "--lr", "0.01")
    assert refused.returncode == 2
    assert "--lr would change it: pass --force" in refused.stderr
    assert config(run_dir)["train"]["steps"] == 400
    forced = run_rtrl(
        "train", "--resume", str(run_dir), "--steps", "600", "--lr", "0.01", "--force"
    )
    assert forced.returncode == 0, forced.stderr
    assert config(run_dir)["agent_config"]["lr"] == 0.01
    assert config(run_dir)["agent_config"]["hidden_sizes"] == [16, 16]  # the rest is kept


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["train", "sac", "--resume", "{run}"], "holds a run of rtac, not sac"),
        (["train", "--resume", "{run}", "--preset", "demo"], "--preset does not go with"),
        (["train", "--resume", "{run}", "--out", "elsewhere"], "--out does not go with"),
        (["train", "--resume", "{run}/nothing"], "not an rtrl run folder"),
    ],
)
def test_resume_refusals_are_one_line(run_dir: Path, args: list[str], message: str) -> None:
    result = run_rtrl(*(a.format(run=run_dir) for a in args))
    assert result.returncode == 2
    assert message in result.stderr
    assert len(result.stderr.splitlines()) == 1
