"""The numpy policy: same actions as the torch policy, ``.npz`` round trip, no torch import."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch

from rtrl import nn as rtrl_nn
from rtrl.nn import NumpyPolicy, TanhGaussianPolicy, numpy_policy


def policy_pair(seed: int = 0) -> tuple[TanhGaussianPolicy, NumpyPolicy]:
    torch.manual_seed(seed)
    torch_policy = TanhGaussianPolicy(5, 3, (16, 8))
    with torch.no_grad():
        torch_policy.head.linear.bias[3:] = torch.tensor([-30.0, 0.5, 9.0])  # hit both clamps
    layers = [(w.detach().numpy(), b.detach().numpy()) for w, b in torch_policy.affine_layers()]
    return torch_policy, NumpyPolicy(layers)


def test_matches_the_torch_policy_deterministic_and_with_given_noise() -> None:
    torch_policy, policy = policy_pair()
    obs = np.random.default_rng(0).normal(size=(20, 5)).astype(np.float32)
    noise = np.random.default_rng(1).normal(size=(20, 3)).astype(np.float32)
    with torch.no_grad():
        pi = torch_policy(torch.from_numpy(obs))
        mode = pi.mode().numpy()
        sampled = pi.reparameterize(torch.from_numpy(noise))[0].numpy()
    for i in range(20):
        np.testing.assert_allclose(policy.act(obs[i], deterministic=True), mode[i], atol=1e-6)
        np.testing.assert_allclose(policy.act(obs[i], noise=noise[i]), sampled[i], atol=1e-6)
        assert policy.act(obs[i]).dtype == np.float32


def test_log_std_bounds_equal_the_torch_ones() -> None:
    assert (numpy_policy.LOG_STD_MIN, numpy_policy.LOG_STD_MAX) == (
        rtrl_nn.LOG_STD_MIN,
        rtrl_nn.LOG_STD_MAX,
    )


def test_save_load_round_trip_and_seeded_noise(tmp_path: Path) -> None:
    _, policy = policy_pair()
    policy.metadata["agent"] = "SAC"
    path = tmp_path / "policy.npz"
    policy.save(path)
    assert path.exists()
    assert not (tmp_path / "policy.npz.npz").exists()
    loaded = NumpyPolicy.load(path, seed=3)
    again = NumpyPolicy.load(path, seed=3)
    obs = np.linspace(-1, 1, 5, dtype=np.float32)
    np.testing.assert_array_equal(loaded.act(obs, True), policy.act(obs, True))
    np.testing.assert_array_equal(loaded.act(obs), again.act(obs))
    assert loaded.metadata == {"agent": "SAC"}


def test_rejects_bad_input(tmp_path: Path) -> None:
    _, policy = policy_pair()
    with pytest.raises(ValueError, match=r"shape \(5,\), got \(4,\)"):
        policy.act(np.zeros(4, np.float32))
    other = tmp_path / "other.npz"
    np.savez(other, x=np.zeros(2))
    with pytest.raises(ValueError, match="not an rtrl numpy policy"):
        NumpyPolicy.load(other)
    with pytest.raises(ValueError, match="do not chain"):
        NumpyPolicy([(np.zeros((3, 4)), np.zeros(4)), (np.zeros((5, 2)), np.zeros(2))])


def test_loads_and_acts_without_torch(tmp_path: Path) -> None:
    _, policy = policy_pair()
    path = tmp_path / "policy.npz"
    policy.save(path)
    code = (
        "import sys, numpy as np\n"
        "from rtrl.nn.numpy_policy import NumpyPolicy\n"
        f"p = NumpyPolicy.load({str(path)!r})\n"
        "print(p.act(np.zeros(5, np.float32), True).shape)\n"
        "assert 'torch' not in sys.modules\n"
    )
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert done.returncode == 0, done.stderr
    assert done.stdout.strip() == "(3,)"
