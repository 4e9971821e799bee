"""make_env builds the documented wrapper stack; derive_seed is the documented rule."""

from __future__ import annotations

import numpy as np
import pytest
from gymnasium import spaces

from rtrl.envs import EnvConfig, EnvError, derive_seed, make_env
from rtrl.wrappers import RealTimeMDP


def test_real_time_stack_on_pendulum() -> None:
    env = make_env(EnvConfig(id="Pendulum-v1"))
    assert isinstance(env, RealTimeMDP)
    assert isinstance(env.action_space, spaces.Box)
    np.testing.assert_array_equal(env.action_space.low, [-1.0])
    np.testing.assert_array_equal(env.action_space.high, [1.0])
    assert env.observation_space.dtype == np.float32
    obs, _ = env.reset(seed=0)
    assert obs.dtype == np.float32
    assert obs.shape == (4,)  # cos, sin, angular velocity, pending action
    assert obs[-1] == 0.0  # the initial action is the centre of [-1, 1]
    assert env.spec is not None
    assert env.spec.max_episode_steps == 200


def test_rescaled_action_reaches_the_env_bounds() -> None:
    env = make_env(EnvConfig(id="Pendulum-v1", real_time=False))
    env.reset(seed=0)
    # Pendulum's torque bound is 2: an action of 1 must be applied as torque 2.
    env.step(np.array([1.0], dtype=np.float32))
    assert env.unwrapped.last_u == pytest.approx(2.0)  # type: ignore[attr-defined]


def test_turn_based_env_is_not_wrapped_in_rtmdp() -> None:
    env = make_env(EnvConfig(id="Pendulum-v1", real_time=False, max_episode_steps=7))
    assert not isinstance(env, RealTimeMDP)
    obs, _ = env.reset(seed=0)
    assert obs.shape == (3,)
    for _ in range(6):
        assert not env.step(env.action_space.sample())[3]
    assert env.step(env.action_space.sample())[3]  # truncated at the 7th step


def test_unknown_id_suggests_close_matches() -> None:
    with pytest.raises(EnvError, match=r"'Pendulm-v1'.*Pendulum-v1"):
        make_env(EnvConfig(id="Pendulm-v1"))


def test_discrete_actions_are_refused() -> None:
    with pytest.raises(EnvError, match=r"CartPole-v1.*Discrete.*Box"):
        make_env(EnvConfig(id="CartPole-v1"))


def test_bad_time_limit() -> None:
    with pytest.raises(EnvError, match="max_episode_steps must be positive, got 0"):
        make_env(EnvConfig(max_episode_steps=0))


def test_derive_seed_is_pinned() -> None:
    # The rule is part of the run format: changing it changes every run's future.
    assert derive_seed(0, "train", 0) == derive_seed(0, "train", 0)
    assert len({derive_seed(s, name, i) for s in (0, 1) for name in "ab" for i in (0, 1)}) == 8
    assert derive_seed(7, "buffer") == int(
        np.random.SeedSequence([7, 828043506]).generate_state(1)[0]
    )
    with pytest.raises(ValueError, match="-1"):
        derive_seed(-1, "train")
