"""An env module whose episodes never replay: importing it registers ``Unreplayable-v0``.

rtrl finds it as ``tests.cli.unreplayable_env:Unreplayable-v0``. Its observation counts the
steps of every instance in the process, so a fresh env given an episode's seed and actions
never reproduces it: checkpoints wait for the end of an episode, and episodes never end.
"""

from __future__ import annotations

import itertools
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces

ID = "Unreplayable-v0"
_STEPS = itertools.count()


class Unreplayable(gym.Env[np.ndarray, np.ndarray]):
    """Observation: the number of steps taken so far by all instances; no time limit."""

    observation_space = spaces.Box(-np.inf, np.inf, (1,), np.float32)
    action_space = spaces.Box(-1.0, 1.0, (1,), np.float32)

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None) -> Any:
        super().reset(seed=seed)
        return np.array([next(_STEPS)], np.float32), {}

    def step(self, action: np.ndarray) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        return np.array([next(_STEPS)], np.float32), 0.0, False, False, {}


gym.register(ID, entry_point=f"{__name__}:Unreplayable")
