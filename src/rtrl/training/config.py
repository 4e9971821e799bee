"""``TrainConfig``: how long and how an off-policy run trains, evaluates and checkpoints."""

from __future__ import annotations

from dataclasses import dataclass, fields
from typing import Literal

#: Fields that may change between a run and its resumption: they do not alter what the
#: agent learns (the run length, where and how often things are written, the device).
NON_ALGORITHMIC = frozenset(
    {
        "steps",
        "out",
        "force",
        "checkpoint_every",
        "eval_every",
        "eval_episodes",
        "log_every",
        "device",
        "progress",
        "threads",
    }
)


@dataclass(frozen=True)
class TrainConfig:
    """The off-policy training loop (DESIGN.md "Configuration, runs and files")."""

    seed: int = 0
    """Run seed; every other seed is derived from it (see rtrl.envs.seeding)."""

    steps: int = 1_000_000
    """Total env steps, warm-up included."""

    start_training: int = 10_000
    """Env steps of experience collected before the first update (paper: 10 000)."""

    warmup: Literal["policy", "uniform"] = "policy"
    """Warm-up actions: the untrained stochastic policy (reference code) or uniform random."""

    updates_per_step: int = 1
    """Gradient steps per env step after start_training (paper: 1)."""

    buffer_capacity: int = 1_000_000
    """Replay memory capacity in transitions."""

    eval_every: int = 5_000
    """Evaluate the deterministic policy every this many env steps (and at the end)."""

    eval_episodes: int = 10
    """Episodes per evaluation."""

    log_every: int = 1_000
    """Write a train row to metrics.csv every this many env steps."""

    checkpoint_every: int = 10_000
    """Checkpoint at every multiple of this many env steps (and always at the end of the
    run); an env that cannot replay its episodes moves each one to the next episode end."""

    out: str | None = None
    """Run folder; default runs/<agent>-<env>-s<seed> (the same command resumes)."""

    device: str = "cpu"
    """Torch device for the agent: cpu or cuda[:N]."""

    force: bool = False
    """Resume even if the algorithmic config differs from the run folder's."""

    progress: bool = True
    """Show a progress bar on a terminal (never when output is not a terminal)."""

    threads: int = 0
    """CPU threads for torch (0: torch's default, one per core). 1 is faster when another
    busy process shares the cores; a resumed run reproduces exactly with the same count."""

    def __post_init__(self) -> None:
        positive = (
            "steps",
            "updates_per_step",
            "buffer_capacity",
            "eval_every",
            "eval_episodes",
            "log_every",
            "checkpoint_every",
        )
        for name in positive:
            value = getattr(self, name)
            if not isinstance(value, int) or isinstance(value, bool) or value <= 0:
                raise ValueError(f"{name} must be a positive integer, got {value!r}")
        if not isinstance(self.threads, int) or isinstance(self.threads, bool) or self.threads < 0:
            raise ValueError(f"threads must be >= 0 (0: torch's default), got {self.threads!r}")
        if not isinstance(self.start_training, int) or self.start_training < 0:
            raise ValueError(f"start_training must be >= 0, got {self.start_training!r}")
        if not isinstance(self.seed, int) or self.seed < 0:
            raise ValueError(f"seed must be a non-negative integer, got {self.seed!r}")
        if self.warmup not in ("policy", "uniform"):
            raise ValueError(f"warmup must be 'policy' or 'uniform', got {self.warmup!r}")

    @classmethod
    def field_names(cls) -> list[str]:
        """Names of all fields, in declaration order."""
        return [f.name for f in fields(cls)]
