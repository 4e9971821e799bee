"""Training: the off-policy loop, evaluation, run folder, checkpoints, metrics and curves."""

from __future__ import annotations

from rtrl.training.config import TrainConfig

__all__ = ["TrainConfig"]
