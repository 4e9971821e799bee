"""Learning beside the loop: snapshots swap between steps, versions are recorded per step,
the buffer gets the loop's transitions with their chosen flag, and the thread learner runs
beside a wall-clock loop without blocking it."""

from __future__ import annotations

import threading
import time

import numpy as np
import pytest
import torch

from rtrl.agents import RTAC, RTACConfig
from rtrl.buffers import ReplayBuffer
from rtrl.envs import EnvConfig, make_env
from rtrl.realtime import (
    LoopConfig,
    RealTimeLoop,
    SteppedWorld,
    ThreadActor,
    VirtualActor,
    VirtualClock,
    WallClock,
)
from rtrl.realtime.acting import store
from rtrl.realtime.learner import Learner, LearnerStuck, SnapshotBoard, SnapshotPolicy

TINY = RTACConfig(hidden_sizes=(16, 16), batch_size=8)


def setup(clock, compute=None):
    rt_env = make_env(EnvConfig("Pendulum-v1"))
    agent = RTAC.from_env(TINY, rt_env, seed=0)
    buffer = ReplayBuffer(
        rt_env.observation_space, rt_env.action_space, 500, extras={"chosen": ((), bool)}
    )
    board = SnapshotBoard(agent.numpy_policy(seed=0))
    policy = SnapshotPolicy(board)
    if compute is None:
        actor = ThreadActor(policy, clock, policy.version)
    else:
        actor = VirtualActor(policy, compute, policy.version)
    world = SteppedWorld(make_env(EnvConfig("Pendulum-v1", real_time=False)), clock)
    loop = RealTimeLoop(world, actor, clock, LoopConfig(dt=0.05))
    return agent, buffer, board, loop


def test_snapshots_swap_between_steps_and_each_step_records_its_version():
    clock = VirtualClock()
    agent, buffer, board, loop = setup(clock, compute=0.01)
    learner = Learner(agent, buffer, board, batch_size=8, start_training=20, publish_every=3)
    versions = []
    for step in loop.episode(seed=0):
        store(buffer, step)
        versions.append(step.timing.version)
        learner.run(2)  # two updates per env step, in this thread: deterministic
        if step.index == 39:
            break
    # no update before 20 transitions; then 2 per step, a snapshot every 3 updates
    assert versions[:21] == [0] * 21
    assert learner.updates == 2 * (40 - 19)
    assert board.latest.version == learner.updates // 3
    assert versions == sorted(versions)
    assert versions[-1] == (2 * (39 - 19)) // 3  # the snapshot of the boundary before
    batch = buffer.sample(8)
    assert batch.extras["chosen"].dtype == torch.bool
    assert bool(batch.extras["chosen"].all())  # 10 ms < 50 ms: never late


def test_a_snapshot_is_a_copy_the_update_does_not_change():
    clock = VirtualClock()
    agent, buffer, board, loop = setup(clock, compute=0.01)
    for step in loop.episode(seed=0):
        store(buffer, step)
        if step.index == 30:
            break
    learner = Learner(agent, buffer, board, batch_size=8, start_training=1)
    learner.run(1)
    snapshot = board.latest
    x = np.zeros(4, np.float32)
    before = snapshot.policy.act(x, deterministic=True)
    learner.run(5)
    assert np.array_equal(snapshot.policy.act(x, deterministic=True), before)
    assert not np.array_equal(board.latest.policy.act(x, deterministic=True), before)


def test_the_thread_learner_trains_beside_a_wall_clock_loop():
    clock = WallClock()
    agent, buffer, board, loop = setup(clock)
    learner = Learner(agent, buffer, board, batch_size=8, start_training=10)
    learner.start(threads=1)
    steps = []
    for step in loop.episode(seed=0):
        store(buffer, step)
        steps.append(step)
        if len(steps) == 30:  # 1.5 s
            break
    learner.stop()
    loop.actor.close()
    assert learner.updates > 0
    assert steps[-1].timing.version > 0  # a snapshot reached the actor
    assert loop.late_steps <= 15  # generous: the machine is shared


def test_a_failing_learner_is_reported():
    class Broken:
        def update(self, batch):
            raise FloatingPointError("NaN loss")

    class Full:
        def __len__(self):
            return 100

        def sample(self, n):
            return None

    learner = Learner(Broken(), Full(), SnapshotBoard(None), batch_size=4, start_training=1)
    learner.start()
    thread = learner._thread
    assert thread is not None
    thread.join(5)  # it ends on its own: the update raised
    with pytest.raises(RuntimeError, match="the learner failed"):
        learner.stop()
    with pytest.raises(ValueError, match="publish_every"):
        Learner(Broken(), Full(), SnapshotBoard(None), 4, 1, publish_every=0)


def test_a_learner_stuck_in_an_update_is_reported_after_the_timeout_and_can_be_waited_for():
    release, entered = threading.Event(), threading.Event()

    class Hanging:
        def update(self, batch):
            entered.set()
            release.wait(30)  # a conv update on a CPU, or a hung kernel
            return {}

    class Full:
        def __len__(self):
            return 100

        def sample(self, n):
            return None

    learner = Learner(
        Hanging(), Full(), SnapshotBoard(None), batch_size=4, start_training=1, publish_every=9
    )
    learner.start()
    assert entered.wait(10)
    started = time.perf_counter()
    with pytest.raises(LearnerStuck, match=r"still in an update after 0\.2 s"):
        learner.stop(timeout=0.2)
    assert 0.2 <= time.perf_counter() - started < 5
    assert learner.running  # it still runs: a thread cannot be killed
    release.set()
    learner.stop(timeout=10)  # waits again, and now it ends (after one update: no snapshot)
    assert not learner.running


class Constant:
    def __init__(self, value):
        self.value = value

    def act(self, obs, deterministic=False):
        return np.array([self.value], np.float32)


def test_the_policy_acts_with_the_snapshot_whose_version_it_reported():
    board = SnapshotBoard(Constant(0.0))
    policy = SnapshotPolicy(board)
    assert policy.version() == 0
    board.publish(Constant(1.0))  # published between the version read and the computation
    assert policy(None)[0] == 0.0  # the reported snapshot, not the newer one
    assert policy.version() == 1
    assert policy(None)[0] == 1.0
    board.publish(Constant(2.0))
    assert policy(None)[0] == 2.0  # without a version read: the newest


def test_budget_caps_updates_and_metrics_are_summed_as_floats():
    rt_env = make_env(EnvConfig("Pendulum-v1", max_episode_steps=50))
    agent = RTAC.from_env(RTACConfig(hidden_sizes=(8, 8), batch_size=4), rt_env, seed=0)
    buffer = ReplayBuffer(rt_env.observation_space, rt_env.action_space, 100, seed=0)
    obs, _ = rt_env.reset(seed=0)
    for _ in range(20):
        nxt, r, term, trunc, _ = rt_env.step(rt_env.action_space.sample())
        buffer.add(obs, rt_env.action_space.sample(), float(r), nxt, term, trunc)
        obs = nxt
    allowed = [2.5]
    learner = Learner(agent, buffer, SnapshotBoard(agent.numpy_policy()), 4, 10,
                      budget=lambda: allowed[0])  # fmt: skip
    assert learner.run(10) == 3  # updates while fewer than 2.5 are done
    allowed[0] = 5
    assert learner.run(10) == 2
    sums, count = learner.take_metrics()
    assert count == 5
    assert all(isinstance(v, float) and np.isfinite(v) for v in sums.values())
    assert learner.take_metrics() == ({}, 0)
    assert learner.finite()
    learner._sums["train/loss_critic"] = float("nan")
    assert not learner.finite()
