"""rtrl export: a run's policy as an .npz that acts without torch, like the agent."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np

from rtrl.training.evaluate_run import load_run_agent
from tests.cli_runner import TINY, run_rtrl

ACT_WITHOUT_TORCH = """
import json, sys
sys.modules["torch"] = None  # any import of torch now fails
import numpy as np
from rtrl.nn.numpy_policy import NumpyPolicy
policy = NumpyPolicy.load(sys.argv[1])
obs = np.asarray(json.loads(sys.argv[2]), np.float32)
print(json.dumps([policy.act(o, deterministic=True).tolist() for o in obs]))
print(json.dumps([policy.act_env(o, deterministic=True).tolist() for o in obs]))
print(json.dumps(policy.metadata))
"""


def test_exported_policy_acts_like_the_agent_without_torch(tmp_path: Path) -> None:
    run_dir = tmp_path / "run"
    assert run_rtrl("train", "rtac", *TINY, "--steps", "400", "--out", str(run_dir)).returncode == 0
    result = run_rtrl("export", str(run_dir))
    assert result.returncode == 0, result.stderr
    assert "step 400" in result.stdout
    obs = np.random.default_rng(0).uniform(-1, 1, (5, 4)).astype(np.float32)
    done = subprocess.run(
        [sys.executable, "-c", ACT_WITHOUT_TORCH, str(run_dir / "policy.npz"),
         json.dumps(obs.tolist())],
        capture_output=True, text=True, check=True,
    )  # fmt: skip
    actions_line, env_actions_line, metadata_line = done.stdout.splitlines()
    agent = load_run_agent(run_dir).agent
    expected = np.array([agent.act(o, deterministic=True) for o in obs])
    np.testing.assert_array_equal(np.array(json.loads(actions_line)), expected)
    # Pendulum's torque bounds are [-2, 2]: the file records them, act_env applies them
    np.testing.assert_array_equal(np.array(json.loads(env_actions_line)), 2 * expected)
    assert "act_env() in the env's bounds [-2.0, 2.0]\n" in result.stdout
    metadata = json.loads(metadata_line)
    assert metadata["env"] == "Pendulum-v1"
    assert metadata["real_time"] is True
    assert metadata["step"] == 400


def test_export_without_checkpoint_is_one_line(tmp_path: Path) -> None:
    result = run_rtrl("export", str(tmp_path))
    assert result.returncode == 2
    assert "not an rtrl run folder" in result.stderr
    assert "Traceback" not in result.stderr
