"""The learner on Ray: the actor trains from the rows it is sent within its budget and
publishes copies; the tee buffer sends every transition once and re-sends the buffer
exactly; the acting side installs snapshots, syncs the actor's agent, says a loss once,
keeps acting, and starts a successor from the agent of the last sync with the whole
buffer; a failed update stops the run; the flags are checked.

The actor's logic is tested in this process (``LearnerActor`` needs no Ray); the Ray
tests share one local instance (a few seconds to start; each actor is a worker process
that imports torch). The two-node kill test is ``test_ray_learner_cluster.py`` (slow).
"""

from __future__ import annotations

import pickle
import sys
import time

import numpy as np
import pytest
import torch

from rtrl.agents import RTAC, RTACConfig
from rtrl.buffers import ReplayBuffer
from rtrl.cli.train_clock import _resources
from rtrl.envs import EnvConfig, make_env
from rtrl.realtime import ray_learner as ray_learner_module
from rtrl.realtime.learner import Snapshot
from rtrl.realtime.learners import make_learner
from rtrl.realtime.live_config import LiveConfig
from rtrl.realtime.ray_actor import BufferArgs, LearnerActor, Settings
from rtrl.realtime.ray_cluster import RayPlacement
from rtrl.realtime.ray_learner import RayLearner
from rtrl.realtime.tee_buffer import TeeBuffer

TINY = RTACConfig(hidden_sizes=(16, 16), batch_size=32)
EXTRAS = {"chosen": ((), bool), "ticks": ((), np.int32)}


def pendulum():
    return make_env(EnvConfig(id="Pendulum-v1"))


def fill(buffer, env, steps, seed=0):
    """``steps`` random transitions of ``env`` (episodes of 200: ends inside), with extras."""
    obs, _ = env.reset(seed=seed)
    env.action_space.seed(seed)
    for i in range(steps):
        action = env.action_space.sample()
        next_obs, reward, terminated, truncated, _ = env.step(action)
        extras = {"chosen": i % 3 != 0, "ticks": 1 + i % 2}
        buffer.add(obs, action, float(reward), next_obs, terminated, truncated, extras=extras)
        obs = next_obs if not (terminated or truncated) else env.reset()[0]


def params(agent):
    return [p.detach().clone() for p in agent.model.parameters()]


def wait_until(condition, timeout=60.0, check=None):
    deadline = time.monotonic() + timeout
    while not condition():
        if check is not None:
            check()
        assert time.monotonic() < deadline, "timed out"
        time.sleep(0.02)


# -- the actor, in this process ---------------------------------------------------------


def actor_of(env, agent, version=0, updates=0, publish_every=1):
    args = BufferArgs(env.observation_space, env.action_space, 1000, EXTRAS)
    return LearnerActor(agent, args, Settings(32, 50, publish_every, 7, 1), version, updates)


def test_the_actor_trains_from_the_rows_within_its_budget_and_publishes_copies():
    env = pendulum()
    tee = TeeBuffer(env.observation_space, env.action_space, 1000, seed=0, extras=EXTRAS)
    fill(tee, env, 120)
    agent = RTAC.from_env(TINY, env, seed=0)
    actor = actor_of(env, agent, version=4, updates=10, publish_every=2)
    try:
        reply = actor.exchange(tee.take_pending(), 10, 4)  # no update allowed beyond 10
        assert (reply.updates, reply.version, reply.layers) == (10, 4, None)
        assert actor.held() == 120
        time.sleep(0.2)
        assert actor.updates == 10  # the budget held it
        actor.exchange([], 16, 4)
        wait_until(lambda: actor.updates == 16)
        time.sleep(0.1)
        reply = actor.exchange([], 16, 4)
        assert (reply.updates, reply.version, reply.metric_count) == (16, 7, 6)  # every 2nd
        assert reply.sums
        assert set(reply.sums) <= set(agent.metric_keys)
        assert reply.error is None
        expected = [a for layer in agent.numpy_policy().layers for a in layer]
        for sent, now in zip(reply.layers, expected, strict=True):
            np.testing.assert_array_equal(sent, now)  # update 16's, which published
        assert actor.exchange([], 16, 7).layers is None  # nothing newer than known
        sent = reply.layers[0].copy()
        actor.exchange([], 26, 7)
        wait_until(lambda: actor.updates == 26)
        np.testing.assert_array_equal(reply.layers[0], sent)  # a copy: updates left it alone
        assert not np.array_equal(agent.numpy_policy().layers[0][0], sent)
        state, updates, version = pickle.loads(actor.state())
        assert (updates, version) == (26, 12)
        fresh = RTAC.from_env(TINY, env, seed=1)
        fresh.load_state_dict(state)
        for a, b in zip(params(fresh), params(agent), strict=True):
            torch.testing.assert_close(a, b, rtol=0, atol=0)
    finally:
        actor.stop()


def test_the_actor_keeps_the_budget_it_was_made_with_until_its_first_exchange():
    env = pendulum()
    args = BufferArgs(env.observation_space, env.action_space, 1000, EXTRAS)
    agent = RTAC.from_env(TINY, env, seed=0)
    actor = LearnerActor(agent, args, Settings(32, 50, 1, 7, 1), 3, 10, allowed=10)
    try:
        fill(actor.buffer, env, 100)  # enough to train, with no exchange yet
        time.sleep(0.3)
        assert actor.updates == 10  # a successor under --max-updates-per-step waits
        actor.exchange([], 12, 3)
        wait_until(lambda: actor.updates == 12)
        assert actor.version == 5
    finally:
        actor.stop()


class FailingRTAC(RTAC):
    """RTAC whose third update raises."""

    calls = 0

    def update(self, batch):
        self.calls += 1
        if self.calls == 3:
            raise ValueError("boom at update 3")
        return super().update(batch)


def test_the_actor_reports_a_failed_update_with_its_traceback():
    env = pendulum()
    tee = TeeBuffer(env.observation_space, env.action_space, 1000, seed=0, extras=EXTRAS)
    fill(tee, env, 60)
    actor = actor_of(env, FailingRTAC.from_env(TINY, env, seed=0))
    try:
        actor.exchange(tee.take_pending(), float("inf"), 0)
        wait_until(lambda: actor.exchange([], float("inf"), 0).error is not None)
        error = actor.exchange([], float("inf"), 0).error
        assert "ValueError: boom at update 3" in error
        assert "Traceback" in error
        assert actor.updates == 2
    finally:
        actor.stop()


# -- the tee buffer ----------------------------------------------------------------------


def test_the_tee_buffer_queues_each_transition_once_and_resends_the_buffer_exactly():
    env = pendulum()
    tee = TeeBuffer(env.observation_space, env.action_space, 300, seed=0, extras=EXTRAS)
    fill(tee, env, 250)
    before = tee.contents()
    rows = tee.take_pending(100) + tee.take_pending()
    assert len(rows) == 250
    assert tee.take_pending() == []
    copy = ReplayBuffer(env.observation_space, env.action_space, 300, seed=0, extras=EXTRAS)
    for obs, action, reward, next_obs, terminated, truncated, extras in rows:
        copy.add(obs, action, reward, next_obs, terminated, truncated, extras=extras)
    fill(tee, env, 150, seed=1)  # wraps around: the oldest transitions go
    assert len(tee.pending) == 150
    again = ReplayBuffer(env.observation_space, env.action_space, 300, seed=0, extras=EXTRAS)
    for obs, action, reward, next_obs, terminated, truncated, extras in tee.all_rows():
        again.add(obs, action, reward, next_obs, terminated, truncated, extras=extras)
    assert not tee.pending  # the rows hold everything queued
    for mine, theirs in ((copy.contents(), before), (again.contents(), tee.contents())):
        for key in ("obs", "action", "reward", "next_obs", "terminated", "truncated"):
            np.testing.assert_array_equal(mine[key], theirs[key])
        for name in EXTRAS:
            np.testing.assert_array_equal(mine["extras"][name], theirs["extras"][name])
    assert again.slots_used == tee.slots_used  # episode boundaries kept: obs stored once
    assert len(before["reward"]) == 250
    assert before["extras"]["ticks"][:4].tolist() == [1, 2, 1, 2]
    assert len(again) == len(tee) < 300


# -- the acting side, on a local Ray instance --------------------------------------------


@pytest.fixture(scope="module")
def local_ray():
    ray = pytest.importorskip("ray")
    ray.cloudpickle.register_pickle_by_value(sys.modules[__name__])  # FailingRTAC
    ray.init(  # a new instance, even beside a running cluster
        address="local", num_cpus=2, include_dashboard=False, log_to_driver=False,
        logging_level="ERROR",
    )  # fmt: skip
    yield ray
    ray.shutdown()


def ray_learner(agent, env, steps=200, budget=None, placement=None):
    first = Snapshot(0, agent.numpy_policy(seed=0))

    def new_buffer(cls):
        return cls(env.observation_space, env.action_space, 1000, seed=0, extras=EXTRAS)

    learner, note = make_learner(
        "ray", agent, new_buffer, first, 32, 50, seed=3, budget=budget,
        placement=placement or RayPlacement(None, {}),
    )  # fmt: skip
    assert note is None
    assert isinstance(learner, RayLearner)
    learner.notify = lambda text: None
    fill(learner.buffer, env, steps)
    return learner


def test_a_ray_learner_trains_syncs_and_replaces_a_lost_actor_from_the_last_sync(
    local_ray, monkeypatch
):
    env = pendulum()
    agent = RTAC.from_env(TINY, env, seed=0)
    allowed = [20.0]
    learner = ray_learner(agent, env, budget=lambda: allowed[0])
    try:
        learner.start(1)
        wait_until(lambda: learner.updates == 20, check=learner.check)
        wait_until(lambda: learner.board.latest.version == 20, check=learner.check)
        assert learner.running
        assert learner.ready() is False
        point = learner.sync_agent()
        assert point == (20, 20)
        synced = params(agent)
        snapshot = learner.board.latest.policy.layers[0][0]
        np.testing.assert_array_equal(snapshot, agent.numpy_policy().layers[0][0])
        sums, count = learner.take_metrics()
        assert count == 20
        assert all(np.isfinite(list(sums.values())))
        stale: dict = {}  # sampled at each reply once a snapshot came: the next one
        wait_until(lambda: stale.update(learner.take_staleness()) or stale, check=learner.check)
        assert stale["snapshot_behind"] >= 0
        assert 0 < stale["snapshot_age_s"] <= stale["snapshot_age_max_s"] < 30

        allowed[0] = 30.0  # ten more, then the actor is killed: they are lost with it
        wait_until(lambda: learner.updates == 30, check=learner.check)
        local_ray.kill(learner._actor)
        wait_until(lambda: learner.lost == 1, check=learner.check)
        fill(learner.buffer, env, 40, seed=5)  # acting goes on: its rows are kept
        time.sleep(0.3)
        learner.check()
        assert [n for n in learner.notes if "is lost" in n] == learner.notes  # said once
        assert "update 20" in learner.notes[0]
        assert learner.board.latest.version == 30  # the last snapshot acts on

        learner.between_episodes()  # a successor, from the agent of the last sync
        wait_until(lambda: any("took over" in n for n in learner.notes), check=learner.check)
        assert local_ray.get(learner._actor.held.remote()) == 240  # the whole buffer, once
        state, updates, version = pickle.loads(local_ray.get(learner._actor.state.remote()))
        assert (updates, version) == (30, 30)  # counts go on; the budget still holds it
        fresh = RTAC.from_env(TINY, env, seed=1)
        fresh.load_state_dict(state)
        for a, b in zip(params(fresh), synced, strict=True):
            torch.testing.assert_close(a, b, rtol=0, atol=0)  # update 20's agent, not 30's
        allowed[0] = 35.0
        wait_until(lambda: learner.updates == 35, check=learner.check)
        assert learner.board.latest.version == 35
        point = learner.sync_agent()
        assert point == (35, 35)

        monkeypatch.setattr(ray_learner_module, "STALE_S", 0.1)
        learner._stop.set()  # the link goes silent, as a node cut off the network does
        learner._thread.join()
        time.sleep(0.2)
        assert learner.sync_agent() is point  # no wait: the last sync's agent stays
        assert "no reply from the learner" in learner.notes[-1]
    finally:
        learner.stop()
    assert not learner.running
    assert learner.sync_agent() == (35, 35)  # stop loaded the final state
    learner.close()


def test_a_failed_update_on_ray_stops_the_run_with_its_traceback(local_ray):
    env = pendulum()
    learner = ray_learner(FailingRTAC.from_env(TINY, env, seed=0), env)
    try:
        learner.start(1)
        with pytest.raises(RuntimeError, match="boom at update 3") as caught:
            wait_until(lambda: False, check=learner.check)
        assert "Traceback" in str(caught.value.__cause__)
    finally:
        with pytest.raises(RuntimeError, match="boom"):
            learner.stop()


def test_resources_no_node_offers_are_refused_before_the_run(local_ray):
    env = pendulum()
    with pytest.raises(ValueError, match=r"no node of the Ray cluster offers gpu_box=1 \("):
        ray_learner(
            RTAC.from_env(TINY, env, seed=0), env, placement=RayPlacement(None, {"gpu_box": 1})
        )


# -- the flags ---------------------------------------------------------------------------


def test_the_ray_learner_flags_are_checked():
    assert _resources("GPU=1,gpu_box=0.5") == (("GPU", 1.0), ("gpu_box", 0.5))
    for bad in ("GPU", "GPU=0", "=1", "GPU=x", "GPU=inf"):
        with pytest.raises(Exception, match="NAME=N"):
            _resources(bad)
    with pytest.raises(ValueError, match="--learner ray needs --clock wall"):
        LiveConfig(dt=0.05, clock="virtual", learner="ray")
    with pytest.raises(ValueError, match="place --learner ray"):
        LiveConfig(dt=0.05, ray_address="10.0.0.2:6379")
    with pytest.raises(ValueError, match="place --learner ray"):
        LiveConfig(dt=0.05, learner="process", learner_resources=(("GPU", 1.0),))
    with pytest.raises(ValueError, match="AMOUNT > 0"):
        LiveConfig(dt=0.05, learner="ray", learner_resources=(("GPU", -1.0),))
    with pytest.raises(ValueError, match="--inference-processes"):
        LiveConfig(dt=0.05, learner="ray", inference_workers=2, inference_processes=True)
    config = LiveConfig(
        dt=0.05, learner="ray", ray_address="h:1", learner_resources=(("gpu", 1.0),)
    )
    assert LiveConfig.from_dict(config.to_dict()).to_dict() == config.to_dict()
    assert LiveConfig.from_dict(config.to_dict()).learner_resources == (("gpu", 1.0),)
    assert config.to_dict()["learner_resources"] == [["gpu", 1.0]]
