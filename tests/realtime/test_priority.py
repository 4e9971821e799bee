"""Real-time priority for the loop's thread: SCHED_FIFO while an episode runs on the wall
clock, never for the threads it starts nor between episodes; ``auto`` falls back with a
note, an explicit priority that cannot be taken is refused before anything runs."""

from __future__ import annotations

import os
import threading

import gymnasium as gym
import numpy as np
import pytest

from rtrl.cli import main
from rtrl.realtime import LoopConfig, RealTimeLoop, SelfMovingWorld, ThreadActor, WallClock
from rtrl.realtime import priority as rt
from rtrl.realtime.clock import VirtualClock
from rtrl.realtime.live import LiveConfig
from rtrl.realtime.world import SteppedWorld

ALLOWED = rt.fifo_problem(rt.AUTO_PRIORITY) is None
needs_fifo = pytest.mark.skipif(not ALLOWED, reason="SCHED_FIFO is not allowed here")


def policy_of_this_thread() -> tuple[int, int]:
    """(policy without the reset-on-fork flag, priority) of the calling thread."""
    return os.sched_getscheduler(0) & ~os.SCHED_RESET_ON_FORK, os.sched_getparam(0).sched_priority


@needs_fifo
def test_fifo_holds_inside_the_block_only_and_threads_started_there_get_the_normal_policy():
    before = policy_of_this_thread()
    seen: list[tuple[int, int]] = []
    with rt.fifo(7):
        assert policy_of_this_thread() == (os.SCHED_FIFO, 7)
        thread = threading.Thread(target=lambda: seen.append(policy_of_this_thread()))
        thread.start()
        thread.join()
    assert seen == [(os.SCHED_OTHER, 0)]
    assert policy_of_this_thread() == before
    with pytest.raises(RuntimeError), rt.fifo(7):
        raise RuntimeError  # restored on an error too
    assert policy_of_this_thread() == before


def test_problems_are_named_and_auto_falls_back_with_a_note(monkeypatch):
    assert rt.fifo_problem(None) is None
    assert "from 1 to 99, got 0" in str(rt.fifo_problem(0))
    assert "from 1 to 99, got 100" in str(rt.fifo_problem(100))
    assert rt.resolve("off") == (None, None)
    assert rt.resolve(None) == (None, None)
    with pytest.raises(ValueError, match="auto, off or 1-99, got 'fast'"):
        rt.resolve("fast")
    with pytest.raises(ValueError, match="--rt-priority 100: a SCHED_FIFO priority"):
        rt.resolve("100")

    def denied(priority: int | None) -> str:
        return f"SCHED_FIFO at priority {priority} needs {rt.HOW}"

    monkeypatch.setattr(rt, "fifo_problem", denied)
    priority, note = rt.resolve("auto")
    assert priority is None
    assert note == f"the loop runs at the normal priority: SCHED_FIFO at priority 10 needs {rt.HOW}"
    with pytest.raises(ValueError, match="--rt-priority 20: SCHED_FIFO at priority 20 needs root"):
        rt.resolve(20)


@needs_fifo
def test_auto_and_a_number_resolve_where_allowed():
    assert rt.resolve("auto") == (rt.AUTO_PRIORITY, None)
    assert rt.resolve("30") == (30, None)
    assert rt.resolve(30) == (30, None)


@needs_fifo
def test_the_loop_thread_runs_episodes_under_fifo_on_the_wall_clock_only():
    clock = WallClock()
    world = SelfMovingWorld(gym.make("Pendulum-v1"), 0.01, clock, np.zeros(1, np.float32))
    actor_policies: list[tuple[int, int]] = []

    def act(x: np.ndarray) -> np.ndarray:
        actor_policies.append(policy_of_this_thread())
        return np.zeros(1, np.float32)

    actor = ThreadActor(act, clock)
    loop = RealTimeLoop(world, actor, clock, LoopConfig(dt=0.01, rt_priority=12))
    during = []
    for step in loop.episode(seed=0):
        during.append(policy_of_this_thread())
        if step.index == 5:
            break
    actor.close()
    world.close()
    assert set(during) == {(os.SCHED_FIFO, 12)}  # the consumer's work is the loop's thread's
    assert policy_of_this_thread() == (os.SCHED_OTHER, 0)  # after the episode
    assert set(actor_policies) == {(os.SCHED_OTHER, 0)}  # the policy's thread: normal
    virtual = VirtualClock()
    stepped = SteppedWorld(gym.make("Pendulum-v1"), virtual)
    policy = ThreadActor(lambda x: np.zeros(1, np.float32), virtual)
    loop = RealTimeLoop(stepped, policy, virtual, LoopConfig(dt=0.01, rt_priority=12))
    for step in loop.episode(seed=0):
        assert policy_of_this_thread() == (os.SCHED_OTHER, 0)  # virtual time never waits
        if step.index == 2:
            break
    policy.close()


def test_bad_priorities_are_refused_with_the_flag_named(tmp_path, capsys):
    with pytest.raises(ValueError, match="rt_priority: a SCHED_FIFO priority is from 1 to 99"):
        LoopConfig(dt=0.01, rt_priority=0).check(
            SteppedWorld(gym.make("Pendulum-v1"), VirtualClock())
        )
    with pytest.raises(ValueError, match="--rt-priority must be auto, off or 1-99, got 'x'"):
        LiveConfig(dt=0.05, rt_priority="x")  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="--rt-priority must be auto, off or 1-99, got 0"):
        LiveConfig(dt=0.05, rt_priority=0)
    with pytest.raises(ValueError, match="--rt-priority P needs --clock wall"):
        LiveConfig(dt=0.05, clock="virtual", rt_priority=10)
    assert LiveConfig(dt=0.05, clock="virtual").rt_priority == "auto"  # auto: nothing there
    base = ["train", "sac", "--env", "Pendulum-v1", "--out", str(tmp_path / "r")]
    assert main([*base, "--rt-priority", "10"]) == 2
    assert "--rt-priority needs --clock wall or --clock virtual" in capsys.readouterr().err
    assert main([*base, "--clock", "wall", "--dt", "0.05", "--rt-priority", "fast"]) == 2
    assert "--rt-priority must be auto, off or 1-99, got 'fast'" in capsys.readouterr().err
    assert not (tmp_path / "r").exists()
