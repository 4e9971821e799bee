"""Env modules that fail mid-run: importing this registers ``Failing-v0``, ``Crashing-v0``
and ``Hanging-v0``.

rtrl finds them as ``tests.experiments.failing_env:Failing-v0`` (and ``:Crashing-v0``); a
sweep's spawned worker imports the module by that name (the repository root is on the
worker's ``sys.path``, as on the parent's). Pendulum dynamics, but the instance's 50th step
raises (``Failing-v0``), kills its process (``Crashing-v0``) or hangs deaf to SIGINT and
SIGTERM (``Hanging-v0``), so a run's training env fails at env step 50 of every attempt.
"""

from __future__ import annotations

import os
import signal
import time
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium.envs.classic_control.pendulum import PendulumEnv

ID, CRASHING_ID, HANGING_ID = "Failing-v0", "Crashing-v0", "Hanging-v0"
FAIL_AT = 50


class FailingPendulum(PendulumEnv):
    """Pendulum whose ``FAIL_AT``-th step (counted per instance, over episodes) raises."""

    def __init__(self, **kwargs: Any) -> None:
        super().__init__(**kwargs)
        self.steps = 0

    def step(self, action: np.ndarray) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        self.steps += 1
        if self.steps == FAIL_AT:
            raise RuntimeError(f"the pendulum broke at step {FAIL_AT}")
        return super().step(action)


gym.register(ID, entry_point=f"{__name__}:FailingPendulum", max_episode_steps=200)


class CrashingPendulum(FailingPendulum):
    """Pendulum whose ``FAIL_AT``-th step kills its process (as a segfault or OOM kill would)."""

    def step(self, action: np.ndarray) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        if self.steps + 1 == FAIL_AT:
            os.kill(os.getpid(), signal.SIGKILL)
        return super().step(action)


gym.register(CRASHING_ID, entry_point=f"{__name__}:CrashingPendulum", max_episode_steps=200)


class HangingPendulum(FailingPendulum):
    """Pendulum whose ``FAIL_AT``-th step hangs with SIGINT and SIGTERM blocked (as a
    deadlock in C code would): only SIGKILL ends it."""

    def step(self, action: np.ndarray) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        if self.steps + 1 == FAIL_AT:
            signal.pthread_sigmask(signal.SIG_BLOCK, {signal.SIGINT, signal.SIGTERM})
            Path(os.environ["RTRL_TEST_HANG_FILE"]).write_text(str(os.getpid()))
            while True:
                time.sleep(3600)  # a signal handled by another thread does not end it
        return super().step(action)


gym.register(HANGING_ID, entry_point=f"{__name__}:HangingPendulum", max_episode_steps=200)
