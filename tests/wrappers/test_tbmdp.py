"""TurnBasedMDP semantics (paper appendix, Def. of TBMDP(E)) on the action-echoing env."""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np
import pytest
from gymnasium import spaces

from rtrl.wrappers import RealTimeMDP, TurnBasedMDP


def test_turns_alternate_and_the_world_waits_at_b0(make_echo_env: Any) -> None:
    env = TurnBasedMDP(make_echo_env())
    obs, _ = env.reset(seed=0)
    np.testing.assert_array_equal(obs, [0, 0, 0])  # s_0 ⊕ b, b = 0
    obs, reward, terminated, truncated, info = env.step(np.array([0.5, 0.5], np.float32))
    np.testing.assert_array_equal(obs, [0, 0, 1])  # action ignored, s held, b → 1
    assert (reward, terminated, truncated, info) == (0.0, False, False, {})
    assert env.unwrapped.steps == 0
    obs, reward, *_, info = env.step(np.array([0.25, -0.5], np.float32))
    np.testing.assert_array_equal(obs, [0.25, -0.5, 0])  # E stepped with this action, b → 0
    assert reward == 10 * (0.25 - 0.5)
    assert type(reward) is float
    np.testing.assert_array_equal(info["applied"], np.array([0.25, -0.5], np.float32))
    obs, reward, *_ = env.step(np.array([1.0, 1.0], np.float32))
    np.testing.assert_array_equal(obs, [0.25, -0.5, 1])
    assert reward == 0.0
    assert env.unwrapped.steps == 1


def test_flags_pass_through_at_b1_only(make_echo_env: Any, numpy_scalars: Any) -> None:
    # numpy scalars from E come out as Python float/bool
    env = TurnBasedMDP(numpy_scalars(make_echo_env(terminate_at=1.5, max_steps=2)))
    assert env.reset(seed=3)[1] == {"seed": 3}  # reset info passes through
    one = np.ones(2, np.float32)
    steps = [env.step(one)[1:4] for _ in range(4)]
    assert [flags for _, *flags in steps] == [
        [False, False],
        [True, False],
        [False, False],
        [True, True],
    ]
    assert [reward for reward, *_ in steps] == [0.0, 20.0, 0.0, 22.0]  # r(s, a) at b = 1 only
    assert all([type(x) for x in step] == [float, bool, bool] for step in steps)


def test_step_before_reset_raises(make_echo_env: Any) -> None:
    env = TurnBasedMDP(make_echo_env())
    with pytest.raises(gym.error.ResetNeeded):
        env.step(np.zeros(2, np.float32))


def test_dict_form_and_copies(make_echo_env: Any) -> None:
    env = TurnBasedMDP(make_echo_env(), observation="dict")
    assert env.observation_space == spaces.Dict(
        [("observation", env.env.observation_space), ("turn", spaces.Discrete(2))]
    )
    obs, _ = env.reset(seed=0)
    assert obs["turn"] == 0
    assert type(obs["turn"]) is np.int64  # an element of Discrete(2), as Gymnasium's
    assert env.observation_space.contains(obs)
    obs["observation"][:] = 0.7  # mutating a returned observation does not change the held s
    obs, *_ = env.step(np.zeros(2, np.float32))
    np.testing.assert_array_equal(obs["observation"], [0, 0])
    assert obs["turn"] == 1


def test_discrete_state_is_one_hot_in_the_flat_form(make_echo_env: Any) -> None:
    env = TurnBasedMDP(make_echo_env(spaces.Discrete(3)))
    assert env.observation_space == spaces.Box(0.0, 1.0, (4,), np.float32)
    env.reset(seed=0)
    env.step(0)
    obs, *_ = env.step(2)
    np.testing.assert_array_equal(obs, [0, 0, 1, 0])


def test_in_real_time_the_b0_choice_is_applied_at_b1(make_echo_env: Any) -> None:
    env = RealTimeMDP(TurnBasedMDP(make_echo_env()))
    obs, _ = env.reset(seed=0)
    layout = env.observation_layout
    assert layout.state == slice(0, 3)  # s ⊕ b
    chosen = np.array([0.75, -0.25], np.float32)
    obs, *_ = env.step(chosen)  # b = 0: the world waits while â is chosen from s_0
    assert obs[2] == 1.0
    obs, reward, *_, info = env.step(np.zeros(2, np.float32))  # b = 1: â is applied
    np.testing.assert_array_equal(info["applied"], chosen)
    assert reward == float(10 * np.sum(chosen))


def test_bad_arguments(make_sample_env: Any) -> None:
    box = spaces.Box(-1.0, 1.0, (1,), np.float32)
    with pytest.raises(ValueError, match="Text"):
        TurnBasedMDP(make_sample_env(spaces.Text(4), box))
    with pytest.raises(ValueError, match="'both'"):
        TurnBasedMDP(gym.make("Pendulum-v1"), observation="both")  # type: ignore[arg-type]
    graph = spaces.Graph(spaces.Box(0.0, 1.0, (2,)), None)
    env = TurnBasedMDP(make_sample_env(graph, box), observation="dict")  # any space in dict
    obs, _ = env.reset(seed=0)
    assert env.observation_space.contains(obs)


def test_spec_round_trips() -> None:
    env = TurnBasedMDP(gym.make("Pendulum-v1"), observation="dict")
    rebuilt = gym.make(env.spec)  # type: ignore[arg-type]
    assert isinstance(rebuilt, TurnBasedMDP)
    assert rebuilt.form == "dict"
