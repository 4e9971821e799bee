"""Shared test environments: an action-echoing env and an enumerable finite MDP; and the
real ``tiny`` sweep.

Use the envs through the factory fixtures ``make_echo_env``, ``make_finite_mdp``,
``make_sample_env`` (each returns the class, so tests construct what they need); the sweep
through ``tiny_sweep`` (built once per test session).
"""

from __future__ import annotations

import os
import shutil
from collections.abc import Callable
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
import pytest
import torch
from gymnasium import spaces

# In-process training runs (tests/cli_runner.run_rtrl) share this process: one torch thread,
# so that two spinning OpenMP threads never fight over the two cores with other processes.
torch.set_num_threads(1)

Sampler = Callable[[np.ndarray, np.random.Generator], int]


class EchoEnv(gym.Env[Any, Any]):
    """The observation is the action applied at the last step (at reset: 0 clipped / ``start``).

    Reward ``r(s, a) = sum(s) + 10 * sum(a)`` of the state before the step and the applied
    action; ``info["applied"]`` is that action. Terminated once an applied action sums to
    ``terminate_at`` or more; truncated after ``max_steps`` steps.
    """

    def __init__(
        self,
        action_space: spaces.Box | spaces.Discrete | None = None,
        terminate_at: float | None = None,
        max_steps: int | None = None,
    ) -> None:
        if action_space is None:
            action_space = spaces.Box(-1.0, 1.0, (2,), np.float32)
        self.action_space = action_space
        self.observation_space = self.action_space
        self.terminate_at, self.max_steps = terminate_at, max_steps
        self.steps = 0

    def _initial(self) -> Any:
        if isinstance(self.action_space, spaces.Discrete):
            return np.int64(self.action_space.start)
        box = self.action_space
        return np.clip(np.zeros(box.shape, box.dtype), box.low, box.high)

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None) -> Any:
        super().reset(seed=seed)
        self.steps, self.state = 0, self._initial()
        return np.copy(self.state)[()], {}

    def step(self, action: Any) -> tuple[Any, float, bool, bool, dict[str, Any]]:
        assert self.action_space.contains(action), f"applied an invalid action {action!r}"
        reward = float(np.sum(self.state) + 10 * np.sum(action))
        self.state, self.steps = np.copy(action)[()], self.steps + 1
        terminated = self.terminate_at is not None and float(np.sum(action)) >= self.terminate_at
        truncated = self.max_steps is not None and self.steps >= self.max_steps
        return np.copy(self.state)[()], reward, terminated, truncated, {"applied": self.state}


def draw(probabilities: np.ndarray, rng: np.random.Generator) -> int:
    """The default sampler: one index drawn with the given probabilities."""
    return int(rng.choice(len(probabilities), p=probabilities))


class FiniteMDP(gym.Env[np.int64, np.int64]):
    """A finite MDP ``E = (S, A, mu, P, R)`` with Discrete states and actions.

    ``P[s, a, s']`` is the kernel, ``R[s, a]`` the reward ``r(s, a)``, ``mu[s]`` the initial
    distribution. Every draw is ``self.sampler(probabilities, np_random) -> index``, so a test
    can replace the sampler to force (and enumerate) outcomes. ``reset(options={"state": s})``
    starts in ``s`` without drawing.
    """

    def __init__(
        self, P: np.ndarray, R: np.ndarray, mu: np.ndarray, sampler: Sampler = draw
    ) -> None:
        n_states, n_actions = R.shape
        assert P.shape == (n_states, n_actions, n_states)
        assert mu.shape == (n_states,)
        self.P, self.R, self.mu, self.sampler = P, R, mu, sampler
        self.observation_space = spaces.Discrete(n_states)
        self.action_space = spaces.Discrete(n_actions)
        self.state = 0

    @staticmethod
    def random_arrays(
        seed: int, n_states: int = 3, n_actions: int = 2
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Random ``(P, R, mu)`` with every probability positive."""
        rng = np.random.default_rng(seed)
        P = rng.dirichlet(np.ones(n_states), size=(n_states, n_actions))
        return P, rng.normal(size=(n_states, n_actions)), rng.dirichlet(np.ones(n_states))

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[np.int64, dict[str, Any]]:
        super().reset(seed=seed)
        if options is not None and "state" in options:
            self.state = int(options["state"])
        else:
            self.state = self.sampler(self.mu, self.np_random)
        return np.int64(self.state), {}

    def step(self, action: np.int64) -> tuple[np.int64, float, bool, bool, dict[str, Any]]:
        assert self.action_space.contains(action), f"applied an invalid action {action!r}"
        reward = float(self.R[self.state, int(action)])
        self.state = self.sampler(self.P[self.state, int(action)], self.np_random)
        return np.int64(self.state), reward, False, False, {}


class ForcedOutcome:
    """A sampler that returns ``outcome`` and records how likely that outcome was."""

    def __init__(self) -> None:
        self.outcome, self.calls, self.probability = 0, 0, 0.0

    def __call__(self, probabilities: np.ndarray, rng: np.random.Generator) -> int:
        self.calls += 1
        self.probability = float(probabilities[self.outcome])
        return self.outcome


class SampleEnv(gym.Env[Any, Any]):
    """Observations sampled (seeded) from any ``observation_space``; reward = step count."""

    def __init__(self, observation_space: spaces.Space[Any], action_space: spaces.Space[Any]):
        self.observation_space, self.action_space = observation_space, action_space
        self.steps = 0

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None) -> Any:
        super().reset(seed=seed)
        self.observation_space.seed(int(self.np_random.integers(2**31)))
        self.steps = 0
        return self.observation_space.sample(), {}

    def step(self, action: Any) -> tuple[Any, float, bool, bool, dict[str, Any]]:
        assert self.action_space.contains(action), f"applied an invalid action {action!r}"
        self.steps += 1
        return self.observation_space.sample(), float(self.steps), False, False, {}


@pytest.fixture(scope="session")
def make_echo_env() -> type[EchoEnv]:
    """Factory for :class:`EchoEnv`."""
    return EchoEnv


@pytest.fixture(scope="session")
def make_finite_mdp() -> type[FiniteMDP]:
    """Factory for :class:`FiniteMDP` (``FiniteMDP.random_arrays(seed)`` gives test arrays)."""
    return FiniteMDP


@pytest.fixture(scope="session")
def forced_outcome() -> type[ForcedOutcome]:
    """Factory for :class:`ForcedOutcome` samplers."""
    return ForcedOutcome


@pytest.fixture(scope="session")
def make_sample_env() -> type[SampleEnv]:
    """Factory for :class:`SampleEnv`."""
    return SampleEnv


@pytest.fixture(scope="session")
def tiny_sweep(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The folder of the real ``tiny`` sweep (4 runs of Pendulum-v1, ~15-30 s), run once per
    session with the local backend, for the tests of ``rtrl plot`` and ``rtrl report``
    (which only read it). Under pytest-xdist the workers share one: the first to get the
    lock runs it, the others wait and read it."""
    from filelock import FileLock

    worker = os.environ.get("PYTEST_XDIST_WORKER")
    if worker is None:
        return _run_tiny_sweep(tmp_path_factory.mktemp("tiny-sweep"))
    root = tmp_path_factory.getbasetemp().parent  # the workers' common folder
    with FileLock(str(root / "tiny-sweep.lock")):
        out, done = root / "tiny-sweep", root / "tiny-sweep.done"
        if not done.exists():
            shutil.rmtree(out, ignore_errors=True)  # a worker that failed half-way
            out.mkdir()
            _run_tiny_sweep(out)
            done.touch()
    return out


def _run_tiny_sweep(out: Path) -> Path:
    from rtrl.experiments import check_or_write_sweep_json, load_sweep
    from rtrl.experiments.backends import run_local

    sweep = load_sweep("tiny")
    check_or_write_sweep_json(sweep, out)
    outcomes = run_local(sweep.runs(out), workers=2, threads=1)
    assert {o.status for o in outcomes} == {"finished"}, outcomes
    return out
