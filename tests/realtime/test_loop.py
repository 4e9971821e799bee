"""The real-time loop on the virtual clock: Theorem 1, late rules, timing, worlds, bad input.

Exact: the virtual clock never sleeps, compute times are modelled. A counting env makes
every value predictable: its state is the number of steps taken, its reward the action
applied, so the policy ``a = s`` reveals which observation each applied action came from.
"""

from __future__ import annotations

import math
from itertools import pairwise

import gymnasium as gym
import numpy as np
import pytest
from gymnasium import spaces

from rtrl.realtime import (
    LoopConfig,
    RealTimeLoop,
    SelfMovingWorld,
    SteppedWorld,
    VirtualActor,
    VirtualClock,
)
from rtrl.wrappers import RealTimeMDP


class Counter(gym.Env):
    """State: steps taken; reward: the applied action; terminates after ``length`` steps."""

    def __init__(self, length: int = 100, fail_at: int | None = None) -> None:
        self.observation_space = spaces.Box(0, 1e6, (1,), np.float32)
        self.action_space = spaces.Box(-1000, 1000, (1,), np.float32)
        self.length, self.fail_at, self.t = length, fail_at, 0
        self.applied: list[float] = []

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self.t = 0
        return np.array([0.0], np.float32), {}

    def step(self, action):
        if self.fail_at is not None and self.t == self.fail_at:
            raise OSError("sensor unplugged")
        self.t += 1
        self.applied.append(float(action[0]))
        obs = np.array([self.t], np.float32)
        return obs, float(action[0]), self.t >= self.length, False, {}


def state_policy(x):
    """a = s: the applied action names the observation it came from."""
    return np.array([x[0]], np.float32)


def times(*values):
    it = iter(values)
    return lambda: next(it)


def run(world, compute, late="repeat", safe=None, dt=1.0, steps=None, clock=None, delays=None):
    clock = clock or world.clock
    loop = RealTimeLoop(
        world,
        VirtualActor(state_policy, compute),
        clock,
        LoopConfig(dt=dt, late=late, safe_action=safe, delays=delays),
    )
    out = []
    for step in loop.episode(seed=0):
        out.append(step)
        if steps and len(out) == steps:
            break
    return loop, out


def linear_policy(seed: int, obs_dim: int, action_space: spaces.Box):
    w = np.random.default_rng(seed).normal(size=(action_space.shape[0], obs_dim))
    # up to 1.5 × the bounds: the loop must clip as RealTimeMDP does
    return lambda x: (
        np.tanh(w @ np.asarray(x, np.float64)).astype(np.float32) * 1.5 * action_space.high
    )


@pytest.mark.parametrize("compute", [0.0, 0.01, 0.049, 0.05])
def test_theorem_1_loop_transitions_equal_stepping_rtmdp(compute):
    """Virtual clock, stepped world, a policy no slower than dt: the loop is RTMDP(E)."""
    policy = linear_policy(3, 4, gym.make("Pendulum-v1").action_space)
    env = RealTimeMDP(gym.make("Pendulum-v1"))
    x, _ = env.reset(seed=7)
    expected = []
    for _ in range(60):
        a = policy(x)
        x_next, r, term, trunc, _ = env.step(a)
        expected.append((x, np.clip(a, -2, 2), r, x_next, term, trunc))
        x = x_next
    clock = VirtualClock()
    loop = RealTimeLoop(
        SteppedWorld(gym.make("Pendulum-v1"), clock),
        VirtualActor(policy, compute),
        clock,
        LoopConfig(dt=0.05),
    )
    got = []
    for step in loop.episode(seed=7):
        got.append(step)
        if len(got) == 60:
            break
    for step, (x, a, r, x_next, term, trunc) in zip(got, expected, strict=True):
        np.testing.assert_array_equal(step.obs, x)
        np.testing.assert_array_equal(step.action, a)
        assert step.reward == r
        assert (step.terminated, step.truncated) == (term, trunc)
        np.testing.assert_array_equal(step.next_obs, x_next)
        assert step.on_time
        assert step.timing.compute_s == pytest.approx(compute)
    assert loop.late_steps == 0
    assert [s.timing.boundary for s in got] == pytest.approx([0.05 * (k + 1) for k in range(60)])


def test_theorem_1_dict_form_and_discrete_actions():
    """The dict form, and Discrete actions (one-hot in the flat form), as RealTimeMDP."""
    for form, env_id in (("dict", "Pendulum-v1"), ("flat", "CartPole-v1")):
        env = RealTimeMDP(gym.make(env_id), observation=form)
        space = env.action_space

        def policy(x, space=space):
            flat = x["observation"] if isinstance(x, dict) else x
            if isinstance(space, spaces.Discrete):
                return int(flat[2] > 0)
            return np.array([np.sin(flat[2]) * 2], np.float32)

        x, _ = env.reset(seed=1)
        clock = VirtualClock()
        loop = RealTimeLoop(
            SteppedWorld(gym.make(env_id), clock),
            VirtualActor(policy, 0.01),
            clock,
            LoopConfig(dt=0.05, observation=form),
        )
        for step in loop.episode(seed=1):
            x_next, r, term, _trunc, _ = env.step(policy(x))
            for got, want in ((step.obs, x), (step.next_obs, x_next)):
                if form == "dict":
                    assert got.keys() == want.keys()
                    for key in want:
                        np.testing.assert_array_equal(got[key], want[key])
                else:
                    np.testing.assert_array_equal(got, want)
            assert step.reward == r
            assert step.terminated == term
            x = x_next
            if step.index == 40:
                break


# dt = 1. Compute times in order of the computations' starts: from x_0 0.5 s (on time),
# x_1 1.5 s (late at boundary 2, finishes at 2.5: discarded), x_2 starts at 2.5 and takes
# 0.5 (done at 3.0 = boundary 3: on time), x_3 0.5, x_4 2.5 (late at 5 and 6; x_5 waits and
# is replaced by x_6, never computed), x_6 starts at 6.5, takes 0.2: on time at 7.
COMPUTE = (0.5, 1.5, 0.5, 0.5, 2.5, 0.2, 0.1, 0.1)


def test_late_rule_repeat_applies_the_last_action_and_discards_stale_decisions():
    clock = VirtualClock()
    world = SteppedWorld(Counter(), clock)
    loop, out = run(world, times(*COMPUTE), steps=7)
    assert [float(s.action[0]) for s in out] == [0, 0, 2, 3, 3, 3, 6]
    assert [s.on_time for s in out] == [True, False, True, True, False, False, True]
    assert [s.chosen for s in out] == [s.on_time for s in out]
    assert loop.late_steps == 3
    assert loop.actor.completed == 6  # from x_0, x_1, x_2, x_3, x_4, x_6: two discarded
    # The reward of step k is the action applied during it (the counter's reward).
    assert [s.reward for s in out] == [0, 0, 0, 2, 3, 3, 3]
    # What the world got, step by step, is what the observations say was applied.
    assert world.env.unwrapped.applied == [0, 0, 0, 2, 3, 3, 3]
    assert [float(s.next_obs[1]) for s in out] == [float(s.action[0]) for s in out]
    assert [float(s.obs[1]) for s in out] == [0, 0, 0, 2, 3, 3, 3]
    timing = [s.timing for s in out]
    assert [t.boundary for t in timing] == [1, 2, 3, 4, 5, 6, 7]
    assert [t.compute_s for t in timing][:4] == pytest.approx(
        [0.5, math.nan, 0.5, 0.5], nan_ok=True
    )
    assert [t.version for t in timing] == [0, -1, 0, 0, -1, -1, 0]
    assert all(t.boundary_error == 0 and t.obs_age == 0 for t in timing)


def test_a_waiting_observation_starts_when_the_running_computation_ends():
    """Back to back: x_1, offered at 1 while x_0 computes until 1.5, starts at 1.5 (not at
    1): with 0.8 s it ends at 2.3, late. x_2 starts at 2.3 and is on time at 3."""
    clock = VirtualClock()
    _, out = run(SteppedWorld(Counter(), clock), times(1.5, 0.8, 0.1), steps=3)
    assert [s.on_time for s in out] == [False, False, True]
    assert [float(s.action[0]) for s in out] == [0, 0, 2]


def test_late_rule_safe_sends_the_safe_action():
    clock = VirtualClock()
    loop, out = run(
        SteppedWorld(Counter(), clock), times(*COMPUTE), late="safe", safe=[-1], steps=7
    )
    assert [float(s.action[0]) for s in out] == [0, -1, 2, 3, -1, -1, 6]
    assert loop.late_steps == 3


def test_late_rule_wait_stretches_the_step():
    clock = VirtualClock()
    loop, out = run(SteppedWorld(Counter(), clock), times(*COMPUTE), late="wait", steps=6)
    assert [float(s.action[0]) for s in out] == [0, 1, 2, 3, 4, 5]
    assert [s.on_time for s in out] == [True, False, True, True, False, True]
    assert all(s.chosen for s in out)  # waited for: π's own choice, an RTMDP transition
    assert [s.timing.boundary for s in out] == [1, 2.5, 3.5, 4.5, 7.0, 8.0]
    assert [s.timing.lateness for s in out] == [0, 0.5, 0, 0, 1.5, 0]
    assert [s.timing.compute_s for s in out] == pytest.approx([0.5, 1.5, 0.5, 0.5, 2.5, 0.2])
    assert loop.late_steps == 2


def test_self_moving_world_on_the_virtual_clock_equals_the_stepped_world_at_equal_dt():
    clock_a, clock_b = VirtualClock(), VirtualClock()
    _, stepped = run(SteppedWorld(Counter(30), clock_a), 0.3)
    _, moving = run(SelfMovingWorld(Counter(30), 1.0, clock_b, np.zeros(1, np.float32)), 0.3)
    assert len(stepped) == len(moving) == 30
    for a, b in zip(stepped, moving, strict=True):
        np.testing.assert_array_equal(a.obs, b.obs)
        np.testing.assert_array_equal(a.action, b.action)
        assert (a.reward, a.terminated) == (b.reward, b.terminated)
        assert b.timing.ticks == 1


def test_self_moving_world_sums_ticks_and_keeps_moving_under_a_slow_policy():
    clock = VirtualClock()
    world = SelfMovingWorld(Counter(1000), 0.25, clock, np.zeros(1, np.float32))
    # computations take 0.3 s and 2.5 s in turn (dt = 1): some steps late, some on time
    cycle = iter([0.3, 2.5] * 20)
    loop, out = run(world, lambda: next(cycle), steps=12)
    assert all(s.timing.ticks == 4 for s in out)  # 4 ticks of 0.25 s per loop step
    assert world.ticks == 48 == round(clock.now() / 0.25)
    # the state is the tick count; each applied action is the state it was computed from
    assert [float(s.next_obs[0]) for s in out] == [4 * (k + 1) for k in range(12)]
    on_time = [s for s in out if s.on_time]
    assert loop.late_steps == 12 - len(on_time)
    assert 3 < len(on_time) < 9
    assert {float(s.action[0]) for s in on_time} > {0.0}
    # reward: the sum over the step's 4 ticks of the action held during each
    applied = world.env.unwrapped.applied
    assert [s.reward for s in out] == [sum(applied[4 * k : 4 * k + 4]) for k in range(12)]
    for previous, step in pairwise(out):  # on time: from x_k; late: repeated
        want = step.obs[0] if step.on_time else previous.action[0]
        assert step.action[0] == want


def test_self_moving_world_latches_termination_between_boundaries():
    clock = VirtualClock()
    world = SelfMovingWorld(Counter(length=5), 0.4, clock, np.zeros(1, np.float32))
    _, out = run(world, 0.1)
    # ticks at 0.4, 0.8, ..., 2.0 (the 5th terminates); reads at 1 and 2
    assert [s.timing.ticks for s in out] == [2, 3]
    assert [s.terminated for s in out] == [False, True]
    assert world.ticks == 5
    assert float(out[-1].next_obs[0]) == 5


def test_pairs_of_steps_chain():
    clock = VirtualClock()
    _, out = run(SteppedWorld(Counter(20), clock), times(*COMPUTE, *[0.1] * 20))
    for a, b in pairwise(out):
        np.testing.assert_array_equal(a.next_obs, b.obs)
    assert out[-1].terminated
    assert len(out) == 20


@pytest.mark.parametrize("dt", [0, -0.05, math.nan, math.inf])
def test_bad_dt_is_refused(dt):
    clock = VirtualClock()
    with pytest.raises(ValueError, match="dt must be"):
        RealTimeLoop(
            SteppedWorld(Counter(), clock),
            VirtualActor(state_policy, 0.1),
            clock,
            LoopConfig(dt=dt),
        )
    with pytest.raises(ValueError, match="dt must be"):
        SelfMovingWorld(Counter(), dt, clock, np.zeros(1, np.float32))


def test_wait_with_a_self_moving_world_and_safe_without_action_are_refused():
    clock = VirtualClock()
    world = SelfMovingWorld(Counter(), 0.05, clock, np.zeros(1, np.float32))
    with pytest.raises(ValueError, match="moves on its own"):
        RealTimeLoop(world, VirtualActor(state_policy, 0.1), clock, LoopConfig(0.05, "wait"))
    with pytest.raises(ValueError, match="needs a safe_action"):
        RealTimeLoop(world, VirtualActor(state_policy, 0.1), clock, LoopConfig(0.05, "safe"))
    with pytest.raises(ValueError, match="late must be"):
        RealTimeLoop(world, VirtualActor(state_policy, 0.1), clock, LoopConfig(0.05, "skip"))


@pytest.mark.parametrize("moving", [False, True])
def test_a_world_that_raises_gets_the_safe_action_and_the_error_propagates(moving):
    clock = VirtualClock()
    env = Counter(fail_at=3)
    world = (
        SelfMovingWorld(env, 1.0, clock, np.zeros(1, np.float32))
        if moving
        else SteppedWorld(env, clock)
    )
    sent = []
    original = world.send
    world.send = lambda a: (sent.append(float(a[0])), original(a))[1]
    with pytest.raises((OSError, RuntimeError), match="sensor unplugged"):
        run(world, 0.1, safe=[-7.0])
    assert sent[-1] == -7.0
    assert world.applied[0] == -7.0  # what the world holds, not only what was sent


def test_ctrl_c_in_the_world_gets_the_safe_action_and_propagates():
    clock = VirtualClock()

    class Interrupted(Counter):
        def step(self, action):
            if self.t == 2:
                raise KeyboardInterrupt
            return super().step(action)

    world = SteppedWorld(Interrupted(), clock)
    with pytest.raises(KeyboardInterrupt):
        run(world, 0.1, safe=[-5.0])
    assert world.applied[0] == -5.0


def test_no_decision_crosses_an_episode_boundary():
    """A computation still running when an episode ends is dropped, and it keeps the
    actor busy until it ends: episode 2's first step is late, not given episode 1's action."""
    clock = VirtualClock()
    loop = RealTimeLoop(
        SteppedWorld(Counter(length=1), clock),
        VirtualActor(state_policy, 1.5),
        clock,
        LoopConfig(dt=1.0),
    )
    first = list(loop.episode(seed=0))
    second = list(loop.episode(seed=1))
    assert [s.on_time for s in first + second] == [False, False]
    assert loop.actor.completed == 0


def test_a_policy_that_raises_gets_the_safe_action_and_the_error_propagates():
    clock = VirtualClock()
    world = SteppedWorld(Counter(), clock)
    sent = []
    original = world.send
    world.send = lambda a: (sent.append(float(a[0])), original(a))[1]

    def policy(x):
        if x[0] >= 4:
            raise FloatingPointError("NaN in the actor")
        return state_policy(x)

    loop = RealTimeLoop(world, VirtualActor(policy, 0.1), clock, LoopConfig(1.0, safe_action=[-3]))
    with pytest.raises(FloatingPointError):
        list(loop.episode(seed=0))
    assert sent[-1] == -3
    assert sent[:-1] == [0, 0, 1, 2, 3]


def test_an_overrun_re_anchors_the_schedule_instead_of_catching_up():
    """The consumer stalls 2.5 s once (a GC pause) after the boundary at 5: the next one,
    due at 6, comes at 7.5 and its step spans 2 ticks (6 and 7); the schedule restarts
    there, so no step spans 0 ticks (without re-anchoring the loop would catch up with
    back-to-back boundaries: 0-tick steps with reward 0 and an unchanged state)."""
    clock = VirtualClock()
    world = SelfMovingWorld(Counter(1000), 1.0, clock, np.zeros(1, np.float32))
    loop = RealTimeLoop(world, VirtualActor(state_policy, 0.1), clock, LoopConfig(dt=1.0))
    out = []
    for step in loop.episode(seed=0):
        out.append(step)
        if len(out) == 5:
            clock.wait_until(clock.now() + 2.5)  # the consumer's stall
        if len(out) == 12:
            break
    ticks = [s.timing.ticks for s in out]
    assert ticks[:5] == [1] * 5
    assert ticks[5] == 2  # the stalled step: off-tick, stored with its ticks
    assert ticks[6:] == [1] * 6  # no 0-tick catch-up steps after it
    assert loop.reanchors == 1
    assert out[5].timing.boundary_error == pytest.approx(1.5)  # the overrun still shows
    assert all(abs(s.timing.boundary_error) < 1e-9 for s in out[6:])


def test_the_safe_action_reaches_a_moving_world_at_the_episode_s_end():
    clock = VirtualClock()
    world = SelfMovingWorld(Counter(length=3), 1.0, clock, np.zeros(1, np.float32))
    safe = np.array([-7.0], np.float32)
    loop = RealTimeLoop(
        world, VirtualActor(state_policy, 0.1), clock, LoopConfig(dt=1.0, safe_action=safe)
    )
    out = list(loop.episode(seed=0))
    assert out[-1].terminated
    assert float(world.applied[0]) == -7.0  # before the consumer got the last step
