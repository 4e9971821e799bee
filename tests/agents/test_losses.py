"""``losses()`` is a pure function of parameters, batch, ``y`` and noise (docs/design.md, layers).

``update()`` takes the target ``y`` (step 1) and the Pop-Art step (2) itself, so that the
loss terms (3)–(5) can be computed, inspected and differentiated any number of times
without changing the agent.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import pytest
import torch

from rtrl.agents import RTAC, SAC
from rtrl.buffers.batch import Batch
from tests.agents.agent_testlib import (
    action_space,
    make_batch,
    obs_space,
    outside_noise,
    perturb_,
    rtac_config,
    rtmdp_layout,
    sac_config,
)

Trained = Callable[[], SAC | RTAC]


def trained(agent: SAC | RTAC) -> SAC | RTAC:
    """``agent`` past Pop-Art's warm-up, with Adam state and a target unlike its network."""
    for i in range(10):
        agent.update(make_batch(seed=i))
    perturb_(agent.critic_target if isinstance(agent, SAC) else agent.model_target)
    assert agent.config.pop_art
    assert agent.popart.updates >= 8  # a Pop-Art step would rescale the value layers
    return agent


def sac(**overrides: object) -> SAC | RTAC:
    return trained(SAC(sac_config(**overrides), obs_space(), action_space(), seed=4))


def rtac(**overrides: object) -> SAC | RTAC:
    config = rtac_config(**overrides)
    return trained(RTAC(config, obs_space(), action_space(), rtmdp_layout(), seed=4))


def snapshot(agent: SAC | RTAC) -> dict[str, Any]:
    """A copy of everything the agent holds.

    ``state_dict`` has the parameters, buffers, Pop-Art statistics and update counters,
    optimiser state and generator state; the gradients are added.
    """
    state = agent.state_dict()
    for name, module in agent._state_modules().items():
        for key, param in module.named_parameters():
            state[f"grad/{name}.{key}"] = param.grad
    return _clone(state)


def _clone(value: Any) -> Any:
    if isinstance(value, torch.Tensor):
        return value.detach().clone()
    if isinstance(value, dict):
        return {k: _clone(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return type(value)(_clone(v) for v in value)
    return value


def assert_identical(actual: Any, expected: Any, path: str = "") -> None:
    """Exact equality of nested dicts/lists/tensors (bit for bit, NaN-free)."""
    if isinstance(expected, torch.Tensor):
        assert isinstance(actual, torch.Tensor), path
        assert torch.equal(actual, expected), f"{path} changed"
    elif isinstance(expected, dict):
        assert set(actual) == set(expected), path
        for key in expected:
            assert_identical(actual[key], expected[key], f"{path}/{key}")
    elif isinstance(expected, list | tuple):
        assert len(actual) == len(expected), path
        for i, (a, e) in enumerate(zip(actual, expected, strict=True)):
            assert_identical(a, e, f"{path}[{i}]")
    else:
        assert actual == expected, f"{path}: {actual!r} != {expected!r}"


@pytest.mark.parametrize(
    "make",
    [
        sac,
        lambda: sac(auto_entropy=True),
        rtac,
        lambda: rtac(separate=True),
    ],
    ids=["sac", "sac-auto-entropy", "rtac-merged", "rtac-separate"],
)
def test_losses_twice_are_identical_and_change_nothing(make: Trained) -> None:
    agent = make()
    batch: Batch = make_batch(seed=99)
    before = snapshot(agent)
    if isinstance(agent, SAC):
        noise_next, noise = outside_noise(batch.action.shape, 2)
        y = agent.q_target(batch, noise_next)
    else:
        (noise,) = outside_noise(batch.action.shape, 1)
        y = agent.value_target(batch, noise)
    first, second = agent.losses(batch, y, noise), agent.losses(batch, y, noise)
    for name, a, b in zip(first._fields, first, second, strict=True):
        if a is None:
            assert b is None, name
        else:
            assert torch.equal(a, b), f"{name} differs between two calls"
    assert_identical(snapshot(agent), before)
