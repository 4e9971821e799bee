"""Tanh-squashed Gaussian policies (Haarnoja et al. 2018, App. C; docs/design.md, "Tanh-Gaussian").

An action is ``a = tanh(u)`` with ``u ~ N(mean, exp(log_std)²)`` per dimension. Its
log-density follows from the change of variables,
``log π(a) = log N(u) − Σ log(1 − tanh(u)²)``, computed in the stable form
``log(1 − tanh(u)²) = 2·(log 2 − u − softplus(−2u))`` that stays finite for large ``|u|``.
Sampling is reparameterised (``u = mean + std·ε``) and draws ``ε`` from an explicit
``torch.Generator``, so each agent owns its randomness.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import NamedTuple

import torch
import torch.nn.functional as F
from torch import nn

from rtrl.nn import fused
from rtrl.nn.networks import mlp

LOG_STD_MIN = -20.0
"""Lower clamp of the log standard deviation (as the paper's reference code)."""
LOG_STD_MAX = 2.0
"""Upper clamp of the log standard deviation."""

_LOG2 = math.log(2.0)
_HALF_LOG_2PI = 0.5 * math.log(2.0 * math.pi)


def tanh_log_det(u: torch.Tensor) -> torch.Tensor:
    """``Σ_i log(1 − tanh(u_i)²)`` over the last axis, stably: ``(..., A)`` → ``(...)``."""
    return (2.0 * (_LOG2 - u - F.softplus(-2.0 * u))).sum(-1)


def gaussian_log_prob(noise: torch.Tensor, log_std: torch.Tensor) -> torch.Tensor:
    """``log N(u; mean, std²)`` summed over the last axis, given ``noise = (u − mean)/std``."""
    return -(0.5 * noise.square() + log_std).sum(-1) - noise.shape[-1] * _HALF_LOG_2PI


class TanhGaussian(NamedTuple):
    """A diagonal tanh-Gaussian over ``(B, A)`` actions.

    Attributes:
        mean: ``(B, A)`` mean of the pre-squash Gaussian ``u``.
        log_std: ``(B, A)`` log standard deviation, already clamped to
            ``[LOG_STD_MIN, LOG_STD_MAX]``.
    """

    mean: torch.Tensor
    log_std: torch.Tensor

    def mode(self) -> torch.Tensor:
        """Deterministic action ``tanh(mean)``: ``(B, A)`` in ``(-1, 1)``."""
        return torch.tanh(self.mean)

    def sample(self, generator: torch.Generator) -> torch.Tensor:
        """A stochastic action ``(B, A)`` without its log-probability (the acting path)."""
        noise = self._noise(generator)
        return torch.tanh(torch.addcmul(self.mean, self.log_std.exp(), noise))

    def rsample(self, generator: torch.Generator) -> tuple[torch.Tensor, torch.Tensor]:
        """Reparameterised sample and its log-probability, noise drawn from ``generator``.

        Returns:
            ``(action, log_prob)``: ``(B, A)`` in ``(-1, 1)`` (differentiable with respect to
            ``mean`` and ``log_std``) and ``(B,)``.
        """
        return self.reparameterize(self._noise(generator))

    def reparameterize(self, noise: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """:meth:`rsample` for given standard-normal ``noise`` ``ε`` ``(B, A)``: ``tanh(μ + σ·ε)``.

        Drawing the noise outside lets an update take all its randomness up front (one
        generator, fixed order) and keeps the loss a pure function of its inputs.
        """
        u = torch.addcmul(self.mean, self.log_std.exp(), noise)
        return torch.tanh(u), gaussian_log_prob(noise, self.log_std) - tanh_log_det(u)

    def log_prob(self, u: torch.Tensor) -> torch.Tensor:
        """Log-density ``(B,)`` of the action ``tanh(u)``, given the pre-squash value ``u``."""
        noise = (u - self.mean) * torch.exp(-self.log_std)
        return gaussian_log_prob(noise, self.log_std) - tanh_log_det(u)

    def _noise(self, generator: torch.Generator) -> torch.Tensor:
        return torch.randn(
            self.mean.shape, generator=generator, dtype=self.mean.dtype, device=self.mean.device
        )


class TanhGaussianHead(nn.Module):
    """Linear layer ``(B, H)`` → :class:`TanhGaussian` over ``A`` action dimensions.

    The log-std half of the layer starts with weights and bias in ``±1e-3``, so the
    initial policy has ``std ≈ 1`` everywhere (as the paper's reference code).
    """

    def __init__(self, in_features: int, action_dim: int) -> None:
        super().__init__()
        self.action_dim = action_dim
        self.linear = nn.Linear(in_features, 2 * action_dim)
        with torch.no_grad():
            self.linear.weight[action_dim:].uniform_(-1e-3, 1e-3)
            self.linear.bias[action_dim:].uniform_(-1e-3, 1e-3)

    def forward(self, h: torch.Tensor) -> TanhGaussian:
        """Features ``(B, H)`` → distribution over ``(B, A)`` actions."""
        return self.distribution(self.linear(h))

    @staticmethod
    def distribution(out: torch.Tensor) -> TanhGaussian:
        """The distribution of this layer's output ``(B, 2·A)`` (means, then log-stds)."""
        # .float(): under bf16 autocast the log-probability math stays float32 (a no-op else).
        mean, log_std = out.float().chunk(2, dim=-1)
        return TanhGaussian(mean, log_std.clamp(LOG_STD_MIN, LOG_STD_MAX))

    def affine_layer(self) -> tuple[torch.Tensor, torch.Tensor]:
        """``(weight (H, 2·A), bias (2·A,))``, views of the parameters (for numpy acting)."""
        return self.linear.weight.T, self.linear.bias


class TanhGaussianPolicy(nn.Module):
    """An MLP trunk followed by a :class:`TanhGaussianHead` (SAC's actor, RTAC's separate one).

    Args:
        in_features: observation width (for RTAC, ``s ⊕ a``).
        action_dim: ``A``.
        hidden_sizes: trunk widths, e.g. ``(256, 256)``.
    """

    def __init__(self, in_features: int, action_dim: int, hidden_sizes: Sequence[int]) -> None:
        super().__init__()
        self.trunk = mlp(in_features, hidden_sizes)
        self.head = TanhGaussianHead(hidden_sizes[-1], action_dim)

    def forward(self, x: torch.Tensor) -> TanhGaussian:
        """Observations ``(B, in_features)`` → distribution over ``(B, A)`` actions."""
        if x.dim() == 2 and fused.applies(x):  # trunk and head as one node (an ensemble of one)
            layers = self.affine_layers()
            weights = [w.unsqueeze(0) for w, _ in layers]
            biases = [b.view(1, 1, -1) for _, b in layers]
            return self.head.distribution(fused.ensemble_mlp(x, weights, biases, False)[0])
        return self.head(self.trunk(x))

    def affine_layers(self) -> list[tuple[torch.Tensor, torch.Tensor]]:
        """Every layer as ``(weight (in, out), bias (out,))``, views of the parameters."""
        linears = [m for m in self.trunk if isinstance(m, nn.Linear)]
        return [(m.weight.T, m.bias) for m in linears] + [self.head.affine_layer()]
