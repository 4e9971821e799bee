"""``PreviousAction``: the turn-based env with the last applied action in its observation."""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np
import pytest

from rtrl.wrappers import PreviousAction


def test_action_is_applied_at_once_and_shown_next(make_echo_env: Any) -> None:
    """In EchoEnv the state is the last applied action: here it equals the shown action."""
    env = PreviousAction(make_echo_env())
    obs, _ = env.reset(seed=0)
    np.testing.assert_array_equal(obs, [0.0, 0.0, 0.0, 0.0])  # s_0 = 0, c = 0
    chosen = [np.array([0.5, -0.5]), np.array([2.0, 0.25]), np.array([-0.1, 0.1])]
    for action in chosen:
        obs, reward, _, _, info = env.step(action.astype(np.float32))
        applied = np.clip(action, -1.0, 1.0).astype(np.float32)
        np.testing.assert_array_equal(info["applied"], applied)  # applied now, not later
        np.testing.assert_array_equal(obs[:2], applied)  # s_{t+1}
        np.testing.assert_array_equal(obs[2:], applied)  # a_t, shown at t + 1
        assert isinstance(reward, float)


def test_dict_form_merges_a_dict_state(make_echo_env: Any) -> None:
    inner = gym.wrappers.TransformObservation(
        make_echo_env(),
        lambda s: {"pos": s},
        gym.spaces.Dict({"pos": gym.spaces.Box(-1.0, 1.0, (2,), np.float32)}),
    )
    env = PreviousAction(inner, initial_action=[0.25, 0.5], observation="dict")
    assert list(env.observation_space) == ["pos", "action"]
    obs, _ = env.reset(seed=0)
    np.testing.assert_array_equal(obs["action"], [0.25, 0.5])  # c
    obs, *_ = env.step(np.array([-0.75, 1.0], np.float32))
    np.testing.assert_array_equal(obs["action"], [-0.75, 1.0])
    assert env.observation_space.contains(obs)


def test_the_shown_action_is_a_copy(make_echo_env: Any) -> None:
    env = PreviousAction(make_echo_env())
    env.reset(seed=0)
    action = np.array([0.5, 0.5], np.float32)
    obs, *_ = env.step(action)
    action[:] = -1.0
    obs[2:] = 9.0
    obs, *_ = env.step(np.zeros(2, np.float32))
    np.testing.assert_array_equal(obs[2:], [0.0, 0.0])


def test_refusals(make_echo_env: Any) -> None:
    with pytest.raises(ValueError, match="outside the action space"):
        PreviousAction(make_echo_env(), initial_action=[3.0, 0.0])
    with pytest.raises(ValueError, match="'flat' or 'dict'"):
        PreviousAction(make_echo_env(), observation="nested")  # type: ignore[arg-type]
    env = PreviousAction(make_echo_env())
    with pytest.raises(gym.error.ResetNeeded):
        env.step(np.zeros(2, np.float32))
