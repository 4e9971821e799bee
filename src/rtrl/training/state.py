"""``LoopState``: the training loop's counters, windows and episode in progress.

Everything here is saved in every checkpoint (as plain numbers, lists and tensors), so a
resumed loop continues exactly where the checkpoint was taken, mid-episode included.
"""

from __future__ import annotations

import warnings
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import gymnasium as gym
import torch

from rtrl.envs import derive_seed
from rtrl.training.episode import Episode, ReplayWarning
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

    def start_episode(self, env: gym.Env[Any, Any], run_seed: int) -> None:
        """Reset ``env`` with episode :attr:`episode`'s seed: the new episode in progress."""
        self.current = Episode.start(env, derive_seed(run_seed, "train", self.episode))

    def resume_episode(self, env: gym.Env[Any, Any], run_seed: int, env_id: str) -> None:
        """Bring a fresh ``env`` to the restored episode in progress, by replay; when that
        cannot reproduce it, warn and start the next episode instead."""
        current = self.current
        if current is None:  # a format-1 checkpoint: taken between two episodes
            self.start_episode(env, run_seed)
            return
        if current.length == 0 and not self.replayable:  # between two episodes: a reset
            self.current = Episode.start(env, current.seed)
            return
        if self.replayable:
            check = current.replay(env)
            if check.matches:
                return
            reason = f"replaying its episode in progress did not reproduce {check.reason}"
        else:
            reason = "it was taken mid-episode in an env that is not replayable"
        warnings.warn(
            f"{env_id}: resuming from the checkpoint at step {self.step}, but {reason}; the "
            "run continues from a new episode and will differ from an uninterrupted one",
            ReplayWarning,
            stacklevel=3,
        )
        self.episode += 1
        self.start_episode(env, run_seed)

    def replay_holds(self, make_fresh_env: Callable[[], gym.Env[Any, Any]], env_id: str) -> bool:
        """Whether the episode in progress replays exactly in a fresh env; the first time it
        does not, :attr:`replayable` becomes False with one warning naming ``env_id``."""
        if not self.replayable or self.current is None:
            return False
        env = make_fresh_env()
        try:
            check = self.current.replay(env)
        finally:
            env.close()
        if not check.matches:
            self.replayable = False
            warnings.warn(
                f"{env_id} is not replayable: a fresh env reset with the episode's seed and "
                f"given its actions did not reproduce {check.reason}; checkpoints now wait "
                "for the end of an episode (and the one at --steps resumes into a new episode)",
                ReplayWarning,
                stacklevel=3,
            )
        return check.matches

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
