"""Worker processes for a CPU-bound policy: one process per worker thread, failures named."""

from __future__ import annotations

import multiprocessing
import os
import threading

import numpy as np
import pytest

from rtrl.agents import RTAC, RTACConfig
from rtrl.envs import EnvConfig, make_env
from rtrl.realtime import LoopConfig, RealTimeLoop, SteppedWorld
from rtrl.realtime.clock import WallClock
from rtrl.realtime.learner import SnapshotBoard
from rtrl.realtime.session import worker_factory
from rtrl.realtime.shared_board import SharedSnapshotBoard
from rtrl.realtime.staggered import StaggeredThreadActor
from rtrl.realtime.worker_processes import ProcessPolicies, WorkerFailed
from tests.realtime.test_loop import Counter


def pid_policy(index):
    """A factory: the policy answers with its process's id and the observation."""
    return lambda x: np.array([os.getpid(), float(np.asarray(x)[0])], np.float64)


def failing_policy(index):
    def policy(x):
        raise OSError("accelerator lost")

    return policy


def failing_factory(index):
    raise FileNotFoundError("no checkpoint")


def test_each_worker_thread_computes_in_a_process_of_its_own():
    pool = ProcessPolicies(pid_policy, 2)
    try:
        answers: dict[str, list[float]] = {}

        def call(name: str) -> None:
            answers[name] = [float(pool(np.array([k], np.float32))[0]) for k in range(3)]

        threads = [threading.Thread(target=call, args=(n,)) for n in ("a", "b")]
        for thread in threads:
            thread.start()
        for thread in threads:
            thread.join()
        pids = {name: set(values) for name, values in answers.items()}
        assert all(len(p) == 1 for p in pids.values())  # a thread keeps its process
        assert pids["a"] != pids["b"]
        assert os.getpid() not in pids["a"] | pids["b"]
        with pytest.raises(WorkerFailed, match="more worker threads than worker processes"):
            pool(np.array([7.0]))  # a third thread: both processes are taken
    finally:
        pool.close()
    assert not any(p.is_alive() for p in pool._processes)


def test_a_policy_failure_in_a_worker_process_stops_the_loop_naming_it():
    clock = WallClock()
    actor = StaggeredThreadActor(ProcessPolicies(failing_policy, 1), clock, 0.01, 1)
    loop = RealTimeLoop(SteppedWorld(Counter(20), clock), actor, clock, LoopConfig(dt=0.01))
    with pytest.raises(RuntimeError, match="accelerator lost"):
        list(loop.episode(seed=0))
    actor.close()
    assert not any(p.is_alive() for p in actor.policy._processes)


def test_a_factory_that_fails_is_reported_and_leaves_no_process():
    with pytest.raises(WorkerFailed, match="no checkpoint"):
        ProcessPolicies(failing_factory, 2)
    assert multiprocessing.active_children() == []


def test_a_worker_process_acts_with_the_newest_snapshot_of_the_shared_board():
    env = make_env(EnvConfig("Pendulum-v1"))
    agent = RTAC.from_env(RTACConfig(hidden_sizes=(8, 8)), env)
    board = SharedSnapshotBoard(agent.numpy_policy(seed=0), version=0, seed=3)
    pool = ProcessPolicies(worker_factory(board, False, (1,), seed=3), 1)
    try:
        x = np.zeros(env.observation_space.shape, np.float32)
        assert pool.call_versioned(x)[1] == 0
        for version in (1, 2):
            board.publish(agent.numpy_policy(seed=version))
            action, seen = pool.call_versioned(x)
            assert seen == version  # the next computation takes the newest one
            assert action.shape == (1,)
    finally:
        pool.close()
        board.close()


def test_a_thread_learner_s_board_cannot_feed_worker_processes():
    env = make_env(EnvConfig("Pendulum-v1"))
    agent = RTAC.from_env(RTACConfig(hidden_sizes=(8, 8)), env)
    with pytest.raises(ValueError, match="--learner process"):
        worker_factory(SnapshotBoard(agent.numpy_policy(seed=0)), False, (1,), seed=0)
