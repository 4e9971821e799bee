"""The numpy policy: same actions as the torch policy, ``.npz`` round trip, no torch import."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
import pytest
import torch
from gymnasium import spaces

from rtrl import nn as rtrl_nn
from rtrl.nn import NumpyPolicy, TanhGaussianPolicy, numpy_policy
from rtrl.nn.numpy_policy import ActionBounds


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
    assert (rtrl_nn.LOG_STD_MIN, rtrl_nn.LOG_STD_MAX) == (-20.0, 2.0)  # docs/design.md


def test_stochastic_actions_use_the_seeded_generator() -> None:
    torch_policy, _ = policy_pair()
    layers = [(w.detach().numpy(), b.detach().numpy()) for w, b in torch_policy.affine_layers()]
    policy, rng = NumpyPolicy(layers, seed=7), np.random.default_rng(7)
    obs = np.linspace(-1, 1, 5, dtype=np.float32)
    for _ in range(3):  # tanh(mean + std·ε), ε the generator's next standard normals
        noise = rng.standard_normal(3, dtype=np.float32)
        np.testing.assert_array_equal(policy.act(obs), policy.act(obs, noise=noise))
    assert not np.array_equal(policy.act(obs), policy.act(obs, deterministic=True))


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
    policy.save(other)
    with np.load(other) as data:
        members = {name: data[name] for name in data.files}
    header = json.loads(str(members["header"]))
    members["header"] = np.array(json.dumps({**header, "version": 2}))
    np.savez(other, **members)
    with pytest.raises(ValueError, match=r"holds format 'rtrl-numpy-policy' version 2, this rtrl"):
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


def policy_with_bounds(
    low: list[float], high: list[float], dtype: type = np.float32
) -> NumpyPolicy:
    layers = [(np.zeros((4, 2 * len(low)), np.float32), np.zeros(2 * len(low), np.float32))]
    return NumpyPolicy(
        layers, action_bounds=ActionBounds(np.array(low, dtype), np.array(high, dtype))
    )


@pytest.mark.parametrize("dtype", [np.float32, np.float64])
def test_to_env_action_is_what_rescale_action_applies(dtype: type) -> None:
    low, high = [0.0, -2.0, -0.3], [4.0, 1.0, 0.7]
    policy = policy_with_bounds(low, high, dtype)
    applied: list[np.ndarray] = []

    class Record(gym.Env[np.ndarray, np.ndarray]):
        action_space = spaces.Box(np.array(low, dtype), np.array(high, dtype), dtype=dtype)
        observation_space = spaces.Box(-1.0, 1.0, (1,), np.float32)

        def step(self, action: np.ndarray) -> Any:
            applied.append(action)
            return np.zeros(1, np.float32), 0.0, False, False, {}

    env = gym.wrappers.RescaleAction(Record(), dtype(-1.0), dtype(1.0))  # as make_env: float32
    actions = np.random.default_rng(0).uniform(-1, 1, (50, 3)).astype(np.float32)
    actions[:3] = [[-1, -1, -1], [1, 1, 1], [0, 0, 0]]
    for action in actions:
        env.step(action)
        np.testing.assert_array_equal(policy.to_env_action(action), applied[-1])  # bit for bit
        assert policy.to_env_action(action).dtype == applied[-1].dtype
    np.testing.assert_allclose(policy.to_env_action(actions[0]), low, atol=1e-6)
    np.testing.assert_allclose(policy.to_env_action(actions[1]), high, atol=1e-6)
    np.testing.assert_allclose(
        policy.to_env_action(actions),  # low + (a + 1)·(high − low)/2
        np.array(low) + (actions + 1) * (np.array(high) - np.array(low)) / 2,
        atol=1e-6,
    )


def test_act_env_is_act_rescaled_and_bounds_survive_save(tmp_path: Path) -> None:
    _, plain = policy_pair()
    bounds = ActionBounds(
        np.array([0.0, -2.0, 1.0], np.float32), np.array([4.0, 1.0, 3.0], np.float32)
    )
    policy = NumpyPolicy(plain.layers, action_bounds=bounds)
    obs = np.linspace(-1, 1, 5, dtype=np.float32)
    action = policy.act(obs, deterministic=True)
    assert np.all(np.abs(action) <= 1.0)
    np.testing.assert_array_equal(
        policy.act_env(obs, deterministic=True), policy.to_env_action(action)
    )
    noise = np.ones(3, np.float32)
    np.testing.assert_array_equal(
        policy.act_env(obs, noise=noise), policy.to_env_action(policy.act(obs, noise=noise))
    )
    policy.save(tmp_path / "policy.npz")
    loaded = NumpyPolicy.load(tmp_path / "policy.npz")
    assert loaded.action_bounds is not None
    for saved, original in zip(loaded.action_bounds, bounds, strict=True):
        np.testing.assert_array_equal(saved, original)
        assert saved.dtype == original.dtype
    np.testing.assert_array_equal(loaded.act_env(obs, True), policy.act_env(obs, True))


def test_a_policy_saved_without_bounds_loads_and_says_so(tmp_path: Path) -> None:
    _, policy = policy_pair()
    path = tmp_path / "old.npz"
    policy.save(path)  # no bounds: the file has exactly the members of rtrl's first format
    with np.load(path) as data:
        assert sorted(data.files) == [
            "bias0",
            "bias1",
            "bias2",
            "header",
            "weight0",
            "weight1",
            "weight2",
        ]
    loaded = NumpyPolicy.load(path)
    assert loaded.action_bounds is None
    obs = np.zeros(5, np.float32)
    np.testing.assert_array_equal(loaded.act(obs, True), policy.act(obs, True))
    with pytest.raises(ValueError, match="does not know the env's action bounds"):
        loaded.act_env(obs, True)


def test_bad_bounds_are_refused() -> None:
    with pytest.raises(ValueError, match=r"shape \(1,\), got \(2,\)"):
        NumpyPolicy(
            [(np.zeros((3, 2)), np.zeros(2))], action_bounds=ActionBounds(np.zeros(2), np.ones(2))
        )
    with pytest.raises(ValueError, match="finite low < high"):
        policy_with_bounds([0.0, 1.0], [1.0, 1.0])
    with pytest.raises(ValueError, match="finite low < high"):
        policy_with_bounds([0.0], [np.inf])
