"""``make_env``: a Gymnasium id turned into the env an rtrl agent trains on.

The wrapper stack (innermost first) is fixed, so that agents always see the same thing:

1. ``gymnasium.make(id)`` with the env's own time limit (or ``max_episode_steps``);
2. observations cast to float32 (``DtypeObservation``);
3. actions rescaled to ``[-1, 1]`` (``RescaleAction``), matching the tanh policy;
4. ``RealTimeMDP`` outermost when ``real_time`` (paper Def. 4), so the stored action is the
   rescaled one and its initial value is the centre of the action space, i.e. zero.
"""

from __future__ import annotations

import difflib
from dataclasses import dataclass

import gymnasium as gym
import numpy as np
from gymnasium import spaces
from gymnasium.wrappers import DtypeObservation, RescaleAction

from rtrl.wrappers import RealTimeMDP


@dataclass(frozen=True)
class EnvConfig:
    """Which environment to build and in which interaction setting."""

    id: str = "Pendulum-v1"
    """Any registered Gymnasium id with a continuous (Box) action space, MuJoCo included."""

    real_time: bool = True
    """Wrap in RealTimeMDP (the action chosen at step t is applied at t+1)."""

    max_episode_steps: int | None = None
    """Time limit per episode; None keeps the env's registered limit."""


class EnvError(ValueError):
    """A user-facing problem with the requested environment (one clear line)."""


def check_env_id(env_id: str) -> None:
    """Raise :class:`EnvError` with close matches when ``env_id`` is not registered."""
    if env_id in gym.registry:
        return
    close = difflib.get_close_matches(env_id, list(gym.registry), n=3, cutoff=0.6)
    hint = f"; did you mean {', '.join(close)}?" if close else ""
    raise EnvError(f"unknown Gymnasium env id {env_id!r}{hint}")


def make_env(config: EnvConfig) -> gym.Env:
    """Build the env for ``config`` (see the module docstring for the wrapper stack).

    Seeding is per episode, by the caller: ``env.reset(seed=derive_seed(...))``.

    Raises:
        EnvError: unknown id, or an action space that is not a bounded ``Box``.
    """
    check_env_id(config.id)
    if config.max_episode_steps is not None and config.max_episode_steps <= 0:
        raise EnvError(f"max_episode_steps must be positive, got {config.max_episode_steps!r}")
    try:
        env = gym.make(config.id, max_episode_steps=config.max_episode_steps)
    except gym.error.DependencyNotInstalled as error:
        raise EnvError(f"cannot build {config.id!r}: {error}") from None
    action_space = env.action_space
    if not isinstance(action_space, spaces.Box):
        env.close()
        raise EnvError(
            f"{config.id!r} has action space {action_space}; SAC and RTAC need continuous "
            "(Box) actions"
        )
    if not (np.all(np.isfinite(action_space.low)) and np.all(np.isfinite(action_space.high))):
        env.close()
        raise EnvError(f"{config.id!r} has an unbounded action space {action_space}")
    if isinstance(env.observation_space, spaces.Box):
        env = DtypeObservation(env, np.float32)
    env = RescaleAction(env, np.float32(-1.0), np.float32(1.0))
    if config.real_time:
        env = RealTimeMDP(env)
    return env
