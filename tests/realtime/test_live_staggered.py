"""Training while acting with staggered workers: what the buffer records, identity, errors."""

from __future__ import annotations

import csv
import multiprocessing
from pathlib import Path

import pytest
import torch

from rtrl.buffers import BufferStore, ReplayBuffer
from rtrl.envs import make_env
from rtrl.realtime.live import LiveConfig, train_live
from rtrl.realtime.live_config import LIVE_EXTRAS, buffer_extras
from rtrl.training.checkpoint import latest_checkpoint
from rtrl.training.run_dir import RunDirError
from tests.realtime.shm import left_over, record_blocks
from tests.realtime.test_live import ENV, rows, spec

#: 175 ms at dt 50 ms: 3.5 steps per decision
SLOW = dict(dt=0.05, clock="virtual", compute_ms=175)


def buffer_of(run: Path, extras) -> ReplayBuffer:
    env = make_env(ENV)
    buffer = ReplayBuffer(env.observation_space, env.action_space, 1000, extras=extras)
    BufferStore(run / "checkpoint" / "buffer").load(
        buffer, latest_checkpoint(run / "checkpoint") / "buffer.json"
    )
    return buffer


def test_each_stored_step_records_the_age_of_its_applied_decision(tmp_path):
    result = train_live(spec(tmp_path, steps=200), LiveConfig(**SLOW, inference_workers=4))
    run = Path(result.run_dir)
    # 2 episodes of 100 steps: the first 3 of each wait for x_0's decision (ramp)
    assert result.timing["late_steps"] == 6
    assert result.timing["ramp_steps"] == 6
    assert sum(int(r["late_steps"]) for r in rows(run, "train")) == 6
    live = LiveConfig(**SLOW, inference_workers=4)
    buffer = buffer_of(run, buffer_extras(live, make_env(ENV).observation_space))
    batch = buffer.sample(200)
    ages = batch.extras["age"]
    assert set(ages.tolist()) == {0, 4}  # 0: the initial action repeated (ramp)
    assert not batch.extras["chosen"].any()  # none decided from its own x_t
    # the pending action in x_{t+1} is the applied one: a decision from x_{t-3}
    assert torch.equal(batch.next_obs[:, -1:], batch.action)
    seen, aged = batch.extras["decision_obs"], ages == 4
    assert torch.equal(seen[~aged], batch.obs[~aged])  # a late rule's row: x_t itself
    # the decision's observation is that of the transition 3 rows before, in the same
    # episode: its state part (cos, sin, speed) is what the pendulum was 3 steps earlier
    where = {o: k for k, o in enumerate(stored_obs(buffer))}
    for k in torch.nonzero(aged).reshape(-1)[:20].tolist():
        here, there = where[tuple(batch.obs[k].tolist())], where[tuple(seen[k].tolist())]
        assert here - there == 3


def stored_obs(buffer: ReplayBuffer) -> list[tuple[float, ...]]:
    """Every stored observation, oldest first."""
    return [tuple(o.tolist()) for o in buffer.contents()["obs"]]


def test_inference_workers_are_part_of_a_run_s_identity(tmp_path):
    train_live(spec(tmp_path, steps=100), LiveConfig(**SLOW, inference_workers=4))
    with pytest.raises(RunDirError, match="inference_workers"):
        train_live(spec(tmp_path, steps=200), LiveConfig(**SLOW, inference_workers=2))


def test_one_actor_runs_keep_their_buffer_columns(tmp_path):
    result = train_live(spec(tmp_path, steps=100), LiveConfig(**SLOW))
    assert result.timing["late_steps"] == 100  # no decision from its own x_k is ever in time
    buffer = buffer_of(Path(result.run_dir), LIVE_EXTRAS)
    assert "age" not in buffer.sample(8).extras


@pytest.mark.parametrize(
    ("fields", "message"),
    [
        (dict(inference_workers=0), "--inference-workers must be 1-64 or auto"),
        (dict(inference_workers="many"), "--inference-workers must be 1-64 or auto"),
        (dict(inference_workers=2, late="wait"), "use repeat or safe"),
    ],
)
def test_bad_worker_settings_are_refused(fields, message):
    with pytest.raises(ValueError, match=message):
        LiveConfig(**SLOW, **fields)


def test_worker_processes_act_with_the_process_learner_s_newest_snapshots(tmp_path, monkeypatch):
    blocks = record_blocks(monkeypatch)
    config = LiveConfig(dt=0.02, inference_workers=2, inference_processes=True, rt_priority="off")
    result = train_live(spec(tmp_path, steps=200, start_training=50, eval_every=200), config)
    assert result.status == "finished"
    assert result.updates > 0
    folder = Path(result.timing_folder)
    with (folder / "steps.csv").open() as handle:
        versions = [int(row["version"]) for row in csv.DictReader(handle)]
    assert len([v for v in versions if v >= 0]) > 150  # the workers' decisions landed (-1: late)
    # (that they read what the learner publishes is tested without the clock's race in
    # tests/realtime/test_worker_processes.py)
    assert len(blocks) >= 2  # the buffer's and the board's
    assert left_over(blocks) == []  # every block unlinked
    assert multiprocessing.active_children() == []


@pytest.mark.parametrize(
    "fields",
    [
        dict(dt=0.02, inference_processes=True),
        dict(dt=0.02, inference_workers=2, inference_processes=True, learner="thread"),
        dict(**SLOW, inference_workers=2, inference_processes=True),
    ],
)
def test_worker_processes_need_workers_the_wall_clock_and_the_process_learner(fields):
    with pytest.raises(ValueError, match="--inference-processes needs"):
        LiveConfig(**fields)
