"""Only the known-harmless warnings are silenced: other Gymnasium and MuJoCo warnings show."""

from __future__ import annotations

import warnings
from pathlib import Path

import gymnasium as gym
import pytest

from rtrl.envs import EnvConfig, MujocoWarning, make_env
from rtrl.envs.quiet import mujoco_warning_handler, quiet_float32_cast, quiet_mujoco_warnings

mujoco = pytest.importorskip("mujoco")

PRECISION = "Box low's precision lowered by casting to float32, current low.dtype=float64"
UNSTABLE_BODY = """
<mujoco><worldbody><body><freejoint/><geom size="0.1"/></body></worldbody></mujoco>
"""


def test_a_mujoco_env_builds_without_warnings_or_log_file(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capfd: pytest.CaptureFixture[str]
) -> None:
    monkeypatch.chdir(tmp_path)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        # HalfCheetah's model uses 'settotalmass'; its float64 observations are cast
        env = make_env(EnvConfig(id="HalfCheetah-v5"))
        env.reset(seed=0)
    assert [str(w.message) for w in caught] == []
    assert "settotalmass" not in capfd.readouterr().out
    assert list(tmp_path.iterdir()) == []  # no MUJOCO_LOG.TXT


def test_other_gymnasium_warnings_still_show_around_the_cast() -> None:
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        with quiet_float32_cast():
            gym.logger.warn(PRECISION)
            gym.logger.warn("Box high's precision lowered by casting to float32, current ...")
            gym.logger.warn("Box high's precision raised")  # not one of the two messages
            gym.logger.warn("obs is not within the observation space")
        gym.logger.warn(PRECISION)  # outside the context: shown again
    shown = [str(w.message).removeprefix("\x1b[33mWARN: ")[:26] for w in caught]
    assert shown == [
        "Box high's precision raise",
        "obs is not within the obse",
        "Box low's precision lowere",
    ]


def test_other_mujoco_warnings_still_show(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.chdir(tmp_path)
    quiet_mujoco_warnings()
    quiet_mujoco_warnings()  # installed once: the handler does not wrap itself
    handler = mujoco.get_mju_user_warning()
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        handler("compiler attribute 'settotalmass' is deprecated and will be removed")
        handler("some other MuJoCo warning")
        model = mujoco.MjModel.from_xml_string(UNSTABLE_BODY)
        data = mujoco.MjData(model)
        data.qvel[:] = 1e30  # MuJoCo's C code warns that the simulation is unstable
        mujoco.mj_step(model, data)
    assert [(w.category, str(w.message)[:20]) for w in caught] == [
        (MujocoWarning, "some other MuJoCo wa"),
        (MujocoWarning, "Nan, Inf or huge val"),
    ]
    assert list(tmp_path.iterdir()) == []


def test_mujoco_handler_chains_to_a_previous_one_and_never_raises(
    capsys: pytest.CaptureFixture[str],
) -> None:
    seen: list[str] = []
    handler = mujoco_warning_handler(seen.append)
    handler("compiler attribute 'settotalmass' is deprecated")
    handler("another")
    assert seen == ["another"]
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # an exception into MuJoCo's C code would abort
        mujoco_warning_handler(None)("unstable")
    assert capsys.readouterr().err == "MuJoCo warning: unstable\n"
