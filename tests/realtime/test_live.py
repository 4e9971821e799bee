"""Training while acting against a clock (rtrl.realtime.live): on the virtual clock exact and
deterministic; checkpoints and evaluations at episode ends; resume; every exit path keeps
the data and sends the safe action."""

from __future__ import annotations

import csv
import dataclasses
import json
import math
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import torch

from rtrl.agents import RTAC, DCACConfig, RTACConfig, SACConfig
from rtrl.buffers import BufferStore, ReplayBuffer
from rtrl.envs import EnvConfig, derive_seed, make_env
from rtrl.realtime import live, live_config
from rtrl.realtime.live import LiveConfig, LiveDiverged, LiveFailed, LiveStopped, train_live
from rtrl.training import TrainConfig, lifecycle
from rtrl.training.checkpoint import latest_checkpoint, load_state
from rtrl.training.evaluate_run import load_run_agent
from rtrl.training.run_dir import RunDirError
from rtrl.training.spec import RunSpec
from tests.realtime.shm import left_over, record_blocks

ENV = EnvConfig("Pendulum-v1", max_episode_steps=100)


def spec(tmp_path: Path, agent: str = "rtac", env: EnvConfig = ENV, **train: Any) -> RunSpec:
    configs = {"rtac": RTACConfig, "sac": SACConfig, "dcac": DCACConfig}
    config = configs[agent](hidden_sizes=(16, 16), batch_size=8)
    fields = dict(
        steps=450,
        start_training=60,
        eval_every=150,
        eval_episodes=1,
        checkpoint_every=150,
        log_every=50,
        buffer_capacity=1000,
        progress=False,
        out=str(tmp_path / "run"),
    )
    return RunSpec(agent, env, config, TrainConfig(**{**fields, **train}))


VIRTUAL = LiveConfig(dt=0.05, clock="virtual")


def rows(run: Path, phase: str) -> list[dict[str, str]]:
    with (run / "metrics.csv").open() as handle:
        return [r for r in csv.DictReader(handle) if r["phase"] == phase]


def weights(run: Path) -> list[torch.Tensor]:
    return [p.detach().clone() for p in load_run_agent(run).agent.model.parameters()]


def test_virtual_run_updates_evaluates_and_checkpoints_at_episode_ends(tmp_path, monkeypatch):
    saved = []
    original = lifecycle.save_checkpoint
    monkeypatch.setattr(
        lifecycle,
        "save_checkpoint",
        lambda f, step, *a: (saved.append(step), original(f, step, *a))[1],
    )
    result = train_live(spec(tmp_path, updates_per_step=2), VIRTUAL)
    run = Path(result.run_dir)
    assert result.status == "finished"
    assert result.step == 450
    # updates_per_step 2 from the step that stores the 60th transition on: as offline
    assert result.updates == 2 * (450 - 60 + 1)
    assert result.updates_per_step == pytest.approx(2 * 391 / 450)
    # due at 150, 300 and 450; done at the first episode end at or after (100-step
    # episodes), the last at the end of the run
    assert [int(r["step"]) for r in rows(run, "eval")] == [0, 200, 300, 450]  # 0: untrained
    assert saved == [200, 300, 450]
    train_rows = rows(run, "train")
    assert [int(r["step"]) for r in train_rows] == list(range(50, 451, 50))
    assert int(train_rows[-1]["updates"]) == result.updates
    assert sum(int(r["episodes"]) for r in train_rows) == 4  # ended at 100, 200, 300, 400
    assert train_rows[2]["return_mean"] != ""  # the row at 150 has the first episode
    assert train_rows[0]["loss_critic"] == ""
    assert train_rows[1]["loss_critic"] != ""
    assert int(train_rows[-1]["version"]) == result.updates  # one snapshot per update
    assert json.loads((run / "realtime.json").read_text())["clock"] == "virtual"
    assert (run / "finished.json").exists()
    assert (run / "curve.png").exists()
    timing = run / "realtime" / "0"
    assert (timing / "timing.png").exists()
    assert json.loads((timing / "summary.json").read_text())["steps"] == 450
    assert result.timing is not None
    assert result.timing["late_steps"] == 0
    state = load_state(latest_checkpoint(run / "checkpoint"))
    assert state["loop"]["step"] == 450
    assert state["loop"]["live"]
    assert state["loop"]["updates"] == result.updates
    assert state["loop"]["episode"] == 5  # 4 whole episodes and the one cut at 450


def test_the_buffer_holds_the_loop_transitions_with_their_chosen_flags(tmp_path):
    # a 75 ms policy at dt 50 ms: every decision is stale, every step late (repeat)
    slow = LiveConfig(dt=0.05, clock="virtual", compute_ms=75)
    result = train_live(spec(tmp_path, steps=150), slow)
    run = Path(result.run_dir)
    assert result.timing["late_steps"] == 150
    assert sum(int(r["late_steps"]) for r in rows(run, "train")) == 150
    env = make_env(ENV)
    buffer = ReplayBuffer(env.observation_space, env.action_space, 1000, extras=live.LIVE_EXTRAS)
    BufferStore(run / "checkpoint" / "buffer").load(
        buffer, latest_checkpoint(run / "checkpoint") / "buffer.json"
    )
    assert len(buffer) == 150
    batch = buffer.sample(64)
    assert not batch.extras["chosen"].any()
    assert bool((batch.extras["ticks"] == 1).all())  # a stepped world: one tick a step
    # repeat: the pending action in x never changes from the initial (centre) action
    assert torch.all(batch.obs[:, -1] == 0)
    assert torch.all(batch.action == 0)


def test_sac_trains_on_late_rows_too(tmp_path):
    slow = LiveConfig(dt=0.05, clock="virtual", compute_ms=75, late="safe", safe_action=(0.0,))
    result = train_live(spec(tmp_path, agent="sac", steps=150), slow)
    assert result.updates == 150 - 60 + 1
    assert result.timing["late_steps"] == 150
    assert rows(Path(result.run_dir), "train")[-1]["loss_critic"] != ""


def test_virtual_runs_are_deterministic(tmp_path):
    a = train_live(spec(tmp_path / "a", steps=200), VIRTUAL)
    b = train_live(spec(tmp_path / "b", steps=200), VIRTUAL)
    wa, wb = weights(Path(a.run_dir)), weights(Path(b.run_dir))
    assert all(torch.equal(x, y) for x, y in zip(wa, wb, strict=True))

    def strip(rs):
        timing = ("time_", "updates_per_s")
        return [{k: v for k, v in r.items() if not k.startswith(timing)} for r in rs]

    for phase in ("train", "eval"):
        assert strip(rows(Path(a.run_dir), phase)) == strip(rows(Path(b.run_dir), phase))


def test_uniform_warmup_acts_uniformly_until_the_first_update(tmp_path):
    result = train_live(spec(tmp_path, steps=60, start_training=61, warmup="uniform"), VIRTUAL)
    assert result.updates == 0
    run = Path(result.run_dir)
    env = make_env(ENV)
    buffer = ReplayBuffer(env.observation_space, env.action_space, 1000, extras=live.LIVE_EXTRAS)
    BufferStore(run / "checkpoint" / "buffer").load(
        buffer, latest_checkpoint(run / "checkpoint") / "buffer.json"
    )
    # on time at every step: the applied actions are the warm-up generator's draws in order
    draws = np.random.default_rng(derive_seed(0, "warmup")).uniform(-1, 1, (60, 1))
    stored = np.unique(buffer.sample(1000).action.numpy())
    expected = np.unique(draws[:, 0].astype(np.float32))  # a_{k+1}: the k-th draw
    assert set(stored) <= set(expected)
    assert len(stored) > 50


def test_same_command_extends_and_resumes_from_a_new_episode(tmp_path):
    first = train_live(spec(tmp_path, steps=250), VIRTUAL)
    assert first.step == 250
    again = train_live(spec(tmp_path, steps=250), VIRTUAL)
    assert again.status == "already finished"
    longer = train_live(spec(tmp_path, steps=400), VIRTUAL)
    assert longer.status == "finished"
    assert longer.step == 400
    run = Path(longer.run_dir)
    assert (run / "realtime" / "1" / "summary.json").exists()  # one telemetry folder per call
    assert json.loads((run / "realtime" / "1" / "summary.json").read_text())["steps"] == 150
    state = load_state(latest_checkpoint(run / "checkpoint"))
    assert state["loop"]["updates"] == 400 - 60 + 1  # the resumed call counted on
    assert state["loop"]["episode"] == 5  # 0, 1, 2 (cut at 250); resumed: 3, 4 (cut at 400)
    steps = [int(r["step"]) for r in rows(run, "train")]
    assert steps == list(range(50, 401, 50))  # nothing duplicated across the resume


def test_a_different_config_or_a_turn_based_folder_is_refused(tmp_path):
    train_live(spec(tmp_path, steps=100), VIRTUAL)
    with pytest.raises(RunDirError, match="dt"):
        train_live(spec(tmp_path, steps=200), LiveConfig(dt=0.02, clock="virtual"))
    from rtrl.training.loop import train

    offline = spec(tmp_path / "offline", steps=100)
    train(offline)
    with pytest.raises(RunDirError, match="turn-based run"):
        train_live(offline, VIRTUAL)


def test_turn_based_setting_and_bad_clock_settings_are_refused(tmp_path):
    import dataclasses

    e = spec(tmp_path, agent="sac")
    e = dataclasses.replace(e, env=dataclasses.replace(ENV, real_time=False))
    with pytest.raises(live.SpecError, match="no-real-time"):
        train_live(e, VIRTUAL)
    with pytest.raises(live.SpecError, match="--update-every"):
        train_live(spec(tmp_path, update_every=2), VIRTUAL)
    assert not (tmp_path / "run").exists()
    with pytest.raises(ValueError, match="dt"):
        LiveConfig(dt=0)
    with pytest.raises(ValueError, match="wait"):
        LiveConfig(dt=0.05, late="wait")  # wall clock: a moving world
    with pytest.raises(ValueError, match="max-updates-per-step"):
        LiveConfig(dt=0.05, clock="virtual", max_updates_per_step=1)
    with pytest.raises(live.SpecError, match="Pendulum-v1: --safe-action needs 1 value for"):
        train_live(spec(tmp_path), LiveConfig(dt=0.05, clock="virtual", safe_action=(0.0, 0.0)))
    assert not (tmp_path / "run").exists()  # nothing was created


class Boom(RuntimeError):
    pass


def failing_world(monkeypatch, after: int, error: BaseException, sent: list[float]) -> None:
    """The loop's world raises ``error`` at its ``after``-th send; ``sent`` logs the sends."""
    original = live.build_loop

    def build(*args, **kwargs):
        loop = original(*args, **kwargs)
        send, count = loop.world.send, [0]

        def faulty(action):
            sent.append(float(np.asarray(action).reshape(-1)[0]))
            count[0] += 1
            if count[0] == after:
                raise error
            send(action)

        loop.world.send = faulty
        return loop

    monkeypatch.setattr(live, "build_loop", build)


@pytest.mark.parametrize(
    ("error", "expected"), [(Boom("sensor lost"), LiveFailed), (KeyboardInterrupt(), LiveStopped)]
)
def test_a_failing_world_or_ctrl_c_sends_the_safe_action_and_keeps_the_data(
    tmp_path, monkeypatch, error, expected
):
    sent: list[float] = []
    # sends: 101 in episode 0 (the initial action, 100 steps), then the 131st is the 29th
    # step of episode 1: 128 steps are done
    failing_world(monkeypatch, 131, error, sent)
    config = LiveConfig(dt=0.05, clock="virtual", safe_action=(0.5,))
    with pytest.raises(expected, match=r"step 128.*checkpoint at step 128"):
        train_live(spec(tmp_path), config)
    assert sent[-1] == pytest.approx(0.5)  # the safe action went out after the failure
    run = tmp_path / "run"
    state = load_state(latest_checkpoint(run / "checkpoint"))
    assert state["loop"]["step"] == 128
    assert json.loads((run / "realtime" / "0" / "summary.json").read_text())["steps"] == 128
    assert not (run / "finished.json").exists()
    resumed = train_live(spec(tmp_path, steps=200), config)
    assert resumed.step == 200


def test_a_failing_policy_is_one_error_and_the_data_is_kept(tmp_path, monkeypatch):
    calls = [0]
    original = live.WarmupPolicy.__call__

    def policy(self, obs):
        calls[0] += 1
        if calls[0] == 40:
            raise Boom("policy exploded")
        return original(self, obs)

    monkeypatch.setattr(live.WarmupPolicy, "__call__", policy)
    with pytest.raises(LiveFailed, match="policy exploded"):
        train_live(spec(tmp_path), VIRTUAL)
    assert load_state(latest_checkpoint(tmp_path / "run" / "checkpoint"))["loop"]["step"] == 39


@pytest.mark.parametrize(("checkpoint_every", "log_every"), [(10_000, 50), (100, 1000)])
def test_a_non_finite_loss_writes_no_checkpoint(tmp_path, monkeypatch, checkpoint_every, log_every):
    from rtrl.agents import RTAC

    original = RTAC.update

    def update(self, batch):
        metrics = original(self, batch)
        return {**metrics, "train/loss_critic": torch.tensor(float("nan"))}

    monkeypatch.setattr(RTAC, "update", update)
    # found at the first train row, or at the first checkpoint when that comes first
    run = spec(tmp_path, checkpoint_every=checkpoint_every, log_every=log_every)
    with pytest.raises(LiveDiverged, match="non-finite loss"):
        train_live(run, VIRTUAL)
    assert latest_checkpoint(tmp_path / "run" / "checkpoint") is None
    marker = json.loads((tmp_path / "run" / "diverged.json").read_text())
    assert marker["step"] > 0
    assert "non-finite loss" in marker["reason"]
    with pytest.raises(LiveDiverged, match=r"diverged at env step .*--force"):
        train_live(run, VIRTUAL)  # the same command again: refused, the marker names the step


# 22 s; the process learner's pieces are tested in tests/realtime/test_process_learner.py
@pytest.mark.slow
def test_wall_clock_training_learns_in_a_process_checkpoints_its_agent_and_resumes(
    tmp_path, monkeypatch
):
    """The default learner: a process of its own (it starts in a few seconds: torch's
    import), the checkpoint holds its agent and version, a resume goes on from them."""
    config = LiveConfig(dt=0.02)
    assert config.learner_kind == "process"
    steps = dict(start_training=50, eval_every=1000, eval_at_start=False, checkpoint_every=1000)
    blocks = record_blocks(monkeypatch)
    result = train_live(spec(tmp_path, steps=750, **steps), config)  # the child starts in seconds
    assert result.updates > 0
    run = Path(result.run_dir)
    state = load_state(latest_checkpoint(run / "checkpoint"))
    assert state["loop"]["updates"] == result.updates
    assert state["loop"]["version"] == result.updates  # a snapshot per update
    trained = load_run_agent(run).agent
    config_ = RTACConfig(hidden_sizes=(16, 16), batch_size=8)
    untrained = RTAC.from_env(config_, make_env(ENV), seed=derive_seed(0, "agent"))
    assert any(
        not torch.equal(a, b)
        for a, b in zip(trained.model.parameters(), untrained.model.parameters(), strict=True)
    )  # the parent saved the child's trained agent, not its own untrained copy
    assert len(blocks) >= 2  # the buffer's and the board's
    assert left_over(blocks) == []  # unlinked
    longer = train_live(spec(tmp_path, steps=900, **steps), config)
    assert longer.status == "finished"
    again = load_state(latest_checkpoint(run / "checkpoint"))
    assert again["loop"]["version"] >= state["loop"]["version"]


def test_wall_clock_training_learns_in_a_thread_and_is_paced(tmp_path):
    config = LiveConfig(dt=0.01, max_updates_per_step=0.5, learner="thread")
    result = train_live(spec(tmp_path, steps=150, start_training=50, eval_every=100), config)
    assert result.status == "finished"
    assert 0 < result.updates <= math.ceil(0.5 * (150 - 50 + 1))
    run = Path(result.run_dir)
    evals = [int(r["step"]) for r in rows(run, "eval")]
    # due at the first episode end from step 100 on: step 100 when the world kept pace. The
    # moving world's time limit counts ticks, so on a busy machine skipped ticks end it a few
    # loop steps earlier (before the evaluation is due) and zero-tick catch-up steps later
    assert evals[0] == 0
    assert evals[-1] == 150
    assert len(evals) <= 3
    assert all(100 <= step <= 115 for step in evals[1:-1]), evals
    assert result.timing["steps"] == 150
    assert load_run_agent(run).step == 150  # rtrl eval / run / export read the folder
    longer = train_live(spec(tmp_path, steps=250, start_training=50, eval_every=100), config)
    state = load_state(latest_checkpoint(run / "checkpoint"))
    assert result.updates + longer.updates == state["loop"]["updates"]
    assert state["loop"]["updates"] <= math.ceil(0.5 * (250 - 50 + 1))  # paced across resumes


def test_your_own_world_is_trained_on_and_must_have_the_envs_spaces(tmp_path):
    from rtrl.realtime import SteppedWorld

    made = []

    def world(clock):  # e.g. a robot's driver; here a stepped Pendulum of its own
        made.append(SteppedWorld(make_env(EnvConfig("Pendulum-v1", real_time=False)), clock))
        return made[-1]

    result = train_live(spec(tmp_path, steps=120), VIRTUAL, world=world)
    assert result.step == 120
    assert len(made) == 1
    assert made[0].env.unwrapped.last_u is not None  # it was stepped

    def wrong(clock):
        return SteppedWorld(make_env(EnvConfig("MountainCarContinuous-v0", real_time=False)), clock)

    with pytest.raises(live.SpecError, match="observation_space"):
        train_live(spec(tmp_path / "b", steps=120), VIRTUAL, world=wrong)
    assert not (tmp_path / "b").exists()


def test_ctrl_c_between_episodes_sends_the_safe_action_to_a_moving_world(tmp_path, monkeypatch):
    sent: list[float] = []
    failing_world(monkeypatch, 10**9, RuntimeError(), sent)  # logs the sends, never fails

    def interrupted(self):
        raise KeyboardInterrupt

    monkeypatch.setattr(live.LiveTrainer, "_evaluate", interrupted)  # the first eval: step 200
    config = LiveConfig(dt=0.05, clock="virtual", world="moving", safe_action=(-0.25,))
    with pytest.raises(LiveStopped, match="interrupted at step 200"):
        train_live(spec(tmp_path, eval_at_start=False), config)
    assert sent[-1] == pytest.approx(-0.25)
    # two episodes, each ended by the safe action at its last read (the world rests while
    # the episode's end is handled), then the safe action of the stop
    assert len(sent) == 2 * (101 + 1) + 1
    assert sent[101] == pytest.approx(-0.25)
    assert sent[100] != pytest.approx(-0.25)


def test_ctrl_c_in_the_step_0_evaluation_stops_the_run_as_any_other(tmp_path, monkeypatch):
    sent: list[float] = []
    failing_world(monkeypatch, 10**9, RuntimeError(), sent)  # logs the sends, never fails

    def interrupted(self):
        raise KeyboardInterrupt

    monkeypatch.setattr(live.LiveTrainer, "_evaluate", interrupted)  # at step 0: before any send
    config = LiveConfig(dt=0.05, clock="virtual", world="moving", safe_action=(-0.25,))
    with pytest.raises(LiveStopped, match="interrupted at step 0"):
        train_live(spec(tmp_path), config)
    assert sent == [pytest.approx(-0.25)]  # the world was left holding the safe action


def test_a_non_finite_observation_or_reward_is_never_stored(tmp_path, monkeypatch):
    """The world returns NaN at its 130th read (step 130, in episode 1): the run stops as
    diverged at step 129 with a checkpoint there, whose buffer does not hold the step."""
    original = live.build_loop

    def build(*args, **kwargs):
        loop = original(*args, **kwargs)
        read, count = loop.world.read, [0]

        def glitching():
            reading = read()
            count[0] += 1
            if count[0] == 130:
                obs = np.full_like(reading.obs, np.nan)
                return dataclasses.replace(reading, obs=obs)
            return reading

        loop.world.read = glitching
        return loop

    monkeypatch.setattr(live, "build_loop", build)
    with pytest.raises(live.LiveDiverged, match="non-finite observation at step 130"):
        train_live(spec(tmp_path, eval_at_start=False), VIRTUAL)
    run = tmp_path / "run"
    marker = json.loads((run / "diverged.json").read_text())
    assert marker["step"] == 129
    checkpoint = latest_checkpoint(run / "checkpoint")
    assert checkpoint.name == "step-0000000129"
    env = make_env(ENV)
    buffer = ReplayBuffer(env.observation_space, env.action_space, 1000, extras=live.LIVE_EXTRAS)
    BufferStore(run / "checkpoint" / "buffer").load(buffer, checkpoint / "buffer.json")
    assert len(buffer) == 129
    assert bool(torch.isfinite(buffer.sample(500).next_obs).all())


def test_an_overrun_s_step_is_stored_with_its_ticks_and_counted(tmp_path, monkeypatch):
    """A moving world on the virtual clock; the trainer stalls 2.5 dt once after step 50:
    step 51 spans 2 ticks, is stored with them (no loss weighs it) and counted."""
    on_step = live.LiveTrainer._on_step

    def stalling(self, step):
        on_step(self, step)
        if self.state.step == 50:
            self.loop.clock.wait_until(self.loop.clock.now() + 2.5 * 0.05)

    monkeypatch.setattr(live.LiveTrainer, "_on_step", stalling)
    config = LiveConfig(dt=0.05, clock="virtual", world="moving")
    result = train_live(spec(tmp_path, steps=150, eval_at_start=False), config)
    run = Path(result.run_dir)
    assert sum(int(r["off_tick_steps"]) for r in rows(run, "train")) == 1
    env = make_env(ENV)
    buffer = ReplayBuffer(env.observation_space, env.action_space, 1000, extras=live.LIVE_EXTRAS)
    BufferStore(run / "checkpoint" / "buffer").load(
        buffer, latest_checkpoint(run / "checkpoint") / "buffer.json"
    )
    ticks = buffer.contents()["extras"]["ticks"]
    assert sorted(set(ticks.tolist())) == [1, 2]
    assert int((ticks == 2).sum()) == 1
    assert int((ticks == 0).sum()) == 0


def test_a_live_folder_of_an_older_rtrl_resumes(tmp_path, monkeypatch):
    """Made before the env's delay fields and the buffer's ticks column existed: its
    config.json lacks the fields (compared at their defaults) and its buffer keeps its own
    columns for the rest of the run (its chunks stay those of its checkpoints)."""
    old = {"chosen": ((), bool)}
    with monkeypatch.context() as patch:
        patch.setattr(live_config, "LIVE_EXTRAS", old)
        first = train_live(spec(tmp_path, steps=120), VIRTUAL)
    run = Path(first.run_dir)
    config = json.loads((run / "config.json").read_text())
    for name in ("observation_delay", "action_transfer", "delay_observe", "conservative_delays"):
        del config["env"][name]
    (run / "config.json").write_text(json.dumps(config))
    longer = train_live(spec(tmp_path, steps=200), VIRTUAL)
    assert longer.status == "finished"
    env = make_env(ENV)
    buffer = ReplayBuffer(env.observation_space, env.action_space, 1000, extras=old)
    BufferStore(run / "checkpoint" / "buffer").load(
        buffer, latest_checkpoint(run / "checkpoint") / "buffer.json"
    )
    assert len(buffer) == 200
