"""Helpers for the agent tests: tiny spaces, an RTMDP layout, random batches, Pop-Art setup,
and the reference configs of the hand-computed tests."""

from __future__ import annotations

import numpy as np
import torch
from gymnasium.spaces import Box

from rtrl.agents import RTACConfig, SACConfig
from rtrl.buffers.batch import Batch
from rtrl.wrappers.layout import ObservationLayout

STATE_DIM, ACTION_DIM = 3, 2
OBS_DIM = STATE_DIM + ACTION_DIM
HIDDEN = (6, 5)

REFERENCE = {
    "batch_size": 7,
    "hidden_sizes": (8, 6),
    "lr": 1e-3,
    "gamma": 0.9,
    "tau": 0.3,
    "reward_scale": 2.5,
    "entropy_scale": 0.7,
    "pop_art_beta": 0.05,
}
"""Every numeric hyperparameter away from its default, so that a reference test that reads
them from the config catches an agent that ignores one (or hard-codes the default)."""
SWITCHES = frozenset({"pop_art", "bf16", "auto_entropy", "separate"})
"""Config fields that choose a variant; the tests parametrise them instead."""


def sac_config(**overrides: object) -> SACConfig:
    """:data:`REFERENCE` SAC hyperparameters (``target_entropy`` moved too)."""
    return SACConfig(**{**REFERENCE, "target_entropy": -1.5, **overrides})  # type: ignore[arg-type]


def rtac_config(**overrides: object) -> RTACConfig:
    """:data:`REFERENCE` RTAC hyperparameters (``beta`` moved too)."""
    return RTACConfig(**{**REFERENCE, "beta": 0.35, **overrides})  # type: ignore[arg-type]


def rtmdp_layout(state_dim: int = STATE_DIM, action_dim: int = ACTION_DIM) -> ObservationLayout:
    """``RealTimeMDP``'s flat layout ``s ⊕ a``, built by hand (no wrapper import)."""
    size = state_dim + action_dim
    return ObservationLayout(
        "flat", slice(0, state_dim), slice(state_dim, size), action_dim, 1, size
    )


def obs_space(dim: int = OBS_DIM) -> Box:
    return Box(-np.inf, np.inf, (dim,), np.float32)


def action_space(dim: int = ACTION_DIM) -> Box:
    return Box(-1.0, 1.0, (dim,), np.float32)


def make_batch(size: int = 7, obs_dim: int = OBS_DIM, seed: int = 0, device: str = "cpu") -> Batch:
    """Random transitions with rewards of a few units and some terminals."""
    g = torch.Generator().manual_seed(seed)
    terminated = torch.zeros(size)
    terminated[::3] = 1.0
    batch = Batch(
        obs=torch.randn(size, obs_dim, generator=g),
        action=torch.rand(size, ACTION_DIM, generator=g) * 2 - 1,
        reward=3.0 * torch.randn(size, generator=g),
        next_obs=torch.randn(size, obs_dim, generator=g),
        terminated=terminated,
        truncated=torch.zeros(size),
    )
    return batch.map(lambda t: t.to(device))


def set_popart(popart: torch.nn.Module, mean: float, std: float, updates: int) -> None:
    """Put Pop-Art statistics into a known state (``ν = μ² + σ²``)."""
    dtype = popart.mean.dtype  # as the agent's (a float64 agent keeps float64 statistics)
    popart.mean = torch.tensor(mean, dtype=dtype)
    popart.mean_square = torch.tensor(mean**2 + std**2, dtype=dtype)
    popart.std = torch.tensor(std, dtype=dtype)
    popart.updates = updates


def perturb_(module: torch.nn.Module, seed: int = 123, scale: float = 0.2) -> None:
    """Add noise to all parameters (so a target network differs from its online one)."""
    g = torch.Generator().manual_seed(seed)
    with torch.no_grad():
        for p in module.parameters():
            p.add_(scale * torch.randn(p.shape, generator=g))


def grad_norm(t: torch.Tensor | None) -> float:
    """Sum of absolute gradient entries (0 for ``None``)."""
    return 0.0 if t is None else float(t.abs().sum())


def outside_noise(shape: torch.Size, count: int, seed: int = 5) -> list[torch.Tensor]:
    """``count`` standard-normal tensors from a generator of their own (not an agent's)."""
    g = torch.Generator().manual_seed(seed)
    return [torch.randn(shape, generator=g) for _ in range(count)]
