"""rtrl run: a trained agent against a clock; on the virtual clock it is RTMDP evaluation."""

from __future__ import annotations

import csv
import json
from pathlib import Path

import pytest

from rtrl.envs import make_env
from rtrl.training.evaluate_run import load_run_agent
from tests.cli_runner import TINY, run_rtrl


@pytest.fixture(scope="module")
def run_dir(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("run") / "rtac"
    assert run_rtrl("train", "rtac", *TINY, "--steps", "200", "--out", str(out)).returncode == 0
    return out


def virtual(run_dir: Path, flags: str):
    """``rtrl run RUN_DIR --dt 0.05 --clock virtual FLAGS``."""
    return run_rtrl("run", str(run_dir), "--dt", "0.05", "--clock", "virtual", *flags.split())


def stepped_returns(run_dir: Path, seeds: tuple[int, ...]) -> list[float]:
    """The returns of the run's deterministic policy in its own env (``make_env(spec.env)``:
    RealTimeMDP or RandomDelayMDP), stepped, one episode per seed."""
    spec, agent, _ = load_run_agent(run_dir)
    env = make_env(spec.env)
    returns = []
    for seed in seeds:
        obs, _ = env.reset(seed=seed)
        total, done = 0.0, False
        while not done:
            obs, reward, terminated, truncated, _ = env.step(agent.act(obs, deterministic=True))
            total, done = total + float(reward), terminated or truncated
        returns.append(total)
    return returns


def test_virtual_clock_with_a_fast_policy_is_the_rtmdp_return(run_dir: Path) -> None:
    result = virtual(run_dir, "--compute-ms 10 --episodes 2 --seed 3 --json")
    assert result.returncode == 0, result.stderr
    got = json.loads(result.stdout)
    assert got["returns"] == stepped_returns(run_dir, (3, 4))  # RealTimeMDP(E): Theorem 1
    assert got["timing"]["steps"] == 400
    assert got["timing"]["late_steps"] == 0
    assert got["timing"]["compute_s"]["max"] == pytest.approx(0.01)
    folder = Path(got["folder"])
    assert folder == run_dir / "realtime" / "0"
    with (folder / "steps.csv").open() as handle:
        assert sum(1 for _ in csv.DictReader(handle)) == 400
    assert json.loads((folder / "summary.json").read_text())["steps"] == 400


def test_a_slow_policy_is_late_and_text_output_reports_it(run_dir: Path) -> None:
    result = virtual(run_dir, "--compute-ms 75 --late safe --safe-action 0")
    assert result.returncode == 0, result.stderr
    assert "late rule safe" in result.stdout
    assert "late 200 (100.00 %)" in result.stdout  # every decision is stale: 75 ms > 50 ms


def test_wall_clock_run_of_a_turn_based_sac_warns(tmp_path: Path) -> None:
    out = tmp_path / "sac-e"
    train = run_rtrl("train", "sac", *TINY, "--no-real-time", "--steps", "200", "--out", str(out))
    assert train.returncode == 0, train.stderr
    result = run_rtrl("run", str(out), "--dt", "0.005")
    assert result.returncode == 0, result.stderr
    assert "trained in the turn-based setting" in result.stderr
    assert "wall clock, dt 0.005 s" in result.stdout


def test_staggered_workers_land_a_decision_on_every_step_a_slow_policy_misses(
    run_dir: Path,
) -> None:
    # 175 ms at dt 50 ms: one actor never lands a decision from its own x_k in time
    staggered = virtual(run_dir, "--compute-ms 175 --inference-workers auto --json")
    assert staggered.returncode == 0, staggered.stderr
    timing = json.loads(staggered.stdout)["timing"]
    assert timing["ramp_steps"] == 3  # x_0's decision lands at the fourth boundary
    assert timing["late_steps"] == 3
    assert timing["inaction_share"] == 0.0
    assert timing["action_age_steps"]["max"] == 4
    folder = Path(json.loads(staggered.stdout)["folder"])
    with (folder / "steps.csv").open() as handle:
        ages = [int(row["action_age"]) for row in csv.DictReader(handle)]
    assert ages == [0, 0, 0] + [4] * 197
    assert (folder / "timing.png").exists()
    text = virtual(run_dir, "--compute-ms 175 --inference-workers 1")
    assert "action age      median 4 steps" in text.stdout  # one worker: aged, and inactive


def test_worker_processes_run_the_checkpoint_s_policy_on_the_wall_clock(run_dir: Path) -> None:
    result = run_rtrl(
        "run", str(run_dir), "--dt", "0.01", "--inference-workers", "2",
        "--inference-processes", "--rt-priority", "off", "--json",
    )  # fmt: skip
    assert result.returncode == 0, result.stderr
    got = json.loads(result.stdout)
    # one Pendulum episode: 200 world ticks; a loop more than a period behind (a loaded
    # machine at 10 ms) re-anchors its boundaries, so a step may span two ticks
    assert got["timing"]["ticks"] == 200
    assert 100 < got["timing"]["steps"] <= 200
    # decisions landed from the workers (their start, a spawn that imports torch, takes a
    # second or more of the 2 s under load)
    assert got["timing"]["action_age_steps"]["n"] > 20
    assert got["returns"][0] < 0  # Pendulum's


@pytest.mark.parametrize(
    ("flags", "message"),
    [
        (["--dt", "0"], "--dt must be a number of seconds > 0"),
        (["--dt", "-1"], "--dt must be a number of seconds > 0"),
        (["--dt", "0.05", "--late", "wait"], "--late wait needs --world stepped"),
        (["--dt", "0.05", "--late", "safe"], "--late safe needs --safe-action"),
        (["--dt", "0.05", "--compute-ms", "5"], "--compute-ms models compute time"),
        (["--dt", "0.05", "--episodes", "0"], "--episodes must be a positive integer"),
        (["--dt", "0.05", "--inference-workers", "0"], "--inference-workers must be 1-64"),
        (
            ["--dt", "0.05", "--world", "stepped", "--late", "wait", "--inference-workers", "2"],
            "--inference-workers apply the newest finished one",
        ),
        (["--dt", "0.05", "--clock", "virtual", "--rt-priority", "10"], "needs --clock wall"),
        (["--dt", "0.05", "--inference-processes"], "--inference-processes needs --inference-w"),
        (["--dt", "0.05", "--safe-action", "0", "0"], "--safe-action needs 1 value for the"),
    ],
)
def test_bad_input_is_one_line(run_dir: Path, flags: list[str], message: str) -> None:
    result = run_rtrl("run", str(run_dir), *flags)
    assert result.returncode == 2
    assert message in result.stderr
    assert len(result.stderr.strip().splitlines()) == 1


def test_bench_latency_reports_each_acting_path(run_dir: Path) -> None:
    result = run_rtrl("bench", "latency", str(run_dir), "--calls", "300")
    assert result.returncode == 0, result.stderr
    rows = [line for line in result.stdout.splitlines() if line.startswith("| ")]
    assert [r.split(" | ")[0] for r in rows[1:]] == [
        "| act",
        "| act_stochastic",
        "| numpy",
        "| numpy_stochastic",
    ]
    assert "Choose --dt well above it" in result.stdout
    for flags in (["latency"], ["lat", str(run_dir)], ["latency", str(run_dir), "--calls", "0"]):
        bad = run_rtrl("bench", *flags)
        assert bad.returncode == 2
        assert len(bad.stderr.strip().splitlines()) == 1


class Recorder:
    """An agent that records the observation it is asked to act on."""

    def __init__(self) -> None:
        self.seen: object = None

    def act(self, obs: object, deterministic: bool = False) -> str:
        assert deterministic
        self.seen = obs
        return "action"


@pytest.mark.parametrize(
    ("real_time", "previous_action", "form", "expected"),
    [
        (True, False, "flat", [1.0, 2.0, 3.0, 9.0]),  # RTMDP agents take x = (s, a)
        (False, True, "flat", [1.0, 2.0, 3.0, 9.0]),  # so do agents that saw a_{t-1}
        (False, False, "flat", [1.0, 2.0, 3.0]),  # a plain turn-based one gets s alone
        (True, False, "dict", {"image": 1, "velocity": 2, "action": 9}),
        (False, True, "dict", {"image": 1, "velocity": 2, "action": 9}),
        (False, False, "dict", {"image": 1, "velocity": 2}),
    ],
)
def test_loop_policy_gives_each_agent_the_observation_it_trained_on(
    real_time: bool, previous_action: bool, form: str, expected: object
) -> None:
    import numpy as np
    from gymnasium import spaces

    from rtrl.cli.run import loop_policy
    from rtrl.envs import EnvConfig

    agent = Recorder()
    env = EnvConfig(real_time=real_time, previous_action=previous_action)
    state_space = spaces.Box(-1.0, 1.0, (3,), np.float32)
    policy = loop_policy(agent, env, state_space, form)
    x = (
        np.array([1.0, 2.0, 3.0, 9.0], np.float32)
        if form == "flat"
        else {"image": 1, "velocity": 2, "action": 9}
    )
    assert policy(x) == "action"
    if form == "flat":
        np.testing.assert_array_equal(agent.seen, expected)
    else:
        assert agent.seen == expected
