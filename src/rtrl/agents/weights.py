"""Row weights of a batch: which transitions a loss counts, and the losses that weigh them.

A self-moving world's step that spans 0 or 2+ ticks (after an overrun, docs/realtime.md)
is stored with its ``ticks`` column and carries no weight in any loss: :func:`tick_weights`
gives the ``(B,)`` weights, :func:`mse_sum` and :func:`weighted_mean` the weighted losses,
:func:`one_tick` the targets Pop-Art's statistics see. Without the column every row counts.
"""

from __future__ import annotations

import torch

from rtrl.buffers.batch import tick_weights as tick_weights  # the rule lives with the batch


def mse_sum(
    predictions: torch.Tensor, target: torch.Tensor, weights: torch.Tensor | None = None
) -> torch.Tensor:
    """Sum over ensemble members of the MSE: ``(E, B)`` vs ``(B,)`` → 0-d; with ``weights``
    ``(B,)`` of 0 and 1 (:func:`tick_weights`), the mean over the rows of weight 1."""
    if weights is None:
        return (predictions - target).square().mean(-1).sum()
    return ((predictions - target).square() * weights).sum(-1).sum() / weights.sum().clamp(min=1)


def weighted_mean(rows: torch.Tensor, weights: torch.Tensor | None) -> torch.Tensor:
    """``rows.mean()``, or the mean over the rows of weight 1 (0-d; 0 if there are none)."""
    if weights is None:
        return rows.mean()
    return (rows * weights).sum() / weights.sum().clamp(min=1)


def one_tick(y: torch.Tensor, weights: torch.Tensor | None) -> torch.Tensor:
    """The targets Pop-Art's statistics see: those of the rows of weight 1 (all of them
    without weights, or in the unlikely batch where no row has weight 1)."""
    if weights is None or not bool((weights > 0).any()):
        return y
    return y[weights > 0]
