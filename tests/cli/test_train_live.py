"""rtrl train --clock: training while acting against a clock from the command line."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from rtrl.agents import RTACConfig
from rtrl.envs import EnvConfig
from rtrl.realtime import live
from rtrl.training import TrainConfig
from rtrl.training.evaluate_run import load_run_agent
from rtrl.training.spec import RunSpec
from tests.cli_runner import TINY, run_rtrl

VIRTUAL = ["--clock", "virtual", "--dt", "0.05"]


def train(*flags: str):
    return run_rtrl("train", "rtac", *TINY, *flags)


@pytest.fixture(scope="module")
def live_run(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("live") / "run"
    result = train(
        *VIRTUAL, "--steps", "300", "--late", "safe", "--safe-action", "0", "--out", str(out)
    )
    assert result.returncode == 0, result.stderr
    assert "learner: 201 updates" in result.stdout  # from step 100 (start training) to 300
    assert "(stepped RealTimeMDP copy)" in result.stdout
    assert "late 0 (0.00 %)" in result.stdout
    return out


def test_the_folder_records_the_clock_and_other_commands_read_it(live_run: Path) -> None:
    stored = json.loads((live_run / "realtime.json").read_text())
    assert stored["clock"] == "virtual"
    assert stored["late"] == "safe"
    assert stored["safe_action"] == [0.0]
    assert run_rtrl("eval", str(live_run), "--episodes", "1").returncode == 0
    result = run_rtrl("run", str(live_run), "--dt", "0.05", "--clock", "virtual", "--json")
    assert result.returncode == 0, result.stderr
    assert json.loads(result.stdout)["step"] == 300


def test_resume_continues_with_the_stored_clock(live_run: Path) -> None:
    result = run_rtrl("train", "--resume", str(live_run), "--steps", "400")
    assert result.returncode == 0, result.stderr
    assert "learner: 100 updates" in result.stdout
    assert (live_run / "realtime" / "1" / "summary.json").exists()
    refused = run_rtrl("train", "--resume", str(live_run), "--steps", "500", "--dt", "0.02")
    assert refused.returncode == 2
    assert "drop --dt" in refused.stderr
    placed = run_rtrl("train", "--resume", str(live_run), "--steps", "450", "--rt-priority", "off")
    assert placed.returncode == 0, placed.stderr  # where and how it runs: not its identity
    assert json.loads((live_run / "realtime.json").read_text())["rt_priority"] == "off"
    virtual = run_rtrl("train", "--resume", str(live_run), "--steps", "500", "--rt-priority", "9")
    assert virtual.returncode == 2
    assert "--rt-priority P needs --clock wall" in virtual.stderr


def test_a_live_folder_needs_its_clock_flags_and_a_turn_based_one_refuses_them(
    live_run: Path, tmp_path: Path
) -> None:
    result = train("--steps", "500", "--out", str(live_run))
    assert result.returncode == 2
    assert "trained against a clock" in result.stderr
    offline = tmp_path / "offline"
    assert train("--steps", "100", "--out", str(offline)).returncode == 0
    result = train(*VIRTUAL, "--steps", "200", "--out", str(offline))
    assert result.returncode == 2
    assert "holds a turn-based run" in result.stderr
    result = run_rtrl("train", "--resume", str(offline), "--steps", "200", "--learner", "thread")
    assert result.returncode == 2
    assert "--learner applies to training against a clock" in result.stderr


@pytest.mark.parametrize(
    ("flags", "message"),
    [
        (["--dt", "0.05"], "--dt needs --clock wall or --clock virtual"),
        (["--clock", "wall"], "--clock needs --dt"),
        (["--clock", "wall", "--dt", "0"], "--dt must be a number of seconds > 0"),
        (["--clock", "wall", "--dt", "0.05", "--late", "wait"], "--late wait needs --world"),
        (["--clock", "virtual", "--dt", "0.05", "--late", "safe"], "--late safe needs"),
        (["--clock", "wall", "--dt", "0.05", "--compute-ms", "5"], "--clock virtual only"),
        (["--clock", "virtual", "--dt", "0.05", "--max-updates-per-step", "2"], "wall clock"),
        (
            ["--clock", "virtual", "--dt", "0.05", "--safe-action", "0", "0"],
            "--safe-action needs 1 value for the action space",
        ),
        (["--clock", "wall", "--dt", "0.05", "--updates-per-step", "2"], "--max-updates-per"),
        (["--clock", "virtual", "--dt", "0.05", "--learner", "ray"], "--learner ray needs --clock"),
        (["--clock", "wall", "--dt", "0.05", "--ray-address", "h:1"], "place --learner ray"),
    ],
)
def test_bad_clock_flags_are_one_line(tmp_path: Path, flags: list[str], message: str) -> None:
    result = train("--steps", "200", "--out", str(tmp_path / "run"), *flags)
    assert result.returncode == 2
    assert message in result.stderr
    assert len(result.stderr.strip().splitlines()) == 1
    assert not (tmp_path / "run").exists()


def test_turn_based_setting_is_refused(tmp_path: Path) -> None:
    result = run_rtrl("train", "sac", *TINY, "--no-real-time", *VIRTUAL, "--out", str(tmp_path))
    assert result.returncode == 2
    assert "drop --no-real-time" in result.stderr


def test_default_folder_is_tagged_with_the_clock() -> None:
    from rtrl.cli.train import with_clock_tag

    spec = RunSpec("rtac", EnvConfig("Pendulum-v1"), RTACConfig(), TrainConfig(seed=3))
    assert str(with_clock_tag(spec, "wall").run_dir) == "runs/rtac-Pendulum-v1-wall-s3"
    given = RunSpec("rtac", EnvConfig("Pendulum-v1"), RTACConfig(), TrainConfig(out="x"))
    assert str(with_clock_tag(given, "wall").run_dir) == "x"


def test_a_failing_world_exits_1_with_one_line_and_keeps_a_checkpoint(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    original = live.build_loop

    def build(*args, **kwargs):
        loop = original(*args, **kwargs)
        send, count = loop.world.send, [0]

        def faulty(action):
            count[0] += 1
            if count[0] == 60:
                raise OSError("the serial port went away")
            send(action)

        loop.world.send = faulty
        return loop

    monkeypatch.setattr(live, "build_loop", build)
    out = tmp_path / "run"
    result = train(*VIRTUAL, "--steps", "300", "--safe-action", "0.2", "--out", str(out))
    assert result.returncode == 1
    assert result.stderr.strip().splitlines() == [
        "rtrl train: error: stopped at step 58: the serial port went away; a checkpoint at "
        "step 58 keeps the data so far"
    ]
    assert load_run_agent(out).step == 58
    assert json.loads((out / "realtime" / "0" / "summary.json").read_text())["steps"] == 58


def test_a_resume_may_move_the_learner_and_its_placement_goes_with_it(tmp_path: Path) -> None:
    import argparse

    from rtrl.cli.train_clock import resumed_live_config
    from rtrl.realtime.live_config import LiveConfig

    gpu = (("gpu", 1.0),)
    stored = LiveConfig(dt=0.05, learner="ray", ray_address="h:1", learner_resources=gpu)
    (tmp_path / "realtime.json").write_text(json.dumps(stored.to_dict()))

    def resume(**given: object) -> LiveConfig:
        names = ("learner", "ray_address", "learner_resources", "rt_priority")
        flags = {name: given.get(name) for name in (*names, "inference_processes")}
        args = argparse.Namespace(resume=tmp_path, **flags)
        return resumed_live_config(args, [name for name in names if name in given])

    moved = resume(learner="process")  # the Ray placement goes with the Ray learner
    assert (moved.learner, moved.ray_address, moved.learner_resources) == ("process", None, ())
    readdressed = resume(ray_address="h:2")  # the learner and its resources stay
    assert (readdressed.learner, readdressed.ray_address) == ("ray", "h:2")
    assert readdressed.learner_resources == gpu
    replaced = resume(learner="ray", learner_resources=(("GPU", 2.0),))
    assert (replaced.ray_address, replaced.learner_resources) == (None, (("GPU", 2.0),))
    assert resume().to_dict() == stored.to_dict()
