"""Training on random delays: ``rtrl train`` builds ``RandomDelayMDP`` from ``EnvConfig``'s
delays, DCAC trains on its windows, and a run resumed from a mid-episode checkpoint is the
uninterrupted run (the delay draws replay from the episode's reset seed)."""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path

import pytest

from rtrl.agents import DCACConfig
from rtrl.envs import EnvConfig
from rtrl.training.loop import train
from rtrl.training.spec import RunSpec
from tests.cli_runner import run_rtrl
from tests.training.runlib import TINY_FLAGS, checkpoint_steps, metrics_without_time, tiny_spec
from tests.training.test_resume import Crash, assert_same_run, crash_after_row

DELAYED = EnvConfig(id="Pendulum-v1", observation_delay="0-2", action_transfer="0-1")


def dcac_spec(out: Path, **agent: object) -> RunSpec:
    """The tiny run of ``tests/training/runlib.py`` as DCAC on uniform delays (K = 4)."""
    spec = tiny_spec(out, steps=600)
    config = DCACConfig(hidden_sizes=(16, 16), batch_size=32, **agent)  # type: ignore[arg-type]
    return dataclasses.replace(spec, agent="dcac", agent_config=config, env=DELAYED)


def test_dcac_on_random_delays_resumes_exactly_from_a_mid_episode_checkpoint(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    expected = dcac_spec(tmp_path / "expected")
    assert train(expected).status == "finished"
    rows = metrics_without_time(expected.run_dir / "metrics.csv")
    backups = [float(r["backup_steps"]) for r in rows if r.get("backup_steps")]
    assert backups
    assert all(1.0 <= b <= 4.0 for b in backups)
    assert any(b > 1.0 for b in backups)  # some backups are multi-step
    spec = dataclasses.replace(
        expected, train=dataclasses.replace(expected.train, out=str(tmp_path / "crashed"))
    )
    with monkeypatch.context() as patch:
        crash_after_row(patch, 400, "eval")  # the checkpoint before it is at 340: mid-episode
        with pytest.raises(Crash):
            train(spec)
    assert checkpoint_steps(spec.run_dir) == [340]
    assert train(spec).status == "finished"
    assert_same_run(spec.run_dir, expected.run_dir)


def test_a_one_step_window_is_a_different_run_with_one_step_backups(tmp_path: Path) -> None:
    spec = dcac_spec(tmp_path / "rtac", window=1)
    assert train(spec).status == "finished"
    rows = metrics_without_time(spec.run_dir / "metrics.csv")
    backups = [float(r["backup_steps"]) for r in rows if r.get("backup_steps")]
    assert backups
    assert all(b == 1.0 for b in backups)


@pytest.mark.parametrize(
    ("agent", "flags", "error"),
    [
        ("rtac", ["--observation-delay", "1"], "with random delays use dcac"),
        ("dcac", ["--action-transfer", "1", "--delay-observe", "state"], "delay_observe 'state'"),
        ("sac", ["--observation-delay", "1", "--no-real-time"], "cannot be turn-based"),
        ("sac", ["--observation-delay", "1-0"], "empty range"),
        ("sac", ["--action-transfer", "20000"], "delays above 10000 steps"),
        ("sac", ["--delay-observe", "state"], "need random delays"),
        (
            "dcac",
            ["--clock", "virtual", "--dt", "0.05"],
            "add --observation-delay and/or --action-transfer",
        ),
        ("dcac", ["--observation-delay", "1", "--window", "3"], "longer than the observation's 2"),
    ],
)
def test_refused_before_anything_runs(
    tmp_path: Path, agent: str, flags: list[str], error: str
) -> None:
    result = run_rtrl(
        "train", agent, *TINY_FLAGS, "--steps", "300", "--out", str(tmp_path / "r"), *flags
    )
    assert result.returncode == 2, result.stderr
    assert error in result.stderr
    assert len(result.stderr.strip().splitlines()) == 1
    assert not (tmp_path / "r" / "metrics.csv").exists()


def test_sac_on_the_delayed_observation_sees_the_state_alone(tmp_path: Path) -> None:
    out = tmp_path / "sac"
    flags = ["--observation-delay", "wifi", "--action-transfer", "wifi", "--delay-observe", "state"]
    result = run_rtrl("train", "sac", *TINY_FLAGS, "--steps", "300", "--out", str(out), *flags)
    assert result.returncode == 0, result.stderr
    from rtrl.training.evaluate_run import load_run_agent

    spec, agent, _ = load_run_agent(out)
    assert spec.env.observation_delay == spec.env.action_transfer == "wifi"
    assert agent.obs_dim == 3  # Pendulum's state, no actions and no delay codes
    returns = [
        float(r["return_mean"])
        for r in metrics_without_time(out / "metrics.csv")
        if r["phase"] == "eval"
    ]
    assert returns
    assert all(math.isfinite(r) for r in returns)
