"""The lean acting path: numpy on live parameter views equals torch, stays current, exports."""

from __future__ import annotations

import copy
from pathlib import Path

import numpy as np
import pytest

from rtrl.nn import NumpyPolicy
from tests.agents.agent_testlib import OBS_DIM, make_batch
from tests.agents.test_common import FACTORIES, Factory, rtac, sac


def observations(n: int = 10) -> np.ndarray:
    return np.random.default_rng(0).normal(size=(n, OBS_DIM)).astype(np.float32)


@FACTORIES
def test_numpy_act_equals_torch_act_and_follows_updates(make: Factory) -> None:
    agent = make(seed=2)
    for step in range(3):
        for obs in observations():
            twin = copy.deepcopy(agent.generator.get_state())
            stochastic = agent.act(obs)
            agent.generator.set_state(twin)  # the torch path draws the same noise
            np.testing.assert_allclose(stochastic, agent._act_torch(obs, False), atol=1e-6)
            np.testing.assert_allclose(agent.act(obs, True), agent._act_torch(obs, True), atol=1e-6)
        agent.update(make_batch(seed=step))  # parameters change in place: views stay current


@FACTORIES
def test_export_is_a_copy_that_round_trips(make: Factory, tmp_path: Path) -> None:
    agent = make(seed=1)
    exported = agent.numpy_policy(seed=0)
    obs = observations()
    before = [agent.act(x, True) for x in obs]
    path = tmp_path / "policy.npz"
    exported.save(path)
    agent.update(make_batch())
    loaded = NumpyPolicy.load(path)
    for x, action in zip(obs, before, strict=True):
        np.testing.assert_array_equal(exported.act(x, True), action)
        np.testing.assert_array_equal(loaded.act(x, True), action)
    assert not np.array_equal(agent.act(obs[0], True), before[0])  # the export did not follow
    assert loaded.metadata["agent"] == agent.name
    assert loaded.metadata["obs_dim"] == OBS_DIM


@pytest.mark.parametrize("make", [sac, rtac], ids=["sac", "rtac"])
def test_act_after_load_state_dict_uses_the_loaded_weights(make: Factory) -> None:
    source, target = make(seed=1), make(seed=2)
    source.update(make_batch())
    obs = observations(1)[0]
    target.act(obs, True)  # build the views before loading
    target.load_state_dict(source.state_dict())
    np.testing.assert_array_equal(target.act(obs, True), source.act(obs, True))
