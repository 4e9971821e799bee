"""``default_run_dir``: the default folder of ``rtrl train`` tells the paper's ablations apart."""

from __future__ import annotations

from pathlib import Path

import pytest

from rtrl.agents import RTACConfig, SACConfig
from rtrl.envs import EnvConfig
from rtrl.training import TrainConfig
from rtrl.training.run_dir import default_run_dir
from rtrl.training.spec import RunSpec


def run_dir(agent: str, env: EnvConfig, config: object, seed: int = 0) -> Path:
    return RunSpec(agent, env, config, TrainConfig(seed=seed)).run_dir


def test_defaults_keep_the_plain_name() -> None:
    """The README's first command writes to runs/rtac-Pendulum-v1-s0."""
    assert run_dir("rtac", EnvConfig("Pendulum-v1"), RTACConfig()) == Path(
        "runs/rtac-Pendulum-v1-s0"
    )
    assert run_dir("sac", EnvConfig("Hopper-v5"), SACConfig(), seed=3) == Path(
        "runs/sac-Hopper-v5-s3"
    )
    explicit = RTACConfig(beta=0.2, pop_art=True, separate=False)  # the defaults, given
    assert run_dir("rtac", EnvConfig("Hopper-v5"), explicit) == Path("runs/rtac-Hopper-v5-s0")
    assert default_run_dir("sac", "Hopper-v5", 1) == Path("runs/sac-Hopper-v5-s1")


@pytest.mark.parametrize(
    ("agent", "real_time", "config", "folder"),
    [
        ("sac", False, SACConfig(), "sac-HalfCheetah-v5-e-s0"),
        ("sac", True, SACConfig(pop_art=False), "sac-HalfCheetah-v5-no-popart-s0"),
        ("sac", False, SACConfig(pop_art=False), "sac-HalfCheetah-v5-e-no-popart-s0"),
        ("rtac", True, RTACConfig(separate=True), "rtac-HalfCheetah-v5-separate-s0"),
        ("rtac", True, RTACConfig(beta=0.4), "rtac-HalfCheetah-v5-beta0.4-s0"),
        ("rtac", True, RTACConfig(beta=0.05), "rtac-HalfCheetah-v5-beta0.05-s0"),
        (
            "rtac",
            True,
            RTACConfig(pop_art=False, separate=True, beta=0.3),
            "rtac-HalfCheetah-v5-no-popart-separate-beta0.3-s0",
        ),
    ],
)
def test_each_ablation_setting_adds_its_tag(
    agent: str, real_time: bool, config: object, folder: str
) -> None:
    env = EnvConfig("HalfCheetah-v5", real_time=real_time)
    assert run_dir(agent, env, config) == Path("runs") / folder


def test_ablations_of_one_env_and_seed_never_share_a_folder() -> None:
    env, turn_based = EnvConfig("Ant-v5"), EnvConfig("Ant-v5", real_time=False)
    folders = [
        run_dir("sac", env, SACConfig()),
        run_dir("sac", turn_based, SACConfig()),
        run_dir("sac", turn_based, SACConfig(pop_art=False)),
        run_dir("rtac", env, RTACConfig()),
        run_dir("rtac", env, RTACConfig(separate=True)),
        run_dir("rtac", env, RTACConfig(pop_art=False)),
        run_dir("rtac", env, RTACConfig(beta=0.1)),
        run_dir("rtac", env, RTACConfig(beta=0.4)),
    ]
    assert len(set(folders)) == len(folders)


def test_an_explicit_out_wins() -> None:
    spec = RunSpec("sac", EnvConfig(real_time=False), SACConfig(), TrainConfig(out="here"))
    assert spec.run_dir == Path("here")
