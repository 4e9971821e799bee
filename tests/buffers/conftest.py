"""Fixtures for the replay-memory tests: small spaces and buffers of identifiable transitions.

Transition ``i`` of :func:`add_identifiable` has ``obs = [i, i, i]``, ``next_obs = obs + 0.5``,
``action = [i, -i]``, ``reward = 10 i + 0.25`` (not an integer, so a rounded reward shows),
``terminated = i % 3 == 0`` and ``truncated = i % 3 == 1``, so every sampled row can be traced
back to the one ``add`` it came from. No such transition continues the previous one, so each
takes two slots. :func:`add_episode` adds an episode whose observations are consecutive
numbers (one slot per transition, plus the final observation).
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
import pytest
import torch
from gymnasium import spaces

from rtrl.buffers import Batch, ReplayBuffer

Fill = Callable[[ReplayBuffer, range], None]
IdsOf = Callable[[Batch], torch.Tensor]


@pytest.fixture
def obs_space() -> spaces.Box:
    return spaces.Box(-np.inf, np.inf, (3,), np.float32)


@pytest.fixture
def action_space() -> spaces.Box:
    return spaces.Box(-1.0, 1.0, (2,), np.float32)


def add_identifiable(buffer: ReplayBuffer, ids: range) -> None:
    """Adds transition ``i`` (see the module docstring) for each ``i`` in ``ids``."""
    for i in ids:
        obs = np.full(3, i, np.float32)
        buffer.add(obs, np.array([i, -i]), 10.0 * i + 0.25, obs + 0.5, i % 3 == 0, i % 3 == 1)


def add_episode(
    buffer: ReplayBuffer, start: int, length: int, end: str | None = "truncated"
) -> np.ndarray:
    """Adds an episode with observations ``[t, …, t]`` for ``t = start … start + length``,
    ``action = [t, -t] / 1000``, ``reward = t``, ending as ``end`` ("terminated",
    "truncated" or None); returns its ``length + 1`` observations."""
    (width,) = buffer.layout.obs[""].shape
    observations = np.repeat(np.arange(start, start + length + 1, dtype=np.float32), width)
    observations = observations.reshape(-1, width)
    for t in range(length):
        last = t == length - 1
        buffer.add(
            observations[t],
            np.array([start + t, -start - t]) / 1000,
            float(start + t),
            observations[t + 1],
            last and end == "terminated",
            last and end == "truncated",
        )
    return observations


@pytest.fixture
def fill() -> Fill:
    return add_identifiable


def ids_of_batch(batch: Batch) -> torch.Tensor:
    """The ids of a batch's transitions, after checking every field agrees with them."""
    assert isinstance(batch.obs, torch.Tensor)
    assert isinstance(batch.next_obs, torch.Tensor)
    ids = batch.obs[:, 0]
    assert torch.equal(batch.obs, ids[:, None].expand(-1, 3))
    assert torch.equal(batch.next_obs, batch.obs + 0.5)
    assert torch.equal(batch.action, torch.stack([ids, -ids], dim=1))
    assert torch.equal(batch.reward, 10.0 * ids + 0.25)
    assert torch.equal(batch.terminated, (ids % 3 == 0).float())
    assert torch.equal(batch.truncated, (ids % 3 == 1).float())
    return ids


@pytest.fixture
def ids_of() -> IdsOf:
    return ids_of_batch
