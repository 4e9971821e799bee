"""``--env module:EnvName-v0``: rtrl trains and exports a user's env, like gymnasium.make."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from rtrl.nn import NumpyPolicy
from tests.cli_runner import TINY, run_rtrl

CUSTOM = "tests.envs.custom_env:CustomBox-v0"


def test_train_and_export_a_custom_env(tmp_path: Path) -> None:
    run_dir = tmp_path / "run"
    flags = [*TINY, "--env", CUSTOM, "--steps", "120", "--out", str(run_dir)]
    result = run_rtrl("train", "sac", *flags)
    assert result.returncode == 0, result.stderr
    assert run_rtrl("export", str(run_dir)).returncode == 0
    policy = NumpyPolicy.load(run_dir / "policy.npz")
    assert policy.metadata["env"] == CUSTOM
    assert policy.action_bounds is not None
    np.testing.assert_array_equal(policy.action_bounds.low, [0.0, -2.0])
    np.testing.assert_array_equal(policy.action_bounds.high, [4.0, 1.0])
    centre = policy.to_env_action(np.zeros(2, np.float32))  # float32, as RescaleAction
    np.testing.assert_allclose(centre, [2.0, -0.5], atol=1e-7)


def test_a_module_that_cannot_be_imported_is_one_line(tmp_path: Path) -> None:
    flags = ["--env", "no_such_module:Env-v0", *TINY[2:], "--out", str(tmp_path / "run")]
    result = run_rtrl("train", "sac", *flags)
    assert result.returncode == 2
    assert "cannot import module 'no_such_module'" in result.stderr
    assert len(result.stderr.strip().splitlines()) == 1
    assert "Traceback" not in result.stderr
