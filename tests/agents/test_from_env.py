"""``from_env``: the layout is read through pass-through wrappers; RTAC refuses observation
wrappers outside ``RealTimeMDP`` (it writes raw ``ã`` into the stored observations)."""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.wrappers import (
    NormalizeObservation,
    OrderEnforcing,
    PassiveEnvChecker,
    RecordEpisodeStatistics,
    TimeLimit,
    TransformObservation,
)

from rtrl.agents import RTAC, SAC
from rtrl.envs import EnvConfig, make_env
from rtrl.wrappers import ActionDelay, RealTimeMDP
from tests.agents.agent_testlib import rtac_config, sac_config


def pendulum() -> gym.Env[Any, Any]:
    """Turn-based Pendulum as rtrl builds it (float32 observations, actions in [-1, 1])."""
    return make_env(EnvConfig(id="Pendulum-v1", real_time=False))


class OwnSpace(gym.Wrapper[Any, Any, Any, Any]):
    """A plain wrapper that sets an observation space of its own (here an equal one)."""

    def __init__(self, env: gym.Env[Any, Any]) -> None:
        super().__init__(env)
        self.observation_space = env.observation_space


def same_space_transform(env: gym.Env[Any, Any]) -> gym.Env[Any, Any]:
    """An ``ObservationWrapper`` that keeps the inner space but changes the values."""
    return TransformObservation(env, lambda obs: 2.0 * obs, None)


@pytest.mark.parametrize(
    ("wrap", "culprit"),
    [
        (NormalizeObservation, "NormalizeObservation"),
        (lambda env: TimeLimit(NormalizeObservation(env), 50), "NormalizeObservation"),
        (same_space_transform, "TransformObservation"),
        (OwnSpace, "OwnSpace"),
    ],
    ids=["normalize", "under-a-time-limit", "same-space-transform", "own-space"],
)
def test_rtac_refuses_observation_wrappers_outside_rtmdp(wrap: Any, culprit: str) -> None:
    env = wrap(RealTimeMDP(pendulum()))
    with pytest.raises(ValueError, match=culprit) as info:
        RTAC.from_env(rtac_config(), env)
    message = str(info.value)
    assert "\n" not in message
    assert "outside RealTimeMDP" in message
    assert "RealTimeMDP outermost" in message
    assert "RealTimeMDP(NormalizeObservation(env))" in message


def test_rtac_refuses_observation_wrappers_outside_action_delay() -> None:
    env = NormalizeObservation(ActionDelay(pendulum(), 1))
    with pytest.raises(ValueError, match="outside ActionDelay"):
        RTAC.from_env(rtac_config(), env)


@pytest.mark.parametrize(
    "wrap",
    [
        lambda env: RealTimeMDP(env),
        lambda env: TimeLimit(RealTimeMDP(env), 50),
        lambda env: RecordEpisodeStatistics(OrderEnforcing(PassiveEnvChecker(RealTimeMDP(env)))),
        lambda env: RealTimeMDP(NormalizeObservation(env)),  # observation wrappers inside
        lambda env: TimeLimit(RealTimeMDP(same_space_transform(OwnSpace(env))), 50),
    ],
    ids=["bare", "time-limit", "pass-through", "normalize-inside", "inside-and-outside"],
)
def test_rtac_accepts_pass_through_wrappers_outside_rtmdp(wrap: Any) -> None:
    inner = pendulum()
    env = wrap(inner)
    agent = RTAC.from_env(rtac_config(), env)
    assert agent.layout == RealTimeMDP(inner).observation_layout
    obs, _ = env.reset(seed=0)
    assert agent.act(obs).shape == (1,)


def test_rtac_accepts_make_env() -> None:
    env = make_env(EnvConfig(id="Pendulum-v1", real_time=True))
    agent = RTAC.from_env(rtac_config(), env)
    assert agent.layout == env.get_wrapper_attr("observation_layout")


def test_sac_accepts_observation_wrappers_outside_rtmdp() -> None:
    """SAC reads nothing from the layout (it records it in checkpoints only)."""
    env = NormalizeObservation(RealTimeMDP(pendulum()))
    agent = SAC.from_env(sac_config(), env)
    assert agent.layout == env.get_wrapper_attr("observation_layout")
    obs, _ = env.reset(seed=0)
    assert np.all(np.abs(agent.act(obs)) <= 1.0)
