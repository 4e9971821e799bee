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
from tests.training.runlib import tiny_spec


def with_env_kwargs(spec: RunSpec, env_kwargs: dict[str, Any] | None) -> RunSpec:
    return dataclasses.replace(spec, env=dataclasses.replace(spec.env, env_kwargs=env_kwargs))


def test_env_kwargs_round_trip_through_config_json(tmp_path: Path) -> None:
    spec = with_env_kwargs(tiny_spec(tmp_path), {"g": 5.0, "nested": {"a": [1, 2]}})
    assert RunSpec.from_dict(json.loads(json.dumps(spec.to_dict()))) == spec
    old = spec.to_dict()  # a config.json written before env_kwargs existed
    del old["env"]["env_kwargs"]
    assert RunSpec.from_dict(old).env == EnvConfig(id="Pendulum-v1", real_time=True)


def test_runs_made_before_the_observation_form_existed_resume_flat(tmp_path: Path) -> None:
    """Every run before EnvConfig.observation was flat, an image env too (which "auto" now
    makes a dict): a config.json without the field reads as flat, one with it as written."""
    spec = tiny_spec(tmp_path)
    assert spec.env.observation == "auto"
    assert RunSpec.from_dict(spec.to_dict()) == spec
    old = spec.to_dict()
    del old["env"]["observation"]
    assert RunSpec.from_dict(old).env.observation == "flat"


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
