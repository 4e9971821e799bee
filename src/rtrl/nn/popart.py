"""Pop-Art value normalisation (van Hasselt et al. 2016), one scalar normaliser per agent.

The value heads predict targets in normalised units ``(y − μ)/σ``. The statistics
``μ = E[y]`` and ``ν = E[y²]`` move with step ``β_n = max(1/(n+1), β)`` (an exact running
average for the first ``1/β`` updates, then an EMA; the paper's "Pop-Art alpha" ``β`` is
3e-4), and ``σ = clamp(√(ν − μ²), 1e-4, 1e6)``. Every statistics update rescales the last
value layer, ``W ← W·σ/σ'`` and ``b ← (σ·b + μ − μ')/σ'``, so the un-normalised outputs are
preserved ("Preserving Outputs Precisely"); as in the paper's reference code, rescaling
starts only after ``start_rescale = 8`` updates, while the first statistics are still
dominated by single batches. The order of operations inside an agent update is
docs/design.md's (1)–(5); :class:`IdentityNormalizer` is the drop-in for ``pop_art=False``.
"""

from __future__ import annotations

from collections.abc import Iterable
from typing import Any, Protocol

import torch
from torch import nn

from rtrl.nn.polyak import polyak_


class AffineLayer(Protocol):
    """Anything with ``weight``/``bias`` whose output is affine in them (``Linear``, ...)."""

    @property
    def weight(self) -> torch.Tensor:
        """Multiplies the input."""
        ...

    @property
    def bias(self) -> torch.Tensor:
        """Added to the output."""
        ...


class IdentityNormalizer(nn.Module):
    """The "no Pop-Art" normaliser: every method is the identity or a no-op."""

    def update_(self, targets: torch.Tensor, layers: Iterable[AffineLayer] = ()) -> None:
        """No statistics to update."""

    def normalize(self, x: torch.Tensor) -> torch.Tensor:
        """Identity."""
        return x

    def unnormalize(self, x: torch.Tensor) -> torch.Tensor:
        """Identity."""
        return x

    def follow_(self, source: IdentityNormalizer, tau: float) -> None:
        """No statistics to average."""

    def metrics(self) -> dict[str, torch.Tensor]:
        """No metrics."""
        return {}


class PopArt(IdentityNormalizer):
    """Scalar Pop-Art statistics and the output-preserving rescale of value layers.

    Args:
        beta: floor of the statistics step size (the paper's "Pop-Art alpha", 3e-4).
        start_rescale: statistics updates before output-preserving rescaling begins.

    Attributes:
        mean: 0-d ``μ``.
        mean_square: 0-d ``ν``.
        std: 0-d ``σ``.
        updates: number of statistics updates so far (``n``; a Python int, so that the
            step size needs no host sync).
    """

    mean: torch.Tensor
    mean_square: torch.Tensor
    std: torch.Tensor

    def __init__(self, beta: float = 3e-4, start_rescale: int = 8) -> None:
        super().__init__()
        if not 0.0 < beta <= 1.0:
            raise ValueError(f"Pop-Art beta must be in (0, 1], got {beta!r}")
        self.beta = beta
        self.start_rescale = start_rescale
        self.updates = 0
        self.register_buffer("mean", torch.zeros(()))
        self.register_buffer("mean_square", torch.ones(()))
        self.register_buffer("std", torch.ones(()))

    @torch.no_grad()
    def update_(self, targets: torch.Tensor, layers: Iterable[AffineLayer] = ()) -> None:
        """Move the statistics towards ``targets`` and rescale ``layers`` to match.

        Args:
            targets: un-normalised value targets ``y`` of any shape (one batch).
            layers: the last value layers; once ``updates >= start_rescale`` their weights
                are rescaled so that ``unnormalize(layer(h))`` is unchanged.
        """
        step = max(1.0 / (self.updates + 1), self.beta)
        mean = torch.lerp(self.mean, targets.mean(), step)
        mean_square = torch.lerp(self.mean_square, targets.square().mean(), step)
        # Clamping the variance at 1e-8 (before the square root) equals clamping σ at 1e-4,
        # and keeps a rounding-negative ν − μ² from producing NaN.
        std = (mean_square - mean.square()).clamp(1e-8, 1e12).sqrt()
        if self.updates >= self.start_rescale:
            for layer in layers:
                layer.weight.mul_(self.std / std)
                layer.bias.mul_(self.std).add_(self.mean - mean).div_(std)
        # New tensors rather than in-place copies: metrics returned earlier stay valid.
        self.mean, self.mean_square, self.std = mean, mean_square, std
        self.updates += 1

    def normalize(self, x: torch.Tensor) -> torch.Tensor:
        """``(x − μ)/σ``, any shape."""
        return (x - self.mean) / self.std

    def unnormalize(self, x: torch.Tensor) -> torch.Tensor:
        """``σ·x + μ``, any shape."""
        return torch.addcmul(self.mean, x, self.std)

    def follow_(self, source: IdentityNormalizer, tau: float) -> None:
        """Polyak-average ``μ, ν, σ`` towards ``source``'s (target statistics, docs/design.md).

        ``σ`` is averaged itself, not recomputed from the averaged moments, as in the
        paper's reference code.
        """
        assert isinstance(source, PopArt)
        polyak_(
            [self.mean, self.mean_square, self.std],
            [source.mean, source.mean_square, source.std],
            tau,
        )

    def metrics(self) -> dict[str, torch.Tensor]:
        """``train/popart_mu`` and ``train/popart_sigma`` (0-d, detached)."""
        return {"train/popart_mu": self.mean, "train/popart_sigma": self.std}

    def get_extra_state(self) -> dict[str, Any]:
        """The update counter, so that ``state_dict`` round-trips the step size."""
        return {"updates": self.updates}

    def set_extra_state(self, state: dict[str, Any]) -> None:
        """Inverse of :meth:`get_extra_state`."""
        self.updates = int(state["updates"])

    def extra_repr(self) -> str:
        """Hyperparameters for ``print(module)``."""
        return f"beta={self.beta}, start_rescale={self.start_rescale}"
