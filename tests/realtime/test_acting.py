"""act_and_learn: the loop feeds the buffer and the learner, deterministic on the virtual
clock, never waiting for the learner on the wall clock."""

from __future__ import annotations

import numpy as np
import pytest

from rtrl.agents import RTAC, RTACConfig
from rtrl.buffers import ReplayBuffer
from rtrl.envs import EnvConfig, make_env
from rtrl.realtime import (
    LoopConfig,
    RealTimeLoop,
    SelfMovingWorld,
    SteppedWorld,
    ThreadActor,
    VirtualActor,
    VirtualClock,
    WallClock,
)
from rtrl.realtime.acting import act_and_learn
from rtrl.realtime.learner import Learner, SnapshotBoard, SnapshotPolicy
from rtrl.realtime.telemetry import Telemetry

TINY = RTACConfig(hidden_sizes=(16, 16), batch_size=8)


def parts(clock, moving=False, compute=0.01):
    rt_env = make_env(EnvConfig("Pendulum-v1", max_episode_steps=50))
    agent = RTAC.from_env(TINY, rt_env, seed=0)
    buffer = ReplayBuffer(
        rt_env.observation_space, rt_env.action_space, 1000, seed=0, extras={"chosen": ((), bool)}
    )
    board = SnapshotBoard(agent.numpy_policy(seed=0))
    policy = SnapshotPolicy(board)
    env = make_env(EnvConfig("Pendulum-v1", real_time=False, max_episode_steps=50))
    if moving:
        world = SelfMovingWorld(env, 0.02, clock, np.zeros(1, np.float32))
        actor = ThreadActor(policy, clock, policy.version)
    else:
        world = SteppedWorld(env, clock)
        actor = VirtualActor(policy, compute, policy.version)
    loop = RealTimeLoop(world, actor, clock, LoopConfig(dt=0.02))
    learner = Learner(agent, buffer, board, batch_size=8, start_training=30, publish_every=5)
    return loop, learner, buffer


def run_virtual(compute=0.01):
    loop, learner, buffer = parts(VirtualClock(), compute=compute)
    versions = []
    stats = act_and_learn(
        loop,
        learner,
        buffer,
        120,
        Telemetry(None),
        updates_per_step=1,
        on_step=lambda s: versions.append(s.timing.version),
    )
    return stats, buffer, versions


def test_virtual_acting_and_learning_is_deterministic_and_feeds_everything():
    stats, buffer, versions = run_virtual()
    assert stats.steps == 120
    assert len(buffer) == 120
    assert len(stats.returns) == 2  # two 50-step episodes ended, the third was cut
    assert stats.updates == 120 - 29  # from the step that makes 30 transitions on
    assert stats.updates_per_step == pytest.approx(91 / 120)
    assert versions[:30] == [0] * 30
    assert versions[-1] > 0
    assert versions == sorted(versions[:50]) + sorted(versions[50:100]) + sorted(versions[100:])
    again, buffer_again, versions_again = run_virtual()
    assert again.returns == stats.returns
    assert versions_again == versions
    a, b = buffer.contents(), buffer_again.contents()
    for key in ("obs", "action", "reward"):
        np.testing.assert_array_equal(a[key], b[key])
    assert a["extras"]["chosen"].all()  # 10 ms < 20 ms: every action was pi's choice


def test_late_steps_are_stored_as_not_chosen():
    stats, buffer, _ = run_virtual(compute=0.03)  # 30 ms > dt 20 ms: every step late
    assert stats.late == 120
    assert not buffer.contents()["extras"]["chosen"].any()


def test_wall_clock_acting_never_waits_for_the_learner():
    loop, learner, buffer = parts(WallClock(), moving=True)
    stats = act_and_learn(loop, learner, buffer, 60, Telemetry(None))
    loop.actor.close()
    loop.world.close()
    assert stats.steps == 60
    assert stats.updates > 0
    # paced by the clock: never faster than dt; slower only by the overruns of a busy
    # machine, after which the loop re-anchors (generous: CI shares the cores)
    assert 60 * 0.02 * 0.95 <= stats.wall_s < 60 * 0.02 * 3


def test_bad_counts_are_refused():
    loop, learner, buffer = parts(VirtualClock())
    with pytest.raises(ValueError, match="steps >= 1"):
        act_and_learn(loop, learner, buffer, 0, Telemetry(None))


def test_bad_episode_counts_are_refused_too():
    loop, _, _ = parts(VirtualClock())
    for steps, episodes in ((None, None), (None, 0), (5, 0)):
        with pytest.raises(ValueError, match="episodes >= 1"):
            act_and_learn(loop, None, None, steps, Telemetry(None), episodes=episodes)
