"""Deterministic evaluation on its own env instance, in the same setting as training."""

from __future__ import annotations

from typing import NamedTuple

import gymnasium as gym
import numpy as np

from rtrl.agents import Agent
from rtrl.envs import derive_seed


class EpisodeStats(NamedTuple):
    """Returns and lengths of a set of episodes."""

    returns: list[float]
    lengths: list[int]

    def summary(self) -> dict[str, float | int | None]:
        """``return_mean``, ``return_std``, ``episodes``, ``length_mean`` (None if empty)."""
        if not self.returns:
            return {"return_mean": None, "return_std": None, "episodes": 0, "length_mean": None}
        return {
            "return_mean": float(np.mean(self.returns)),
            "return_std": float(np.std(self.returns)),
            "episodes": len(self.returns),
            "length_mean": float(np.mean(self.lengths)),
        }


def evaluate(
    agent: Agent, env: gym.Env, episodes: int, run_seed: int, evaluation: int
) -> EpisodeStats:
    """Run ``episodes`` deterministic episodes; env seeds come from ``(run_seed, evaluation)``.

    The deterministic policy draws no random numbers, so training randomness is untouched.
    """
    stats = EpisodeStats([], [])
    for episode in range(episodes):
        obs, _ = env.reset(seed=derive_seed(run_seed, "eval", evaluation, episode))
        total, length, done = 0.0, 0, False
        while not done:
            obs, reward, terminated, truncated, _ = env.step(agent.act(obs, deterministic=True))
            total += float(reward)
            length += 1
            done = terminated or truncated
        stats.returns.append(total)
        stats.lengths.append(length)
    return stats
