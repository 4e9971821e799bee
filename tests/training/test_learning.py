"""Slow: the demo preset learns Pendulum-v1 (RTAC in real time, SAC turn-based); -m slow."""

from __future__ import annotations

from pathlib import Path

import pytest

from rtrl.training.metrics import read_metrics
from tests.cli_runner import run_rtrl


@pytest.mark.slow
@pytest.mark.parametrize(
    ("agent", "extra"),
    [("rtac", []), ("sac", ["--no-real-time", "--steps", "8000"])],
    ids=["rtac-real-time", "sac-turn-based"],
)
def test_demo_preset_learns_pendulum(tmp_path: Path, agent: str, extra: list[str]) -> None:
    run_dir = tmp_path / agent
    args = ["train", agent, "--preset", "demo", "--out", str(run_dir), *extra]
    result = run_rtrl(*args)
    assert result.returncode == 0, result.stderr
    evals = [r for r in read_metrics(run_dir / "metrics.csv") if r["phase"] == "eval"]
    returns = [float(r["return_mean"]) for r in evals]
    # A random policy scores about -1300 on Pendulum; a swing-up scores above -400. One
    # evaluation of 3 episodes can dip far below that (SAC at 8 000 steps: -120 at 7 000,
    # -1130 at 8 000 on one path, -270 on another that rounded differently), so the last
    # three evaluations are averaged.
    assert returns[0] < -800
    assert sum(returns[-3:]) / 3 > -600, returns
