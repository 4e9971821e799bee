"""Evaluation: deterministic episodes on seeds derived from (run seed, evaluation, episode),
exact returns and lengths, and training randomness left untouched."""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np
import pytest
import torch
from gymnasium import spaces

from rtrl.agents.sac import SAC, SACConfig
from rtrl.envs import EnvConfig, derive_seed, make_env
from rtrl.training.evaluation import EpisodeStats, evaluate


class ScriptedEnv(gym.Env[np.ndarray, np.ndarray]):
    """Reward ``a[0] + t`` at step ``t``; the observation is ``[t]``.

    Episodes alternate by reset count: even ones terminate after 3 steps, odd ones are
    truncated after 2. Records every reset seed; stepping past an episode's end raises, so
    an evaluation that does not stop at truncation fails instead of running forever.
    """

    observation_space = spaces.Box(0.0, 10.0, (1,), np.float32)
    action_space = spaces.Box(-1.0, 1.0, (1,), np.float32)

    def __init__(self) -> None:
        self.seeds: list[int | None] = []
        self.t, self.length, self.over = 0, 0, True

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None) -> Any:
        super().reset(seed=seed)
        self.length = 3 if len(self.seeds) % 2 == 0 else 2
        self.seeds.append(seed)
        self.t, self.over = 0, False
        return np.zeros(1, np.float32), {}

    def step(self, action: np.ndarray) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        assert not self.over, "stepped past the end of an episode"
        reward = float(action[0]) + self.t
        self.t += 1
        self.over = self.t == self.length
        terminated, truncated = self.over and self.length == 3, self.over and self.length == 2
        return np.array([self.t], np.float32), reward, terminated, truncated, {}


class ConstantAgent:
    """Acts ``[0.5]`` and records what it was asked."""

    def __init__(self) -> None:
        self.calls: list[tuple[float, bool]] = []

    def act(self, obs: Any, deterministic: bool = False) -> np.ndarray:
        self.calls.append((float(obs[0]), deterministic))
        return np.array([0.5], np.float32)


def test_returns_lengths_and_seeds_are_exact() -> None:
    env, agent = ScriptedEnv(), ConstantAgent()
    stats = evaluate(agent, env, episodes=3, run_seed=11, evaluation=4)  # type: ignore[arg-type]
    # terminated after 3 steps: 0.5 + 1.5 + 2.5; truncated after 2: 0.5 + 1.5
    assert stats == EpisodeStats(returns=[4.5, 2.0, 4.5], lengths=[3, 2, 3])
    assert env.seeds == [derive_seed(11, "eval", 4, episode) for episode in range(3)]
    assert agent.calls == [(t, True) for t in (0, 1, 2, 0, 1, 0, 1, 2)]  # deterministic, latest obs
    assert evaluate(agent, ScriptedEnv(), 0, 11, 4) == EpisodeStats([], [])  # type: ignore[arg-type]


def test_each_evaluation_gets_its_own_seeds() -> None:
    seeds = []
    for run_seed, evaluation in [(0, 0), (0, 1), (1, 0)]:
        env = ScriptedEnv()
        evaluate(ConstantAgent(), env, 2, run_seed, evaluation)  # type: ignore[arg-type]
        seeds.append(env.seeds)
    assert len({seed for episode_seeds in seeds for seed in episode_seeds}) == 6


def test_summary_uses_the_population_std() -> None:
    summary = EpisodeStats(returns=[4.5, 2.0, 4.5], lengths=[3, 2, 3]).summary()
    assert summary == {
        "return_mean": pytest.approx(11 / 3),
        "return_std": pytest.approx(np.sqrt(25 / 18)),  # np.std, ddof = 0 (ddof 1: √(25/12))
        "episodes": 3,
        "length_mean": pytest.approx(8 / 3),
    }
    assert all(type(summary[key]) is float for key in ("return_mean", "return_std", "length_mean"))
    empty = {"return_mean": None, "return_std": None, "episodes": 0, "length_mean": None}
    assert EpisodeStats([], []).summary() == empty


def test_a_real_agent_evaluates_reproducibly_without_touching_its_generator() -> None:
    env = make_env(EnvConfig(id="Pendulum-v1", max_episode_steps=5))
    agent = SAC.from_env(SACConfig(hidden_sizes=(8,)), env, seed=0)
    state = agent.generator.get_state()
    first = evaluate(agent, env, 2, run_seed=3, evaluation=1)
    assert torch.equal(agent.generator.get_state(), state)
    again = evaluate(agent, make_env(EnvConfig(id="Pendulum-v1", max_episode_steps=5)), 2, 3, 1)
    assert again == first
    assert first.lengths == [5, 5]
    assert evaluate(agent, env, 2, run_seed=3, evaluation=2).returns != first.returns
    assert torch.equal(agent.generator.get_state(), state)
