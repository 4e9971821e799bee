"""The typed batch of transitions that replay memories produce and agents consume."""

from __future__ import annotations

from collections.abc import Callable, Mapping
from types import MappingProxyType
from typing import NamedTuple

import torch

Observation = torch.Tensor | dict[str, torch.Tensor]

_NO_EXTRAS: Mapping[str, torch.Tensor] = MappingProxyType({})


class Batch(NamedTuple):
    """A batch of ``B`` transitions ``(x_t, a_t, r_t, x_{t+1})``, tensors on the agent's device.

    :meth:`rtrl.buffers.ReplayBuffer.sample` returns fresh tensors that alias neither the
    buffer's storage nor earlier batches: a batch may be kept, or modified in place, safely.

    Attributes:
        obs: ``(B, *obs_shape)`` observations ``x_t`` (or a dict of such tensors).
        action: ``(B, action_dim)`` float32 actions chosen at ``x_t``.
        reward: ``(B,)`` float32 raw (unscaled) rewards ``r_t``.
        next_obs: ``(B, *obs_shape)`` observations ``x_{t+1}``; at a truncation, the real
            final observation (never the reset one).
        terminated: ``(B,)`` float32, 1.0 where ``x_{t+1}`` is terminal (no bootstrap).
        truncated: ``(B,)`` float32, 1.0 where the episode was cut by a time limit
            (bootstrap through it; kept for diagnostics).
        extras: ``{name: (B, *shape)}``, the per-transition columns the producer declared
            (e.g. the real-time runtime's ``chosen`` flag); empty by default.
    """

    obs: Observation
    action: torch.Tensor
    reward: torch.Tensor
    next_obs: Observation
    terminated: torch.Tensor
    truncated: torch.Tensor
    extras: Mapping[str, torch.Tensor] = _NO_EXTRAS

    def map(self, fn: Callable[[torch.Tensor], torch.Tensor]) -> Batch:
        """A batch of ``fn(tensor)`` for every tensor (Dict observations and extras included),
        e.g. ``batch.map(lambda t: t.to("cuda"))``."""

        def obs(value: Observation) -> Observation:
            return {k: fn(v) for k, v in value.items()} if isinstance(value, dict) else fn(value)

        return Batch(
            obs=obs(self.obs),
            action=fn(self.action),
            reward=fn(self.reward),
            next_obs=obs(self.next_obs),
            terminated=fn(self.terminated),
            truncated=fn(self.truncated),
            extras={name: fn(tensor) for name, tensor in self.extras.items()},
        )


def tick_weights(batch: Batch) -> torch.Tensor | None:
    """``(B,)`` 1.0 for a transition that is exactly one tick of the world, 0.0 for one that
    spans 0 or 2+ ticks (a self-moving world after an overrun: docs/realtime.md); None when
    the batch has no ``ticks`` column (every row is one step). No loss weighs the others."""
    ticks = batch.extras.get("ticks")
    return None if ticks is None else (ticks.reshape(-1) == 1).to(batch.reward.dtype)
