"""Staggered inference on the virtual clock: exact schedules, ages and inaction.

The counting env of test_loop makes every applied action name the observation it was
computed from (policy ``a = s``, reward = the applied action).
"""

from __future__ import annotations

import math
import threading
import time
from itertools import pairwise

import numpy as np
import pytest

from rtrl.realtime import LoopConfig, RealTimeLoop, SteppedWorld, VirtualActor, VirtualClock
from rtrl.realtime.clock import WallClock
from rtrl.realtime.staggered import (
    StaggeredThreadActor,
    StaggeredVirtualActor,
    WorkerCount,
    check_workers,
    parse_workers,
)
from tests.realtime.test_loop import Counter, state_policy

DT = 0.25  # binary-exact: boundaries and modelled finishes tie only where meant


def run(workers, compute_steps: float, length: int = 60, late: str = "repeat"):
    """The steps of one episode with ``workers`` staggered workers (None: one plain actor)."""
    clock = VirtualClock()
    env = Counter(length)
    compute = compute_steps * DT
    actor = (
        VirtualActor(state_policy, compute)
        if workers is None
        else StaggeredVirtualActor(state_policy, compute, DT, workers)
    )
    config = LoopConfig(dt=DT, late=late, initial_action=[-1.0])
    loop = RealTimeLoop(SteppedWorld(env, clock), actor, clock, config)
    return list(loop.episode(seed=0)), actor


def test_four_workers_at_3_5_steps_act_on_every_step_once_the_first_lands():
    steps, actor = run(4, 3.5)
    first = next(s.index for s in steps if s.on_time)
    assert first == 3  # x_0's decision finishes at 3.5 dt, applied at the boundary of 4 dt
    assert all(s.on_time for s in steps[first:])  # no inaction after it
    assert not any(s.on_time for s in steps[:first])
    assert {s.timing.action_age for s in steps[first:]} == {4}
    # the action applied during step k + 1 was computed from x_{k-3}: a = s = k - 3
    assert [float(s.action[0]) for s in steps[first:]] == [k - 3.0 for k in range(3, 60)]
    assert not any(s.chosen for s in steps)  # none is the decision from its own x_k
    assert all(math.isclose(s.timing.action_age_s, 4 * DT) for s in steps[first:])
    assert actor.count.limit() == 4


def test_one_worker_at_3_5_steps_lands_an_action_every_3_5_steps_aged_4():
    steps, _ = run(1, 3.5)
    landed = [s.index + 1 for s in steps if s.on_time]  # boundaries with a new action
    # x_0's lands at 4; x_3 waited and starts at 3.5, finishing at 7 dt: a tie, ready at
    # that boundary; the freed worker then takes x_6, the newest offered before it
    assert landed[:6] == [4, 7, 11, 14, 18, 21]
    inaction = 1 - len(landed) / len(steps)
    assert inaction >= 0.70
    assert [s.timing.action_age for s in steps if s.on_time][:4] == [4, 4, 5, 4]
    assert all(s.timing.action_age == 0 for s in steps if not s.on_time)


def test_one_plain_actor_drops_what_one_worker_applies_aged():
    plain, _ = run(None, 3.5)
    assert not any(s.on_time for s in plain)  # never from its own x_k in time: all late
    assert all(float(s.action[0]) == -1.0 for s in plain)  # the initial action, repeated


def test_auto_sizes_the_pool_from_the_first_decisions_and_acts_on_every_step():
    steps, actor = run("auto", 2.9)
    assert actor.count.limit() == 3  # ceil(2.9)
    first = next(s.index for s in steps if s.on_time)
    assert first == 2
    assert all(s.on_time for s in steps[first:])
    assert {s.timing.action_age for s in steps[first:]} == {3}


def test_a_policy_faster_than_a_step_gives_the_plain_actors_transitions():
    staggered, _ = run(3, 0.4)
    plain, _ = run(None, 0.4)
    assert [(s.obs.tolist(), s.action.tolist(), s.reward) for s in staggered] == [
        (s.obs.tolist(), s.action.tolist(), s.reward) for s in plain
    ]
    assert all(s.chosen and s.timing.action_age == 1 for s in staggered)


def test_a_decision_overtaken_by_a_newer_one_is_dropped():
    # computations from x_0 .. x_3 take 5.5, 1.2, 5.5, 5.5 steps: x_1's lands first (at
    # boundary 3), so x_0's, finishing later at 5.5, is older than the one applied: dropped
    durations = iter([5.5, 1.2, 5.5, 5.5] + [0.5] * 100)
    clock = VirtualClock()
    actor = StaggeredVirtualActor(state_policy, lambda: DT * next(durations), DT, 4)
    config = LoopConfig(dt=DT, initial_action=[-1.0])
    loop = RealTimeLoop(SteppedWorld(Counter(12), clock), actor, clock, config)
    steps = list(loop.episode(seed=0))
    applied = {s.index + 1: float(s.action[0]) for s in steps if s.on_time}
    assert applied[3] == 1.0  # from x_1
    assert 0.0 not in applied.values()  # x_0's decision never applied
    assert all(b > a for a, b in pairwise(applied.values()))


def test_no_decision_crosses_an_episode_boundary():
    clock = VirtualClock()
    actor = StaggeredVirtualActor(state_policy, 3.5 * DT, DT, 4)
    config = LoopConfig(dt=DT, initial_action=[-1.0])
    loop = RealTimeLoop(SteppedWorld(Counter(10), clock), actor, clock, config)
    list(loop.episode(seed=0))
    second = list(loop.episode(seed=1))
    # the first episode's last computations (from its x_7 .. x_9) still run as the second
    # starts: they hold 3 of the 4 workers, and their results never land in it
    landed = [s for s in second if s.on_time]
    assert [s.index for s in landed] == list(range(3, 10))
    assert all(float(s.action[0]) == s.index - 3 for s in landed)  # the second's own x_j


def test_wait_is_refused_with_staggered_workers():
    with pytest.raises(ValueError, match="staggered"):
        run(2, 1.5, late="wait")


def test_worker_counts_are_checked():
    assert parse_workers("auto") == "auto"
    assert parse_workers("3") == 3
    for bad in ("0", "-1", "x", "65"):
        with pytest.raises(ValueError, match="inference-workers"):
            parse_workers(bad)
    with pytest.raises(ValueError, match="1-64 or auto"):
        check_workers(True)


def test_auto_follows_a_high_quantile_so_one_pause_does_not_raise_it_for_good():
    count = WorkerCount("auto", dt=0.02, cap=8)
    for _ in range(30):
        count.observe(0.05)
    count.observe(1.0)  # a GC pause
    assert count.limit() == 3
    for _ in range(2):
        count.observe(1.0)
    assert count.limit() == 3  # 3 of 33: above the 90th percentile still
    for _ in range(10):
        count.observe(1.0)
    assert count.limit() == 8  # the policy really got slower: capped
    for _ in range(64):
        count.observe(0.05)
    assert count.limit() == 3  # and back once the window forgot


def test_sleeping_thread_workers_run_at_once_and_land_an_action_every_step():
    started: list[float] = []
    lock = threading.Lock()

    def sleepy(x):
        with lock:
            started.append(time.perf_counter())
        time.sleep(0.05)
        return np.array([x[0]], np.float32)

    clock = WallClock()
    actor = StaggeredThreadActor(sleepy, clock, 0.02, 4)
    try:
        config = LoopConfig(dt=0.02, initial_action=[-1.0])
        loop = RealTimeLoop(SteppedWorld(Counter(40), clock), actor, clock, config)
        steps = list(loop.episode(seed=0))
    finally:
        actor.close()
    landed = [s for s in steps if s.on_time]
    assert len(landed) >= 25  # 50 ms each, 3 workers at a time: one per step from step 2
    assert {s.timing.action_age for s in landed} <= set(range(3, 8))  # 3 unless loaded
    assert all(s.timing.action_age_s >= 0.05 for s in landed)


def test_a_failing_worker_is_raised_by_the_loop():
    def broken(x):
        raise OSError("accelerator lost")

    clock = WallClock()
    actor = StaggeredThreadActor(broken, clock, 0.01, 2)
    config = LoopConfig(dt=0.01)
    loop = RealTimeLoop(SteppedWorld(Counter(20), clock), actor, clock, config)
    with pytest.raises(RuntimeError, match="accelerator lost"):
        list(loop.episode(seed=0))
    actor.close()
