"""Independent float64 numpy re-implementations of the agents' networks and formulas.

Used by the hand-computed target/loss tests: they read the agents' weights but none of
their code (only ``numpy``), so a wrong formula in ``rtrl`` cannot hide in the reference.
"""

from __future__ import annotations

import math

import numpy as np
import torch
from torch import nn

Array = np.ndarray


def np64(t: torch.Tensor) -> Array:
    """A tensor as a float64 numpy array (a copy)."""
    return t.detach().cpu().double().numpy().copy()


def relu(x: Array) -> Array:
    return np.maximum(x, 0.0)


def sequential(net: nn.Sequential, x: Array) -> Array:
    """``nn.Sequential`` of ``Linear``/``ReLU`` in float64."""
    for m in net:
        x = x @ np64(m.weight).T + np64(m.bias) if isinstance(m, nn.Linear) else relu(x)
    return x


def ensemble(
    layers: list[tuple[Array, Array]], x: Array, activate_last: bool, member: int
) -> Array:
    """Member ``member`` of an ensemble MLP given its ``(E, in, out)``/``(E, 1, out)`` weights."""
    for i, (w, b) in enumerate(layers):
        x = x @ w[member] + b[member, 0]
        if i < len(layers) - 1 or activate_last:
            x = relu(x)
    return x


def ensemble_weights(net: nn.Module) -> list[tuple[Array, Array]]:
    """``[(W, b), ...]`` of an ``EnsembleMLP`` (or a single ``EnsembleLinear``)."""
    layers = getattr(net, "layers", [net])
    return [(np64(layer.weight), np64(layer.bias)) for layer in layers]


def gaussian_head(linear: nn.Linear, h: Array) -> tuple[Array, Array]:
    """Mean and clamped log-std from a tanh-Gaussian head's linear layer."""
    out = h @ np64(linear.weight).T + np64(linear.bias)
    a = out.shape[-1] // 2
    return out[:, :a], np.clip(out[:, a:], -20.0, 2.0)


def squashed_sample(mean: Array, log_std: Array, noise: Array) -> tuple[Array, Array]:
    """``a = tanh(u)``, ``u = mean + std·noise``, and ``log N(u) − Σ log(1 − tanh(u)²)``."""
    u = mean + np.exp(log_std) * noise
    log_normal = -0.5 * noise**2 - log_std - 0.5 * math.log(2 * math.pi)
    log_det = np.log(1.0 - np.tanh(u) ** 2)
    return np.tanh(u), (log_normal - log_det).sum(-1)


START_RESCALE = 8
"""Pop-Art statistics updates before the output-preserving rescale begins (docs/design.md)."""


def popart_step(
    mean: float, mean_square: float, updates: int, y: Array, beta: float
) -> tuple[float, float, float]:
    """New ``(μ, ν, σ)`` after update number ``updates`` with targets ``y``, step floor ``beta``."""
    step = max(1.0 / (updates + 1), beta)
    mean = (1 - step) * mean + step * y.mean()
    mean_square = (1 - step) * mean_square + step * (y**2).mean()
    return mean, mean_square, math.sqrt(mean_square - mean**2)


def rescaled(
    layers: list[tuple[Array, Array]], old: tuple[float, float], new: tuple[float, float]
) -> list[tuple[Array, Array]]:
    """The layers with the last one rescaled: ``W·σ/σ'``, ``(σ·b + μ − μ')/σ'``."""
    (mu, sigma), (mu2, sigma2) = old, new
    w, b = layers[-1]
    return [*layers[:-1], (w * sigma / sigma2, (sigma * b + mu - mu2) / sigma2)]
