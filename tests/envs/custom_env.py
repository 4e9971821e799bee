"""A user's env module: importing it registers ``CustomBox-v0``.

rtrl finds it as ``tests.envs.custom_env:CustomBox-v0`` (Gymnasium's ``module:id`` syntax).

The observation echoes the action the env received, so a test reads what ``RescaleAction``
applied; the action bounds are asymmetric and set by the ``low``/``high`` keyword arguments.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces

ID = "CustomBox-v0"


class CustomBox(gym.Env[np.ndarray, np.ndarray]):
    """Observation = the last applied action; bounds ``[low, high]`` per component."""

    def __init__(
        self, low: Sequence[float] = (0.0, -2.0), high: Sequence[float] = (4.0, 1.0)
    ) -> None:
        self.size = len(low)
        self.action_space = spaces.Box(np.array(low, np.float32), np.array(high, np.float32))
        self.observation_space = spaces.Box(-np.inf, np.inf, (len(low),), np.float32)

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None) -> Any:
        super().reset(seed=seed)
        return np.zeros(self.size, np.float32), {}

    def step(self, action: np.ndarray) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        return np.array(action, np.float32), 0.0, False, False, {}


gym.register(ID, entry_point=f"{__name__}:CustomBox", max_episode_steps=50)
