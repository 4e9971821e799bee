"""Named presets: complete sets of configs that command-line flags then override.

``rtrl train rtac --preset demo`` starts from the preset's configs; any explicit flag
(``--steps 3000``) replaces that one field. The default preset, ``paper``, is the paper's
MuJoCo hyperparameters (Table "Hyperparameters") with rtrl's logging defaults.
"""

from __future__ import annotations

from dataclasses import dataclass, field

from rtrl.agents import RTACConfig, SACConfig
from rtrl.envs import EnvConfig
from rtrl.training import TrainConfig


@dataclass(frozen=True)
class Preset:
    """A named starting point for ``rtrl train``."""

    name: str
    description: str
    env: EnvConfig = field(default_factory=EnvConfig)
    train: TrainConfig = field(default_factory=TrainConfig)
    sac: SACConfig = field(default_factory=SACConfig)
    rtac: RTACConfig = field(default_factory=RTACConfig)


PRESETS: dict[str, Preset] = {
    preset.name: preset
    for preset in (
        Preset("paper", "paper hyperparameters; evaluation every 5 000 steps (10 episodes)"),
        Preset(
            "paper-eval",
            "paper hyperparameters and protocol: every 20 000 steps, whole episodes until "
            "at least 100 000 test steps",
            train=TrainConfig(eval_every=20_000, eval_steps=100_000),
        ),
        Preset(
            "demo",
            "a 1-2 minute real-time run on Pendulum-v1 (start training after 1 000 steps)",
            env=EnvConfig(id="Pendulum-v1"),
            train=TrainConfig(
                steps=6_000,
                start_training=1_000,
                eval_every=1_000,
                eval_episodes=3,
                log_every=500,
                checkpoint_every=2_000,
            ),
        ),
        Preset(
            "pendulum-20k",
            "the Pendulum-v1 benchmark: paper defaults, 20 000 steps",
            env=EnvConfig(id="Pendulum-v1"),
            train=TrainConfig(steps=20_000, eval_every=2_000, eval_episodes=10),
        ),
        Preset(
            "mujoco-sanity",
            "InvertedPendulum-v5, 30 000 steps (should approach the maximum return 1000)",
            env=EnvConfig(id="InvertedPendulum-v5"),
            train=TrainConfig(steps=30_000, eval_every=5_000, eval_episodes=10),
        ),
    )
}
