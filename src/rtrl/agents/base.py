"""The one interface every agent offers to the layers above it (training, real-time loop)."""

from __future__ import annotations

from typing import Any, Protocol, runtime_checkable

import numpy as np
import torch

from rtrl.buffers.batch import Batch
from rtrl.nn.numpy_policy import NumpyPolicy


@runtime_checkable
class Agent(Protocol):
    """An off-policy agent built from a frozen config plus the env's spaces and layout.

    Concrete agents are constructed as
    ``Agent(config, observation_space, action_space, layout=None, *, device="cpu", seed=0)``
    or, reading the layout from a wrapped env,
    ``Agent.from_env(config, env, device=..., seed=...)``.
    """

    config: Any
    device: torch.device

    def act(self, obs: Any, deterministic: bool = False) -> np.ndarray:
        """One observation (numpy, unbatched) -> one action (numpy float32, ``(action_dim,)``)."""
        ...

    def update(self, batch: Batch) -> dict[str, torch.Tensor]:
        """One gradient step on ``batch``; returns detached 0-d metric tensors (``train/...``)."""
        ...

    def numpy_policy(self, *, seed: int | None = None) -> NumpyPolicy:
        """A torch-free copy of the acting policy (``.save(path)`` writes an ``.npz``)."""
        ...

    def state_dict(self) -> dict[str, Any]:
        """Everything needed to continue exactly: networks, optimiser, Pop-Art, RNG, layout."""
        ...

    def load_state_dict(self, state: dict[str, Any]) -> None:
        """Inverse of :meth:`state_dict`; raises ``ValueError`` on mismatched shapes/layout."""
        ...
