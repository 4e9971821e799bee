"""Gymnasium's and Stable-Baselines3's env checkers accept all three wrappers.

Their warnings (wrapped env, unbounded observation Box, non-normalised action Box) may
remain; nothing may raise. Rendering is not checked (no pygame here, and not ours).
"""

from __future__ import annotations

import importlib.util
import subprocess
import sys
from collections.abc import Callable
from typing import Any

import gymnasium as gym
import pytest
from gymnasium.utils.env_checker import check_env

from rtrl.wrappers import ActionDelay, RealTimeMDP, TurnBasedMDP

sb3_env_checker = pytest.importorskip("stable_baselines3.common.env_checker")

WRAPPERS: dict[str, Callable[[gym.Env[Any, Any], Any], gym.Env[Any, Any]]] = {
    "RealTimeMDP": lambda env, form: RealTimeMDP(env, observation=form),
    "TurnBasedMDP": lambda env, form: TurnBasedMDP(env, observation=form),
    "ActionDelay3": lambda env, form: ActionDelay(env, k=3, observation=form),
}
ENV_IDS = [
    "Pendulum-v1",
    "CartPole-v1",  # Discrete actions
    pytest.param(
        "InvertedPendulum-v5",
        marks=pytest.mark.skipif(importlib.util.find_spec("mujoco") is None, reason="mujoco"),
    ),
]


@pytest.mark.filterwarnings("ignore::UserWarning")
@pytest.mark.parametrize("form", ["flat", "dict"])
@pytest.mark.parametrize("wrapper", list(WRAPPERS))
@pytest.mark.parametrize("env_id", ENV_IDS)
def test_env_checkers_raise_nothing(env_id: str, wrapper: str, form: str) -> None:
    check_env(WRAPPERS[wrapper](gym.make(env_id), form), skip_render_check=True)
    sb3_env_checker.check_env(WRAPPERS[wrapper](gym.make(env_id), form), warn=True)


def test_wrappers_import_no_torch() -> None:
    code = (
        "import sys, gymnasium as gym, rtrl.wrappers as w\n"
        "w.RealTimeMDP(gym.make('Pendulum-v1')).reset(seed=0)\n"
        "assert 'torch' not in sys.modules, 'torch was imported'\n"
    )
    subprocess.run([sys.executable, "-c", code], check=True)
