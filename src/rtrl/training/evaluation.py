"""Deterministic evaluation on its own env instance, in the same setting as training:
a number of episodes, or whole episodes until a number of env steps (the paper's protocol)."""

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
    agent: Agent,
    env: gym.Env,
    episodes: int,
    run_seed: int,
    evaluation: int,
    *,
    steps: int = 0,
) -> EpisodeStats:
    """Run deterministic episodes; env seeds come from ``(run_seed, evaluation, episode)``.

    ``steps`` 0 runs ``episodes`` episodes. ``steps`` > 0 is the paper's protocol (Section
    "Experiments": the test return is the average return over 100 000 steps of the
    deterministic policy): whole episodes, never cut, until at least ``steps`` env steps
    are done, i.e. the fewest episodes that reach it; ``episodes`` is then ignored. Episode
    ``i`` resets with the same seed either way. The deterministic policy draws no random
    numbers, so training randomness is untouched.
    """
    stats = EpisodeStats([], [])
    while not _complete(stats, episodes, steps):
        seed = derive_seed(run_seed, "eval", evaluation, len(stats.lengths))
        obs, _ = env.reset(seed=seed)
        total, length, done = 0.0, 0, False
        while not done:
            obs, reward, terminated, truncated, _ = env.step(agent.act(obs, deterministic=True))
            total += float(reward)
            length += 1
            done = terminated or truncated
        stats.returns.append(total)
        stats.lengths.append(length)
    return stats


def _complete(stats: EpisodeStats, episodes: int, steps: int) -> bool:
    """``steps`` > 0: at least ``steps`` env steps done; else ``episodes`` episodes done."""
    return sum(stats.lengths) >= steps if steps > 0 else len(stats.lengths) >= episodes
