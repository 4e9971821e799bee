"""Helpers for tests that train tiny runs: specs, metrics without time, TensorBoard points.

The tiny run trains SAC (or RTAC) with 16-unit networks on Pendulum-v1 (200-step episodes).
Its intervals are chosen so that checkpoints (every 170 steps) never fall on an episode
boundary before step 3 400 and always fall inside a logging window (every 70 steps).
"""

from __future__ import annotations

import csv
import dataclasses
from pathlib import Path
from typing import Any

from rtrl.agents import RTACConfig, SACConfig
from rtrl.envs import EnvConfig
from rtrl.training import TrainConfig
from rtrl.training.checkpoint import checkpoint_step
from rtrl.training.spec import RunSpec

#: The same tiny run as command-line flags (for subprocess tests).
TINY_FLAGS = [
    "--env", "Pendulum-v1",
    "--hidden-sizes", "16", "16",
    "--batch-size", "32",
    "--start-training", "100",
    "--log-every", "70",
    "--eval-every", "400",
    "--eval-episodes", "1",
    "--checkpoint-every", "170",
    "--buffer-capacity", "5000",
]  # fmt: skip


def tiny_spec(out: Path, agent: str = "sac", *, env: str = "Pendulum-v1", **train: Any) -> RunSpec:
    """The tiny run in ``out``; ``train`` overrides :class:`TrainConfig` fields."""
    configs: dict[str, Any] = {"sac": SACConfig, "rtac": RTACConfig}
    agent_config = configs[agent](hidden_sizes=(16, 16), batch_size=32)
    defaults: dict[str, Any] = {
        "steps": 800,
        "start_training": 100,
        "log_every": 70,
        "eval_every": 400,
        "eval_episodes": 1,
        "checkpoint_every": 170,
        "buffer_capacity": 5000,
        "progress": False,
        "threads": 1,
    }
    config = TrainConfig(**{**defaults, **train, "out": str(out)})
    return RunSpec(agent, EnvConfig(id=env, real_time=True), agent_config, config)


def with_train(spec: RunSpec, **changes: Any) -> RunSpec:
    """``spec`` with some :class:`TrainConfig` fields changed."""
    return dataclasses.replace(spec, train=dataclasses.replace(spec.train, **changes))


def metrics_without_time(path: Path) -> list[dict[str, str]]:
    """Rows of a metrics.csv, without the ``time_*`` columns."""
    with open(path, newline="") as handle:
        rows = list(csv.DictReader(handle))
    return [{k: v for k, v in row.items() if not k.startswith("time_")} for row in rows]


def tensorboard_points(run_dir: Path) -> list[tuple[str, int, float]]:
    """Every scalar (tag, step, value) in the run's event files but ``time/``, in file order."""
    from tensorboard.backend.event_processing.event_file_loader import EventFileLoader

    points = []
    for path in sorted((run_dir / "tensorboard").iterdir()):
        for event in EventFileLoader(str(path)).Load():
            for value in event.summary.value:
                if not value.tag.startswith("time/"):
                    points.append((value.tag, event.step, value.tensor.float_val[0]))
    return points


def checkpoint_steps(run_dir: Path) -> list[int]:
    """Steps of the complete checkpoints in a run folder, ascending."""
    folder = run_dir / "checkpoint"
    if not folder.is_dir():
        return []
    steps = [checkpoint_step(p) for p in folder.glob("step-*") if (p / "state.pt").exists()]
    return sorted(steps)
