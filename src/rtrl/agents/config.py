"""``AgentConfig``: the hyperparameters SAC and RTAC share (paper Table "Hyperparameters")."""

from __future__ import annotations

import dataclasses
from typing import Any


@dataclasses.dataclass(frozen=True)
class AgentConfig:
    """Hyperparameters common to SAC and RTAC (paper defaults)."""

    batch_size: int = 256
    """Transitions per gradient step."""
    hidden_sizes: tuple[int, ...] = (256, 256)
    """Hidden layer widths of every MLP (ReLU)."""
    lr: float = 3e-4
    """Adam learning rate."""
    gamma: float = 0.99
    """Discount factor γ."""
    tau: float = 0.005
    """Polyak coefficient τ of the target networks and target Pop-Art statistics."""
    reward_scale: float = 5.0
    """Rewards are multiplied by this inside the losses."""
    entropy_scale: float = 1.0
    """Entropy coefficient on the scaled rewards (α = entropy_scale / reward_scale = 0.2)."""
    pop_art: bool = True
    """Normalise value targets with Pop-Art (as the paper's runs; needed with RTAC's merged
    networks); off gives canonical SAC."""
    pop_art_beta: float = 3e-4
    """Floor of the Pop-Art statistics step size (the paper's "Pop-Art alpha")."""
    bf16: bool = False
    """Opt-in: matrix products of the losses in bfloat16 (torch.autocast): faster on CPUs
    with AVX-512-BF16/AMX and on GPUs, less precise; values and log-probs stay float32."""

    def __post_init__(self) -> None:
        """Validate the shared fields; ``ValueError`` naming the bad ones.

        Also turns ``hidden_sizes`` into a tuple (configs rebuilt from JSON hold lists).
        """
        object.__setattr__(self, "hidden_sizes", tuple(self.hidden_sizes))
        checks = {  # field: (valid, what is valid)
            "batch_size": (self.batch_size >= 1, "a positive integer"),
            "hidden_sizes": (
                len(self.hidden_sizes) > 0 and min(self.hidden_sizes) >= 1,
                "one or more positive layer widths",
            ),
            "lr": (self.lr > 0, "> 0"),
            "gamma": (0.0 <= self.gamma <= 1.0, "in [0, 1]"),
            "tau": (0.0 < self.tau <= 1.0, "in (0, 1]"),
            "reward_scale": (self.reward_scale > 0, "> 0"),
            "entropy_scale": (self.entropy_scale >= 0, ">= 0"),
            "pop_art_beta": (0.0 < self.pop_art_beta <= 1.0, "in (0, 1]"),
        }
        bad = [(name, valid) for name, (ok, valid) in checks.items() if not ok]
        if bad:
            shown = "; ".join(
                f"{name} must be {valid}, got {getattr(self, name)!r}" for name, valid in bad
            )
            raise ValueError(f"invalid {type(self).__name__}: {shown}")


def config_to_dict(config: Any) -> dict[str, Any]:
    """A dataclass config as plain JSON/``weights_only``-safe values (tuples → lists)."""
    return {
        k: list(v) if isinstance(v, tuple) else v for k, v in dataclasses.asdict(config).items()
    }
