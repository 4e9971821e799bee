"""Wrapper-test helpers: an env wrapper that returns numpy scalars instead of Python ones."""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np
import pytest


class NumpyScalars(gym.Wrapper[Any, Any, Any, Any]):
    """Returns the reward as ``np.float32`` and the flags as ``np.bool_`` (as many envs do).

    The wrappers promise Python ``float`` rewards and ``bool`` flags; an env that already
    returns those (``EchoEnv``) cannot tell a wrapper that passes them through unconverted.
    ``reset`` returns ``info = {"seed": seed}``, which the wrappers must pass through.
    """

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[Any, dict[str, Any]]:
        obs, _ = self.env.reset(seed=seed, options=options)
        return obs, {"seed": seed}

    def step(self, action: Any) -> tuple[Any, Any, Any, Any, dict[str, Any]]:
        obs, reward, terminated, truncated, info = self.env.step(action)
        return obs, np.float32(reward), np.bool_(terminated), np.bool_(truncated), info


@pytest.fixture(scope="session")
def numpy_scalars() -> type[NumpyScalars]:
    """Factory for :class:`NumpyScalars`."""
    return NumpyScalars
