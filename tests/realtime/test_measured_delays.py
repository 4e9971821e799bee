"""Delays measured on a clock (rtrl.realtime.delays) and the link that makes them
(rtrl.realtime.link): on the virtual clock the loop behind a link is RandomDelayMDP,
transition for transition; late steps show as action delays; the rule of α."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest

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
from rtrl.realtime.delays import steps_of
from rtrl.realtime.link import DelayedLink
from rtrl.wrappers import DelayDistribution, RandomDelayMDP
from rtrl.wrappers.delay_layout import Delays
from tests.realtime.test_loop import Counter, linear_policy, run, times

ALPHA = DelayDistribution.uniform(0, 3)
KAPPA = DelayDistribution.categorical({0: 0.5, 1: 0.3, 2: 0.2})


def linked_loop(make_env, alpha, kappa, policy, *, moving=False, form="flat", dt=0.05):
    clock = VirtualClock()
    env = make_env()
    world = (
        SelfMovingWorld(env, dt, clock, np.zeros(env.action_space.shape, np.float32))
        if moving
        else SteppedWorld(env, clock)
    )
    config = LoopConfig(dt=dt, observation=form, delays=(alpha.max, kappa.max))
    return RealTimeLoop(
        DelayedLink(world, alpha, kappa, clock), VirtualActor(policy, 0.0), clock, config
    )


def stepped_rdmp(make_env, alpha, kappa, policy, seed, steps, form="flat"):
    env = RandomDelayMDP(make_env(), alpha, kappa, observation=form)
    x, _ = env.reset(seed=seed)
    out = []
    for _ in range(steps):
        a = policy(x)
        x_next, r, term, trunc, _ = env.step(a)
        out.append((x, r, x_next, term, trunc, env.delays))
        x = x_next
        if term or trunc:
            break
    return out


def assert_equal(got, expected):
    assert len(got) == len(expected)
    for step, (x, r, x_next, term, trunc, delays) in zip(got, expected, strict=True):
        np.testing.assert_array_equal(step.obs, x)
        assert step.reward == r
        np.testing.assert_array_equal(step.next_obs, x_next)
        assert (step.terminated, step.truncated) == (term, trunc)
        assert step.delays == delays


@pytest.mark.parametrize("moving", [False, True])
def test_the_loop_behind_a_link_is_the_random_delay_mdp(moving):
    """Virtual clock: measured delays are the drawn ones, and every transition is
    RandomDelayMDP's with the same seed (Pendulum's time limit included)."""

    def make():
        return gym.make("Pendulum-v1")

    size = RandomDelayMDP(make(), ALPHA, KAPPA).observation_space.shape[0]
    policy = linear_policy(3, size, make().action_space)
    expected = stepped_rdmp(make, ALPHA, KAPPA, policy, 7, 300)
    loop = linked_loop(make, ALPHA, KAPPA, policy, moving=moving)
    got = list(loop.episode(seed=7))
    assert_equal(got, expected)
    assert len(got) >= 200  # up to max α more than the env's, until its last state arrives
    assert got[-1].truncated
    assert {s.delays.alpha for s in got} == {0, 1, 2, 3}
    assert {s.delays.kappa for s in got} == {0, 1, 2}
    assert loop.augment.clipped == 0


def test_rewards_and_termination_pass_the_link_as_random_delay_mdp_passes_them():
    """A terminating env: the return is the env's, overtaken states' rewards are paid once."""
    alpha = DelayDistribution.uniform(0, 4)
    policy = lambda x: np.array([x[0] % 7], np.float32)  # noqa: E731
    expected = stepped_rdmp(lambda: Counter(40), alpha, KAPPA, policy, 3, 100)
    loop = linked_loop(lambda: Counter(40), alpha, KAPPA, policy)
    got = list(loop.episode(seed=3))
    assert_equal(got, expected)
    assert got[-1].terminated
    assert not got[-1].truncated
    env = loop.world.world.env  # the link's world's env
    assert len(got) > 40
    assert sum(s.reward for s in got) == pytest.approx(sum(env.applied))


def test_the_dict_form_behind_a_link_is_the_random_delay_mdp_s():
    def make():
        return gym.make("Pendulum-v1")

    def policy(x):
        return np.tanh(x["observation"][:1] + x["actions"][-1]).astype(np.float32)

    expected = stepped_rdmp(make, ALPHA, KAPPA, policy, 5, 40, form="dict")
    loop = linked_loop(make, ALPHA, KAPPA, policy, form="dict")
    got = []
    for step in loop.episode(seed=5):
        got.append(step)
        if len(got) == 40:
            break
    for step, (x, r, x_next, _, _, delays) in zip(got, expected, strict=True):
        for key in x:
            np.testing.assert_array_equal(step.obs[key], x[key])
            np.testing.assert_array_equal(step.next_obs[key], x_next[key])
        assert step.reward == r
        assert step.delays == delays


def test_late_steps_age_the_applied_action():
    """No link, stepped world, a policy late at steps 2 and 3 (repeat): the world keeps
    applying the action sent at boundary 2, so κ and β grow by one per late step."""
    clock = VirtualClock()
    compute = times(0.5, 0.5, 2.5, 0.4, 0.5, 0.5, 0.5)
    _, steps = run(SteppedWorld(Counter(), clock), compute, steps=6, delays=(0, 3))
    assert [s.on_time for s in steps] == [True, True, False, False, True, True]
    # x_m's delays: the state of boundary m was produced by the action in force before it
    assert [s.delays for s in steps] == [
        Delays(0, 0, 1),
        Delays(0, 0, 1),
        Delays(0, 1, 1),  # boundary 3 repeats the action sent at 2
        Delays(0, 2, 2),  # boundary 4 too
        Delays(0, 0, 3),  # a new action; the state was produced by the one sent at 2
        Delays(0, 0, 1),
    ]


def test_a_late_safe_action_is_a_new_send():
    clock = VirtualClock()
    world, compute = SteppedWorld(Counter(), clock), times(0.5, 1.5, 0.5, 0.5, 0.5)
    _, steps = run(world, compute, late="safe", safe=np.zeros(1), steps=3, delays=(0, 3))
    assert [s.delays for s in steps] == [Delays(0, 0, 1)] * 3


def test_delays_beyond_the_layout_are_clipped_and_counted():
    clock = VirtualClock()
    compute = times(0.5, *[1.5] * 6, *[0.5] * 5)
    loop, steps = run(SteppedWorld(Counter(), clock), compute, steps=6, delays=(0, 1))
    assert max(s.delays.kappa for s in steps) == 1
    assert max(s.delays.beta for s in steps) == 2
    assert loop.augment.clipped > 0


@pytest.mark.parametrize(
    ("age", "steps"),
    [(0.0, 0), (0.2, 0), (0.5, 0), (0.74, 0), (0.76, 1), (1.0, 1), (1.7, 1), (1.8, 2), (-0.1, 0)],
)
def test_the_age_of_a_state_in_steps(age, steps):
    """⌊age/dt + 1/4⌋: a stepped world's (just after a boundary) and a self-moving world's
    (mid-step) states of the same step count alike."""
    assert steps_of(age * 0.02, 0.02) == steps


@pytest.mark.parametrize("moving", [False, True])
def test_on_the_wall_clock_the_measured_age_is_the_counted_one(moving):
    """A moving world ticks mid-step, a stepped one at the boundary: ⌊age/dt + 1/4⌋ gives
    the link's counted age for both (a few misses allowed: the machine is shared)."""
    clock, dt = WallClock(), 0.03
    env = gym.make("Pendulum-v1")
    world = (
        SelfMovingWorld(env, dt, clock, np.zeros(1, np.float32))
        if moving
        else SteppedWorld(env, clock)
    )
    actor = ThreadActor(lambda x: np.array([np.sin(x[2])], np.float32), clock)
    config = LoopConfig(dt=dt, delays=(ALPHA.max, KAPPA.max))
    loop = RealTimeLoop(DelayedLink(world, ALPHA, KAPPA, clock), actor, clock, config)
    steps = []
    try:
        for step in loop.episode(seed=1):
            steps.append(step)
            if len(steps) == 60:
                break
    finally:
        actor.close()
        world.close()
    agree = [s.delays.alpha == s.info["link_age"] for s in steps]
    assert sum(agree) >= 54, [(s.delays, s.info["link_age"]) for s in steps]
    assert {s.info["link_age"] for s in steps} >= {0, 1, 2}


def test_only_the_recent_sends_are_kept():
    """An episode may run for hours: the slots of old sends are not kept, and an old
    position reads the oldest kept (its delay is clipped anyway)."""
    from rtrl.realtime.delays import Recent

    recent = Recent(keep=3)
    for item in range(10, 16):
        recent.append(item)
    assert len(recent) == 6
    assert [recent[i] for i in (3, 4, 5)] == [13, 14, 15]
    assert recent[0] == 13  # older than kept: the oldest kept
    assert recent[9] == 15  # past the end: the newest
