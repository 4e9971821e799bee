"""The optimised updates equal plain ones (``plain_reference``) over 100 updates.

Both read their hyperparameters from the agent's config, which moves every one of them
away from its default (``agent_testlib.REFERENCE``), so an agent that ignores one differs.
"""

from __future__ import annotations

import dataclasses

import pytest
import torch
from torch import nn

from rtrl.agents import RTAC, SAC, RTACConfig, SACConfig
from rtrl.buffers.batch import Batch
from tests.agents.agent_testlib import (
    action_space,
    make_batch,
    obs_space,
    rtac_config,
    rtmdp_layout,
    sac_config,
)
from tests.agents.plain_reference import PlainRTAC, PlainSAC, member

UPDATES = 100
HIDDEN = (32, 32)


def to_dtype(agent: SAC | RTAC, dtype: torch.dtype) -> None:
    """Cast every network and statistic of ``agent`` (before its first optimiser step)."""
    for module in agent._state_modules().values():
        module.to(dtype)
    for popart in (agent.popart, agent.popart_target):
        for name in ("mean", "mean_square", "std"):
            setattr(popart, name, getattr(popart, name).to(dtype))


def batch_in(dtype: torch.dtype, seed: int) -> Batch:
    return make_batch(size=16, seed=seed).map(lambda t: t.to(dtype))


def assert_close(actual: torch.Tensor, expected: torch.Tensor) -> None:
    scale = float(expected.detach().abs().max())
    torch.testing.assert_close(actual, expected, rtol=1e-5, atol=1e-5 * scale)


def assert_same_network(ensemble: nn.Module, plain: list[nn.Sequential], last: bool) -> None:
    for i, reference in enumerate(plain):
        for p, q in zip(
            member(ensemble, i, last).parameters(), reference.parameters(), strict=True
        ):
            assert_close(p, q)


@pytest.mark.parametrize("dtype", [torch.float64, torch.float32], ids=["f64", "f32"])
def test_sac_update_equals_plain_sac(dtype: torch.dtype) -> None:
    config = sac_config(hidden_sizes=HIDDEN)
    agent = SAC(config, obs_space(), action_space(), rtmdp_layout(), seed=3)
    to_dtype(agent, dtype)
    plain = PlainSAC(agent)
    for i in range(UPDATES):
        batch = batch_in(dtype, i)
        agent.update(batch)
        plain.update(batch)
    for p, q in zip(agent.actor.parameters(), plain.actor.parameters(), strict=True):
        assert_close(p, q)
    assert_same_network(agent.critic, plain.q, False)
    assert_same_network(agent.critic_target, plain.q_target, False)
    assert agent.popart.mean.item() == pytest.approx(plain.stats.mu, rel=1e-5)
    assert agent.popart.std.item() == pytest.approx(plain.stats.sigma, rel=1e-5)
    assert agent.popart_target.mean.item() == pytest.approx(plain.stats_target.mu, rel=1e-5)
    assert agent.popart_target.std.item() == pytest.approx(plain.stats_target.sigma, rel=1e-5)


@pytest.mark.parametrize("dtype", [torch.float64, torch.float32], ids=["f64", "f32"])
def test_rtac_update_equals_plain_rtac(dtype: torch.dtype) -> None:
    config = rtac_config(hidden_sizes=HIDDEN)
    agent = RTAC(config, obs_space(), action_space(), rtmdp_layout(), seed=3)
    to_dtype(agent, dtype)
    plain = PlainRTAC(agent)
    for i in range(UPDATES):
        batch = batch_in(dtype, i)
        agent.update(batch)
        plain.update(batch)
    model, target = agent.model, agent.model_target
    assert_same_network(model.trunk, [net["trunk"] for net in plain.nets], True)
    assert_same_network(model.value_head, [net["value"] for net in plain.nets], False)
    assert_same_network(target.trunk, [net["trunk"] for net in plain.targets], True)
    assert_same_network(target.value_head, [net["value"] for net in plain.targets], False)
    for i, net in enumerate(plain.nets):
        for p, q in zip(
            model.policy_heads[i].parameters(), net["policy"].parameters(), strict=True
        ):
            assert_close(p, q)
    assert agent.popart.mean.item() == pytest.approx(plain.stats.mu, rel=1e-5)
    assert agent.popart.std.item() == pytest.approx(plain.stats.sigma, rel=1e-5)
    assert agent.popart_target.mean.item() == pytest.approx(plain.stats_target.mu, rel=1e-5)
    assert agent.popart_target.std.item() == pytest.approx(plain.stats_target.sigma, rel=1e-5)


def test_the_reference_is_not_vacuous() -> None:
    """A plain update with another discount factor is told apart by the same checks."""
    config = sac_config(hidden_sizes=HIDDEN)
    agent = SAC(config, obs_space(), action_space(), rtmdp_layout(), seed=3)
    plain = PlainSAC(agent)
    plain.cfg = dataclasses.replace(plain.cfg, gamma=0.95)
    for i in range(5):
        batch = batch_in(torch.float32, i)
        agent.update(batch)
        plain.update(batch)
    with pytest.raises(AssertionError):
        assert_same_network(agent.critic, plain.q, False)


@pytest.mark.parametrize("agent_class", [SAC, RTAC], ids=["sac", "rtac"])
def test_bf16_opt_in_stays_close_to_float32(agent_class: type[SAC] | type[RTAC]) -> None:
    """bf16 changes the numerics (not exact), but one update's losses agree to a few %."""
    config_class = SACConfig if agent_class is SAC else RTACConfig
    metrics = []
    for bf16 in (False, True):
        config = config_class(hidden_sizes=HIDDEN, bf16=bf16)
        agent = agent_class(config, obs_space(), action_space(), rtmdp_layout(), seed=3)
        metrics.append(agent.update(batch_in(torch.float32, 0)))
    fp32, bf16 = metrics
    for key in ("train/loss_critic", "train/entropy", "train/popart_mu"):
        assert bf16[key].dtype == torch.float32
        assert bf16[key].item() == pytest.approx(fp32[key].item(), rel=0.05, abs=0.02)
