"""Polyak averaging of target parameters: ``θ̄ ← (1 − τ)·θ̄ + τ·θ`` (paper §4, "Stabilizing")."""

from __future__ import annotations

import copy
from collections.abc import Sequence
from typing import TypeVar

import torch
from torch import nn

ModuleT = TypeVar("ModuleT", bound=nn.Module)


@torch.no_grad()
def polyak_(target: Sequence[torch.Tensor], source: Sequence[torch.Tensor], tau: float) -> None:
    """In place ``target ← target + τ·(source − target)`` for every pair, as one foreach op.

    Args:
        target: tensors to update (target network parameters, target statistics).
        source: tensors of the same shapes (online parameters).
        tau: smoothing coefficient in ``[0, 1]`` (0: no change; 1: copy).

    Example:
        >>> t, s = [torch.zeros(2)], [torch.ones(2)]
        >>> polyak_(t, s, 0.25)
        >>> t[0]
        tensor([0.2500, 0.2500])
    """
    if len(target) != len(source):
        raise ValueError(f"got {len(target)} target and {len(source)} source tensors")
    torch._foreach_lerp_(list(target), list(source), tau)


def target_copy(module: ModuleT) -> ModuleT:
    """A deep copy of ``module`` with ``requires_grad=False``: a target network."""
    target = copy.deepcopy(module)
    target.requires_grad_(False)
    return target
