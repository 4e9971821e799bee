"""ActionDelay(k): k = 0 is the identity, k = 1 is RealTimeMDP, k = 3 delays by three steps."""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np
import pytest
from gymnasium import spaces

from rtrl.wrappers import ActionDelay, ObservationLayout, RealTimeMDP


def assert_same(x: Any, y: Any) -> None:
    """Exact equality of observations, flat or dict."""
    if isinstance(x, dict):
        assert x.keys() == y.keys()
        for key in x:
            assert_same(x[key], y[key])
    else:
        assert np.asarray(x).dtype == np.asarray(y).dtype
        np.testing.assert_array_equal(x, y)


def test_k0_is_the_identity(make_echo_env: Any) -> None:
    plain, delayed = gym.make("Pendulum-v1"), ActionDelay(gym.make("Pendulum-v1"), k=0)
    assert delayed.observation_space == plain.observation_space
    assert_same(delayed.reset(seed=4)[0], plain.reset(seed=4)[0])
    for action in np.random.default_rng(0).uniform(-2, 2, (10, 1)).astype(np.float32):
        expected, got = plain.step(action), delayed.step(action)
        assert_same(got[0], expected[0])
        assert got[1:4] == expected[1:4]
    assert delayed.observation_layout == ObservationLayout(
        "flat", slice(0, 3), slice(3, 3), 1, 0, 3
    )
    unbounded = spaces.Box(-np.inf, np.inf, (2,), np.float32)
    echo = ActionDelay(make_echo_env(unbounded), k=0)  # c is never used: none needed
    echo.reset(seed=0)
    *_, info = echo.step(np.array([0.5, 0.5], np.float32))  # applied at once
    np.testing.assert_array_equal(info["applied"], [0.5, 0.5])


@pytest.mark.parametrize("k", [0, 1, 3])
def test_flags_and_rewards_pass_through_for_every_k(
    make_echo_env: Any, numpy_scalars: Any, k: int
) -> None:
    # numpy scalars in, Python float/bool out; [1, 1] (chosen first) terminates when applied
    env = ActionDelay(numpy_scalars(make_echo_env(terminate_at=1.5, max_steps=5)), k=k)
    assert env.reset(seed=3)[1] == {"seed": 3}  # reset info passes through too
    one, zero = np.ones(2, np.float32), np.zeros(2, np.float32)
    applied = [zero] * k + [one] + [zero] * 4  # c = 0, the centre
    for t in range(5):
        _, reward, terminated, truncated, info = env.step(one if t == 0 else zero)
        np.testing.assert_array_equal(info["applied"], applied[t])
        assert (terminated, truncated) == (t == k, t == 4)  # the time limit is the 5th step
        state = applied[t - 1] if t > 0 else zero  # EchoEnv's s_t echoes a_{t-1}
        assert reward == float(np.sum(state) + 10 * np.sum(applied[t]))
        assert (type(reward), type(terminated), type(truncated)) == (float, bool, bool)


def test_step_before_reset_raises(make_echo_env: Any) -> None:
    env = ActionDelay(make_echo_env(), k=2)
    with pytest.raises(gym.error.ResetNeeded):
        env.step(np.zeros(2, np.float32))
    assert env.unwrapped.steps == 0


def test_layout_round_trips_and_bounds_pending_indices(make_echo_env: Any) -> None:
    layout = ActionDelay(make_echo_env(), k=3, observation="dict").observation_layout
    assert layout.to_dict() == {
        "form": "dict",
        "state": [0, 2],
        "action": [2, 8],
        "action_dim": 2,
        "num_actions": 3,
        "size": 8,
    }
    assert ObservationLayout.from_dict(layout.to_dict()) == layout
    assert layout.next_action(2) == slice(6, 8)  # the newest pending action
    for bad in (-1, 3):
        with pytest.raises(ValueError, match=rf"index must be in \[0, 3\), got {bad}"):
            layout.next_action(bad)


@pytest.mark.parametrize("form", ["flat", "dict"])
@pytest.mark.parametrize("env_id", ["Pendulum-v1", "CartPole-v1"])
def test_k1_equals_real_time_mdp(env_id: str, form: str) -> None:
    rtmdp = RealTimeMDP(gym.make(env_id), observation=form)  # type: ignore[arg-type]
    delay = ActionDelay(gym.make(env_id), k=1, observation=form)  # type: ignore[arg-type]
    assert delay.observation_space == rtmdp.observation_space
    assert delay.observation_layout == rtmdp.observation_layout
    assert_same(delay.reset(seed=5)[0], rtmdp.reset(seed=5)[0])
    rtmdp.action_space.seed(0)
    for _ in range(30):
        action = rtmdp.action_space.sample()
        if isinstance(rtmdp.action_space, spaces.Box):
            action = action * 2  # some outside the space: both clip the same way
        expected, got = rtmdp.step(action), delay.step(action)
        assert_same(got[0], expected[0])
        assert got[1:4] == expected[1:4]
        if got[2] or got[3]:
            assert_same(delay.reset()[0], rtmdp.reset()[0])


def test_k3_applies_the_action_chosen_three_steps_earlier(make_echo_env: Any) -> None:
    c = np.array([0.1, 0.2], np.float32)
    env = ActionDelay(make_echo_env(), k=3, initial_action=c)
    layout = env.observation_layout
    assert layout == ObservationLayout("flat", slice(0, 2), slice(2, 8), 2, 3, 8)
    obs, _ = env.reset(seed=0)
    np.testing.assert_array_equal(obs, [0, 0, *c, *c, *c])
    chosen = np.random.default_rng(2).uniform(-1, 1, (8, 2)).astype(np.float32)
    for t, action in enumerate(chosen):
        obs, *_, info = env.step(action)
        np.testing.assert_array_equal(info["applied"], c if t < 3 else chosen[t - 3])
        np.testing.assert_array_equal(obs[layout.state], info["applied"])
        history = [c] * 3 + list(chosen[: t + 1])
        for i in range(3):  # pending, oldest first
            np.testing.assert_array_equal(obs[layout.next_action(i)], history[-3 + i])


def test_dict_form_stacks_pending_actions(make_echo_env: Any) -> None:
    env = ActionDelay(make_echo_env(spaces.Discrete(4, start=2)), k=3, observation="dict")
    assert env.observation_space["action"] == spaces.MultiDiscrete([4] * 3, start=[2] * 3)
    env.reset(seed=0)
    obs, *_ = env.step(5)
    np.testing.assert_array_equal(obs["action"], [2, 2, 5])
    assert env.observation_space.contains(obs)
    box_env = ActionDelay(make_echo_env(), k=2, observation="dict")
    obs, _ = box_env.reset(seed=0)
    assert obs["action"].shape == (2, 2)
    assert box_env.observation_space.contains(obs)


def test_spec_round_trips_with_k() -> None:
    env = ActionDelay(gym.make("CartPole-v1"), k=2, initial_action=np.int64(1))
    assert env.spec is not None
    assert env.spec.additional_wrappers[-1].kwargs == {
        "k": 2,
        "initial_action": 1,
        "observation": "flat",
    }
    rebuilt = gym.make(env.spec)
    assert isinstance(rebuilt, ActionDelay)
    assert rebuilt.k == 2
    assert_same(rebuilt.reset(seed=1)[0], env.reset(seed=1)[0])


@pytest.mark.parametrize(
    ("k", "error", "message"),
    [
        (-1, ValueError, "-1"),
        (1.5, TypeError, "1.5"),
        (True, TypeError, "True"),
        ("2", TypeError, "'2'"),
    ],
)
def test_bad_k_raises_naming_the_value(k: Any, error: type[Exception], message: str) -> None:
    with pytest.raises(error, match=f"k must be a non-negative int, got {message}"):
        ActionDelay(gym.make("Pendulum-v1"), k=k)


def test_numpy_integer_k_is_accepted() -> None:
    assert ActionDelay(gym.make("Pendulum-v1"), k=np.int64(2)).k == 2
