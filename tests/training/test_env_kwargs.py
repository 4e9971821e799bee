"""EnvConfig.env_kwargs is part of the run: stored in config.json and compared on resume."""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path
from typing import Any

import pytest

from rtrl.envs import EnvConfig
from rtrl.training.loop import train
from rtrl.training.run_dir import RunDirError
from rtrl.training.spec import RunSpec
from tests.training.runlib import tiny_spec, with_train


def with_env_kwargs(spec: RunSpec, env_kwargs: dict[str, Any] | None) -> RunSpec:
    return dataclasses.replace(spec, env=dataclasses.replace(spec.env, env_kwargs=env_kwargs))


def test_env_kwargs_round_trip_through_config_json(tmp_path: Path) -> None:
    spec = with_env_kwargs(tiny_spec(tmp_path), {"g": 5.0, "nested": {"a": [1, 2]}})
    assert RunSpec.from_dict(json.loads(json.dumps(spec.to_dict()))) == spec
    old = spec.to_dict()  # a config.json written before env_kwargs existed
    del old["env"]["env_kwargs"]
    assert RunSpec.from_dict(old).env == EnvConfig(id="Pendulum-v1", real_time=True)


def test_runs_made_before_the_observation_form_existed_still_compare_equal(
    tmp_path: Path,
) -> None:
    """A config.json without EnvConfig.observation (every run made before it) compares at
    its default, "auto", which is the flat form those runs had: the same command finds the
    run finished, it does not report a changed config."""
    spec = tiny_spec(tmp_path / "run", steps=30)
    assert spec.env.observation == "auto"
    assert train(spec).step == 30
    path = tmp_path / "run" / "config.json"
    stored = json.loads(path.read_text())
    del stored["env"]["observation"]
    path.write_text(json.dumps(stored))
    assert RunSpec.from_dict(stored) == RunSpec.from_dict(spec.to_dict())
    assert train(spec).status == "already finished"


def test_an_old_image_run_is_told_to_continue_in_the_flat_form(tmp_path: Path) -> None:
    """Before images stayed uint8, an image env trained on the flat form; "auto" now gives
    it the dict form, which the old checkpoint cannot load: one line says what to pass."""
    import gymnasium as gym

    from tests.envs.test_make import ImageEnv

    gym.register("rtrl-test/OldImage-v0", entry_point=ImageEnv, max_episode_steps=20)
    try:
        flat = tiny_spec(tmp_path / "run", env="rtrl-test/OldImage-v0", steps=30)
        flat = dataclasses.replace(flat, env=dataclasses.replace(flat.env, observation="flat"))
        assert train(flat).step == 30  # the flat form, as every run before the field
        path = tmp_path / "run" / "config.json"
        stored = json.loads(path.read_text())
        del stored["env"]["observation"]
        path.write_text(json.dumps(stored))
        auto = dataclasses.replace(flat, env=dataclasses.replace(flat.env, observation="auto"))
        with pytest.raises(RunDirError, match="--observation flat"):
            train(with_train(auto, steps=40))
        assert train(with_train(flat, steps=40, force=True)).step == 40
    finally:
        del gym.registry["rtrl-test/OldImage-v0"]


def test_changed_env_kwargs_refuse_to_resume(tmp_path: Path) -> None:
    spec = with_env_kwargs(tiny_spec(tmp_path / "run", steps=30), {"g": 5.0})
    assert train(spec).step == 30
    stored = json.loads((tmp_path / "run" / "config.json").read_text())
    assert stored["env"]["env_kwargs"] == {"g": 5.0}
    changes: list[dict[str, Any] | None] = [{"g": 9.0}, None]
    for changed in changes:
        with pytest.raises(RunDirError, match=r"different config: env\.env_kwargs"):
            train(with_env_kwargs(spec, changed))
    assert train(spec).status == "already finished"  # the same kwargs: the same run
