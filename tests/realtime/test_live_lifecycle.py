"""The live trainer's run lifecycle: the two-stage stop, what the final path does and in
which order, the evaluation schedule across a resume, no extra world step, the lock before
the world, nothing leaked when the set-up fails (docs/realtime.md, "Every exit path")."""

from __future__ import annotations

import os
import signal
from pathlib import Path

import gymnasium as gym
import pytest

from rtrl.buffers import BufferStore, ReplayBuffer
from rtrl.envs import EnvConfig, make_env
from rtrl.realtime import SteppedWorld, live, live_lifecycle
from rtrl.realtime.learner import Learner, LearnerStuck
from rtrl.realtime.live import LiveFailed, LiveStopped, train_live
from rtrl.training import lifecycle
from rtrl.training.checkpoint import latest_checkpoint
from tests.realtime.test_live import ENV, VIRTUAL, rows, spec


def signal_at(monkeypatch: pytest.MonkeyPatch, step: int, times: int = 1) -> None:
    """SIGINT to this process right after loop step ``step`` (``times`` times)."""
    on_step = live.LiveTrainer._on_step

    def signalling(self: live.LiveTrainer, loop_step: object) -> None:
        on_step(self, loop_step)
        if self.state.step == step:
            for _ in range(times):
                os.kill(os.getpid(), signal.SIGINT)

    monkeypatch.setattr(live.LiveTrainer, "_on_step", signalling)


def held(run: Path) -> int:
    env = make_env(ENV)
    buffer = ReplayBuffer(env.observation_space, env.action_space, 1000, extras=live.LIVE_EXTRAS)
    BufferStore(run / "checkpoint" / "buffer").load(
        buffer, latest_checkpoint(run / "checkpoint") / "buffer.json"
    )
    return len(buffer)


def test_a_first_signal_stops_after_the_step_with_a_consistent_checkpoint(tmp_path, monkeypatch):
    signal_at(monkeypatch, 130)
    with pytest.raises(LiveStopped, match="interrupted at step 130"):
        train_live(spec(tmp_path, eval_at_start=False), VIRTUAL)
    run = tmp_path / "run"
    assert latest_checkpoint(run / "checkpoint").name == "step-0000000130"
    assert held(run) == 130  # every stored step, none half-written
    assert (run / "realtime" / "0" / "timing.png").exists()  # plotted last, still plotted


def test_a_second_signal_during_the_final_checkpoint_stops_at_once_without_it(
    tmp_path, monkeypatch
):
    signal_at(monkeypatch, 130)
    save = lifecycle.save_checkpoint

    def interrupted_save(folder, step, *args, **kwargs):  # type: ignore[no-untyped-def]
        if step == 130:
            os.kill(os.getpid(), signal.SIGINT)  # the user presses Ctrl-C again
        return save(folder, step, *args, **kwargs)

    monkeypatch.setattr(lifecycle, "save_checkpoint", interrupted_save)
    with pytest.raises(LiveStopped, match="without a checkpoint; the run resumes from step 100"):
        train_live(spec(tmp_path, eval_at_start=False, checkpoint_every=100), VIRTUAL)
    run = tmp_path / "run"
    assert latest_checkpoint(run / "checkpoint").name == "step-0000000100"
    monkeypatch.undo()
    resumed = train_live(spec(tmp_path, eval_at_start=False, checkpoint_every=100), VIRTUAL)
    assert resumed.status == "finished"


def test_a_learner_stuck_at_the_stop_leaves_no_checkpoint_of_its_torn_agent(tmp_path, monkeypatch):
    def stuck(self, timeout=None):  # type: ignore[no-untyped-def]
        raise LearnerStuck("the learner thread is still in an update after 60 s")

    monkeypatch.setattr(Learner, "stop", stuck)
    run_spec = spec(tmp_path, steps=150, eval_at_start=False, checkpoint_every=100)
    with pytest.raises(LiveFailed, match="no checkpoint; the run resumes from step 100"):
        train_live(run_spec, VIRTUAL)
    run = tmp_path / "run"
    assert latest_checkpoint(run / "checkpoint").name == "step-0000000100"
    assert not (run / "finished.json").exists()
    monkeypatch.undo()
    resumed = train_live(
        spec(tmp_path, steps=150, eval_at_start=False, checkpoint_every=100), VIRTUAL
    )
    assert resumed.status == "finished"


def test_the_evaluation_schedule_resumes(tmp_path, monkeypatch):
    """Due at 150 (episodes end at multiples of 100), interrupted at 170 before the episode
    end: the resumed run evaluates at its first episode end (270), then for 300 (at 370)."""
    with monkeypatch.context() as patch:
        signal_at(patch, 170)
        with pytest.raises(LiveStopped):
            train_live(spec(tmp_path, steps=400, eval_at_start=False), VIRTUAL)
    train_live(spec(tmp_path, steps=400, eval_at_start=False), VIRTUAL)
    assert [int(r["step"]) for r in rows(tmp_path / "run", "eval")] == [270, 370, 400]


def test_no_second_final_evaluation_after_a_death_before_the_finish_marker(tmp_path, monkeypatch):
    write = live_lifecycle.write_json_atomic

    def dying(path, data):  # type: ignore[no-untyped-def]
        if Path(path).name == "finished.json":
            raise SystemExit("killed")  # the process dies between checkpoint and marker
        return write(path, data)

    with monkeypatch.context() as patch:
        patch.setattr(live_lifecycle, "write_json_atomic", dying)
        with pytest.raises(SystemExit):
            train_live(spec(tmp_path, steps=200, eval_at_start=False), VIRTUAL)
    again = train_live(spec(tmp_path, steps=200, eval_at_start=False), VIRTUAL)
    assert again.status == "finished"
    # the evaluation due at 150 came at the episode's end, 200: the final one, once
    assert [int(r["step"]) for r in rows(tmp_path / "run", "eval")] == [200]


class Counting(gym.Wrapper):  # type: ignore[type-arg]
    """Counts ``env.step`` calls since the last reset."""

    def reset(self, **kwargs):  # type: ignore[no-untyped-def]
        self.steps = 0
        return self.env.reset(**kwargs)

    def step(self, action):  # type: ignore[no-untyped-def]
        self.steps += 1
        return self.env.step(action)


def test_no_world_step_after_the_last_terminal_step_and_the_lock_comes_first(tmp_path):
    made: list[Counting] = []

    def world(clock):  # type: ignore[no-untyped-def]
        assert (tmp_path / "run" / ".lock").exists()  # locked before the world is made
        made.append(Counting(make_env(EnvConfig("Pendulum-v1", real_time=False))))
        return SteppedWorld(made[-1], clock)

    config = live.LiveConfig(dt=0.05, clock="virtual", safe_action=(0.0,))
    result = train_live(spec(tmp_path, steps=200, eval_at_start=False), config, world=world)
    assert result.step == 200
    assert made[0].steps == 200  # its one episode of 200 steps, not one more (the safe action)


def test_a_failed_set_up_closes_the_world(tmp_path):
    first = train_live(spec(tmp_path, steps=150, eval_at_start=False), VIRTUAL)
    state = latest_checkpoint(Path(first.run_dir) / "checkpoint") / "state.pt"
    state.write_bytes(b"not a checkpoint")
    closed: list[bool] = []

    def world(clock):  # type: ignore[no-untyped-def]
        stepped = SteppedWorld(make_env(EnvConfig("Pendulum-v1", real_time=False)), clock)
        close = stepped.close
        stepped.close = lambda: (closed.append(True), close())  # type: ignore[method-assign]
        return stepped

    with pytest.raises(Exception, match="checkpoint"):
        train_live(spec(tmp_path, steps=300, eval_at_start=False), VIRTUAL, world=world)
    assert closed == [True]
