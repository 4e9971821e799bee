"""The CUDA path: both agents update and act on a GPU, and checkpoints move between devices."""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
import pytest
import torch

from rtrl.agents import RTAC, SAC, RTACConfig, SACConfig
from rtrl.agents.common import OffPolicyAgent
from tests.agents.agent_testlib import (
    HIDDEN,
    OBS_DIM,
    action_space,
    make_batch,
    obs_space,
    rtmdp_layout,
)

pytestmark = [
    pytest.mark.gpu,
    pytest.mark.skipif(not torch.cuda.is_available(), reason="needs a CUDA device"),
]


@pytest.mark.parametrize(
    "build",
    [
        lambda d: SAC(SACConfig(hidden_sizes=HIDDEN), obs_space(), action_space(), device=d),
        lambda d: RTAC(
            RTACConfig(hidden_sizes=HIDDEN), obs_space(), action_space(), rtmdp_layout(), device=d
        ),
    ],
    ids=["sac", "rtac"],
)
def test_cuda_update_act_and_checkpoint(build: Callable[[str], OffPolicyAgent]) -> None:
    agent = build("cuda")
    assert agent.device.type == "cuda"
    for i in range(10):
        metrics = agent.update(make_batch(seed=i, device="cuda"))
    assert all(v.device.type == "cuda" for v in metrics.values())
    assert all(torch.isfinite(v) for v in metrics.values())
    obs = np.linspace(-1, 1, OBS_DIM, dtype=np.float32)
    action = agent.act(obs)
    assert action.dtype == np.float32
    assert np.all(np.abs(action) <= 1)
    cpu = build("cpu")
    with pytest.warns(UserWarning, match="random stream"):
        cpu.load_state_dict(agent.state_dict())
    np.testing.assert_allclose(cpu.act(obs, True), agent.act(obs, True), atol=1e-5)
