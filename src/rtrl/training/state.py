"""``LoopState``: the training loop's counters, windows and episode in progress.

Everything here is saved in every checkpoint (as plain numbers, lists and tensors), so a
resumed loop continues exactly where the checkpoint was taken, mid-episode included.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import torch

from rtrl.training.episode import Episode
from rtrl.training.evaluation import EpisodeStats


@dataclass
class LoopState:
    """Counters and windows of the loop; saved in every checkpoint."""

    step: int = 0
    """Env steps so far (warm-up included)."""
    episode: int = 0
    """Index of the training episode in progress (it seeds the episode's reset)."""
    evaluation: int = 0
    """Evaluations done so far (it seeds the evaluation episodes)."""
    last_checkpoint: int = 0
    checked_step: int = 0
    """Env step of the last NaN/inf check of the losses."""
    elapsed: float = 0.0
    """Wall-clock seconds of training so far (time columns only)."""
    window: EpisodeStats = field(default_factory=lambda: EpisodeStats([], []))
    """Training episodes that ended since the last train row."""
    metric_sums: dict[str, torch.Tensor] = field(default_factory=dict)
    """Sums of the agent's metrics over the updates since the last train row."""
    metric_count: int = 0
    unchecked_updates: int = 0
    replayable: bool = True
    """False once replaying an episode failed to reproduce it: checkpoints then wait for
    episode boundaries."""
    current: Episode | None = None
    """The episode in progress; None before the first reset (and in format-1 checkpoints,
    which were taken at episode boundaries)."""

    def to_dict(self) -> dict[str, Any]:
        return {
            "step": self.step,
            "episode": self.episode,
            "evaluation": self.evaluation,
            "last_checkpoint": self.last_checkpoint,
            "checked_step": self.checked_step,
            "elapsed": self.elapsed,
            "window_returns": list(self.window.returns),
            "window_lengths": list(self.window.lengths),
            "metric_sums": {k: v.cpu() for k, v in self.metric_sums.items()},
            "metric_count": self.metric_count,
            "replayable": self.replayable,
            "current": None if self.current is None else self.current.to_dict(),
        }

    @classmethod
    def from_dict(cls, data: dict[str, Any], device: torch.device) -> LoopState:
        current = data["current"]
        return cls(
            step=data["step"],
            episode=data["episode"],
            evaluation=data["evaluation"],
            last_checkpoint=data["last_checkpoint"],
            checked_step=data["checked_step"],
            elapsed=data["elapsed"],
            window=EpisodeStats(list(data["window_returns"]), list(data["window_lengths"])),
            metric_sums={k: v.to(device) for k, v in data["metric_sums"].items()},
            metric_count=data["metric_count"],
            replayable=bool(data["replayable"]),
            current=None if current is None else Episode.from_dict(current),
        )
