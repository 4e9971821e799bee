"""RealTimeMDP semantics (Def. 4) on an action-echoing env, spaces, spec, vectorisation, errors."""

from __future__ import annotations

import re
from typing import Any

import gymnasium as gym
import numpy as np
import pytest
from gymnasium import spaces

from rtrl.wrappers import ObservationLayout, RealTimeMDP

C = np.array([0.25, -0.5], dtype=np.float32)


def parts(env: gym.Env[Any, Any], obs: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    layout = env.get_wrapper_attr("observation_layout")
    return obs[layout.state], obs[layout.action]


def test_applies_the_action_chosen_one_step_earlier(make_echo_env: Any) -> None:
    env = RealTimeMDP(make_echo_env(), initial_action=C)
    obs, _ = env.reset(seed=0)
    np.testing.assert_array_equal(obs, [0.0, 0.0, 0.25, -0.5])  # (s_0, c)
    chosen = np.random.default_rng(0).uniform(-1, 1, (6, 2)).astype(np.float32)
    for t, action in enumerate(chosen):
        obs, *_, info = env.step(action)
        expected_applied = C if t == 0 else chosen[t - 1]
        np.testing.assert_array_equal(info["applied"], expected_applied)
        state, pending = parts(env, obs)
        np.testing.assert_array_equal(state, expected_applied)  # s_{t+1} echoes a_t
        np.testing.assert_array_equal(pending, action)  # a_{t+1} = â_t


def test_reset_restores_the_initial_action(make_echo_env: Any) -> None:
    env = RealTimeMDP(make_echo_env(), initial_action=C)
    env.reset(seed=0)
    env.step(np.array([0.9, 0.9], dtype=np.float32))
    obs, _ = env.reset()
    np.testing.assert_array_equal(parts(env, obs)[1], C)
    *_, info = env.step(np.array([0.1, 0.1], dtype=np.float32))
    np.testing.assert_array_equal(info["applied"], C)


def test_reward_is_r_of_state_and_applied_action(make_echo_env: Any) -> None:
    env = RealTimeMDP(make_echo_env(), initial_action=C)
    obs, _ = env.reset(seed=0)
    for action in np.random.default_rng(1).uniform(-1, 1, (5, 2)).astype(np.float32):
        s, a = parts(env, obs)
        obs, reward, terminated, truncated, _ = env.step(action)
        assert type(reward) is float
        assert reward == float(np.sum(s) + 10 * np.sum(a))  # r_t = r(s_t, a_t), not r(s_t, â_t)
        assert type(terminated) is bool
        assert type(truncated) is bool


def test_termination_and_truncation_pass_through(make_echo_env: Any) -> None:
    env = RealTimeMDP(make_echo_env(terminate_at=1.5))
    env.reset(seed=0)
    flags = [env.step(np.array(a, dtype=np.float32))[2] for a in ([1, 1], [0, 0], [1, 1])]
    assert flags == [False, True, False]  # terminates when [1, 1] is *applied*, one step later
    env = RealTimeMDP(make_echo_env(max_steps=3))
    env.reset(seed=0)
    truncated = [env.step(np.zeros(2, np.float32))[3] for _ in range(3)]
    assert truncated == [False, False, True]


def test_stored_action_is_a_copy(make_echo_env: Any) -> None:
    env = RealTimeMDP(make_echo_env(), observation="dict")
    env.reset(seed=0)
    action = np.array([0.3, -0.2], dtype=np.float32)
    obs, *_ = env.step(action)
    action[:] = 0.9  # the caller reuses its buffer
    obs["action"][:] = -0.9  # ... and scribbles on the observation
    *_, info = env.step(np.zeros(2, np.float32))
    np.testing.assert_array_equal(info["applied"], np.array([0.3, -0.2], np.float32))


def test_box_actions_are_clipped_before_they_are_stored(make_echo_env: Any) -> None:
    env = RealTimeMDP(make_echo_env())
    env.reset(seed=0)
    obs, *_ = env.step(np.array([5.0, -7.0]))  # float64, outside [-1, 1]
    np.testing.assert_array_equal(parts(env, obs)[1], [1.0, -1.0])
    assert env.observation_space.contains(obs)
    *_, info = env.step(np.zeros(2, np.float32))
    np.testing.assert_array_equal(info["applied"], np.array([1.0, -1.0], np.float32))


def test_discrete_actions_are_one_hot_and_start_is_the_default(make_echo_env: Any) -> None:
    env = RealTimeMDP(make_echo_env(spaces.Discrete(3, start=1)))
    obs, _ = env.reset(seed=0)
    np.testing.assert_array_equal(obs, [1, 0, 0, 1, 0, 0])  # s_0 = start, c = start
    obs, *_ = env.step(3)
    np.testing.assert_array_equal(obs, [1, 0, 0, 0, 0, 1])
    obs, *_, info = env.step(np.int64(2))
    assert info["applied"] == 3
    np.testing.assert_array_equal(obs, [0, 0, 1, 0, 1, 0])
    assert env.observation_layout == ObservationLayout("flat", slice(0, 3), slice(3, 6), 3, 1, 6)


def test_spaces_and_default_initial_action(make_echo_env: Any) -> None:
    env = RealTimeMDP(gym.make("Pendulum-v1"))
    assert env.observation_space == spaces.Box(
        np.array([-1, -1, -8, -2], np.float32), np.array([1, 1, 8, 2], np.float32)
    )
    np.testing.assert_array_equal(env.initial_action, np.zeros(1, np.float32))
    env = RealTimeMDP(gym.make("Pendulum-v1"), observation="dict")
    assert env.observation_space == spaces.Dict(
        [("observation", env.env.observation_space), ("action", env.env.action_space)]
    )
    box = spaces.Box(np.array([0.0, -2.0]), np.array([1.0, 4.0]), dtype=np.float64)
    centre = RealTimeMDP(make_echo_env(box)).initial_action
    assert centre.dtype == np.float64
    np.testing.assert_array_equal(centre, [0.5, 1.0])


def test_given_initial_action_is_cast_and_validated() -> None:
    env = RealTimeMDP(gym.make("Pendulum-v1"), initial_action=[1.5])
    assert env.initial_action.dtype == np.float32
    obs, _ = env.reset(seed=0)
    assert obs[-1] == np.float32(1.5)
    assert RealTimeMDP(gym.make("CartPole-v1"), initial_action=1.0).initial_action == 1


def test_layout_is_exposed_through_outer_wrappers() -> None:
    env = gym.wrappers.TimeLimit(RealTimeMDP(gym.make("Pendulum-v1")), 10)
    layout = env.get_wrapper_attr("observation_layout")
    assert layout == ObservationLayout("flat", slice(0, 3), slice(3, 4), 1, 1, 4)
    assert layout.next_action() == slice(3, 4)
    assert ObservationLayout.from_dict(layout.to_dict()) == layout
    dict_env = RealTimeMDP(gym.make("Pendulum-v1"), observation="dict")
    assert dict_env.observation_layout == ObservationLayout(
        "dict", slice(0, 3), slice(3, 4), 1, 1, 4
    )
    obs, _ = dict_env.reset(seed=0)
    flat = spaces.flatten(dict_env.observation_space, obs)
    np.testing.assert_array_equal(flat[dict_env.observation_layout.state], obs["observation"])


@pytest.mark.parametrize("initial_action", [np.array([0.5], np.float32), None])
def test_spec_round_trips(initial_action: np.ndarray | None) -> None:
    env = RealTimeMDP(gym.make("Pendulum-v1"), initial_action=initial_action, observation="dict")
    assert env.spec is not None
    env.spec.to_json()  # JSON-safe: the array was recorded as a list
    rebuilt = gym.make(env.spec)
    assert isinstance(rebuilt, RealTimeMDP)
    assert rebuilt.spec == env.spec
    obs, rebuilt_obs = env.reset(seed=3)[0], rebuilt.reset(seed=3)[0]
    np.testing.assert_array_equal(obs["action"], rebuilt_obs["action"])
    np.testing.assert_array_equal(obs["observation"], rebuilt_obs["observation"])


def test_make_vec_autoreset_restores_the_initial_action() -> None:
    envs = gym.make_vec(
        "CartPole-v1", num_envs=1, vectorization_mode="sync", wrappers=[RealTimeMDP]
    )
    obs, _ = envs.reset(seed=0)
    np.testing.assert_array_equal(obs[0, 4:], [1, 0])  # c = 0, one-hot
    ones = np.ones(1, dtype=np.int64)
    for _ in range(100):
        obs, _, terminated, _, _ = envs.step(ones)
        np.testing.assert_array_equal(obs[0, 4:], [0, 1])  # â = 1 stored
        if terminated[0]:
            break
    assert terminated[0]
    obs, reward, terminated, truncated, _ = envs.step(ones)  # next-step autoreset
    np.testing.assert_array_equal(obs[0, 4:], [1, 0])  # (s_0, c): the stored action is c again
    assert reward[0] == 0.0
    assert not terminated[0]
    assert not truncated[0]


def test_bad_arguments_raise_clear_errors(make_echo_env: Any, make_sample_env: Any) -> None:
    box = spaces.Box(-1.0, 1.0, (1,), np.float32)
    with pytest.raises(ValueError, match="'pixels'"):
        RealTimeMDP(make_echo_env(), observation="pixels")  # type: ignore[arg-type]
    with pytest.raises(ValueError, match=r"observation='flat'.*Text.*use observation='dict'"):
        RealTimeMDP(make_sample_env(spaces.Text(5), box))
    graph = spaces.Graph(spaces.Box(0.0, 1.0, (2,)), None)
    for form in ("flat", "dict"):
        with pytest.raises(ValueError, match="Graph"):
            RealTimeMDP(make_sample_env(graph, box), observation=form)
    RealTimeMDP(make_sample_env(spaces.Text(5), box), observation="dict")  # Text is fine there
    unbounded = spaces.Box(-np.inf, np.inf, (2,), np.float32)
    with pytest.raises(ValueError, match=r"unbounded.*initial_action"):
        RealTimeMDP(make_echo_env(unbounded))
    RealTimeMDP(make_echo_env(unbounded), initial_action=[0.0, 7.0])
    with pytest.raises(ValueError, match=re.escape("initial_action array([5.]")):
        RealTimeMDP(gym.make("Pendulum-v1"), initial_action=np.array([5.0]))
    with pytest.raises(ValueError, match="initial_action 2 "):
        RealTimeMDP(gym.make("CartPole-v1"), initial_action=2)
    with pytest.raises(ValueError, match=r"initial_action 0\.5 "):
        RealTimeMDP(gym.make("CartPole-v1"), initial_action=0.5)
    with pytest.raises(ValueError, match=r"MultiDiscrete"):
        RealTimeMDP(make_echo_env(spaces.MultiDiscrete([2, 2])))  # type: ignore[arg-type]


def test_bad_actions_raise_before_the_env_steps(make_echo_env: Any) -> None:
    env = RealTimeMDP(make_echo_env(spaces.Discrete(3)))
    env.reset(seed=0)
    with pytest.raises(ValueError, match="action 3 is outside"):
        env.step(3)
    assert env.unwrapped.steps == 0
    env = RealTimeMDP(make_echo_env())
    env.reset(seed=0)
    with pytest.raises(ValueError, match=r"shape \(3,\)"):
        env.step(np.zeros(3, np.float32))
    with pytest.raises(ValueError, match="NaN"):
        env.step(np.array([np.nan, 0.0], np.float32))
