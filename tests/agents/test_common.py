"""Behaviour both agents share: configs, spaces, acting, seeding, checkpoints, bad input."""

from __future__ import annotations

import copy
import dataclasses
import io
from collections.abc import Callable
from typing import Any

import gymnasium as gym
import numpy as np
import pytest
import torch

from rtrl.agents import RTAC, SAC, Agent, RTACConfig, SACConfig
from rtrl.agents.common import OffPolicyAgent
from rtrl.buffers.batch import Batch
from rtrl.wrappers.layout import ObservationLayout
from tests.agents.agent_testlib import (
    ACTION_DIM,
    HIDDEN,
    OBS_DIM,
    SWITCHES,
    action_space,
    make_batch,
    obs_space,
    rtac_config,
    rtmdp_layout,
    sac_config,
)

Factory = Callable[..., OffPolicyAgent]


def sac(seed: int = 0, hidden: tuple[int, ...] = HIDDEN, **kw: Any) -> OffPolicyAgent:
    return SAC(
        SACConfig(hidden_sizes=hidden, **kw), obs_space(), action_space(), rtmdp_layout(), seed=seed
    )


def rtac(seed: int = 0, hidden: tuple[int, ...] = HIDDEN, **kw: Any) -> OffPolicyAgent:
    return RTAC(
        RTACConfig(hidden_sizes=hidden, **kw),
        obs_space(),
        action_space(),
        rtmdp_layout(),
        seed=seed,
    )


def rtac_separate(seed: int = 0, hidden: tuple[int, ...] = HIDDEN, **kw: Any) -> OffPolicyAgent:
    return rtac(seed, hidden, separate=True, **kw)


FACTORIES = pytest.mark.parametrize(
    "make", [sac, rtac, rtac_separate], ids=["sac", "rtac", "rtac-sep"]
)


def _roundtrip(state: dict[str, Any]) -> dict[str, Any]:
    buffer = io.BytesIO()
    torch.save(state, buffer)
    buffer.seek(0)
    return torch.load(buffer, weights_only=True)


@pytest.mark.parametrize("config_class", [SACConfig, RTACConfig])
def test_config_defaults_are_the_papers(config_class: type) -> None:
    config = config_class()
    assert (config.batch_size, config.hidden_sizes, config.lr) == (256, (256, 256), 3e-4)
    assert (config.gamma, config.tau, config.reward_scale, config.entropy_scale) == (
        0.99,
        0.005,
        5.0,
        1.0,
    )
    assert config.pop_art
    assert config.pop_art_beta == 3e-4
    with pytest.raises(dataclasses.FrozenInstanceError):
        config.lr = 1.0
    with pytest.raises(ValueError, match=r"gamma must be in \[0, 1\], got 1\.5; tau must be in"):
        config_class(gamma=1.5, tau=0.0)
    assert config_class(hidden_sizes=[8, 8]).hidden_sizes == (8, 8)


def test_reference_configs_move_every_hyperparameter() -> None:
    """The hand-computed tests' configs leave no hyperparameter at its default."""
    for config in (sac_config(), rtac_config()):
        default = type(config)()
        fields = [f.name for f in dataclasses.fields(config) if f.name not in SWITCHES]
        assert [f for f in fields if getattr(config, f) == getattr(default, f)] == []


def test_rtac_config_fields() -> None:
    assert RTACConfig().beta == 0.2
    assert not RTACConfig().separate
    with pytest.raises(ValueError, match="beta"):
        RTACConfig(beta=1.5)


@FACTORIES
def test_is_an_agent_and_acts_in_bounds(make: Factory) -> None:
    agent = make()
    assert isinstance(agent, Agent)
    obs = np.random.default_rng(0).normal(size=OBS_DIM).astype(np.float32)
    a = agent.act(obs)
    assert a.dtype == np.float32
    assert a.shape == (ACTION_DIM,)
    assert np.all(np.abs(a) <= 1.0)
    assert not np.array_equal(a, agent.act(obs))  # stochastic draws advance the generator
    np.testing.assert_array_equal(agent.act(obs, deterministic=True), agent.act(obs, True))
    with pytest.raises(ValueError, match=r"shape \(5,\), got \(4,\)"):
        agent.act(np.zeros(4, np.float32))


@FACTORIES
def test_same_seed_same_updates_and_actions(make: Factory) -> None:
    runs = []
    for _ in range(2):
        agent = make(seed=7)
        metrics = [agent.update(make_batch(seed=i)) for i in range(3)]
        runs.append((agent, metrics, agent.act(np.ones(OBS_DIM, np.float32))))
    (_a1, m1, x1), (_a2, m2, x2) = runs
    for d1, d2 in zip(m1, m2, strict=True):
        assert {k: v.item() for k, v in d1.items()} == {k: v.item() for k, v in d2.items()}
    np.testing.assert_array_equal(x1, x2)
    other = make(seed=8)
    assert not np.array_equal(x1, other.act(np.ones(OBS_DIM, np.float32)))


@FACTORIES
def test_construction_leaves_global_rng_alone(make: Factory) -> None:
    torch.manual_seed(0)
    expected = torch.rand(3)
    torch.manual_seed(0)
    make()
    assert torch.equal(torch.rand(3), expected)


@FACTORIES
def test_state_dict_round_trip_reproduces_everything(make: Factory) -> None:
    agent = make(seed=1)
    for i in range(3):
        agent.update(make_batch(seed=i))
    state = _roundtrip(agent.state_dict())
    restored = make(seed=99)
    restored.load_state_dict(state)
    obs = np.linspace(-1, 1, OBS_DIM, dtype=np.float32)
    np.testing.assert_array_equal(restored.act(obs, True), agent.act(obs, True))
    np.testing.assert_array_equal(restored.act(obs), agent.act(obs))  # same generator state
    m1, m2 = agent.update(make_batch(seed=5)), restored.update(make_batch(seed=5))
    assert {k: v.item() for k, v in m1.items()} == {k: v.item() for k, v in m2.items()}
    assert state["config"]["hidden_sizes"] == list(HIDDEN)
    assert state["layout"] == rtmdp_layout().to_dict()


def _hyperparameters(agent: OffPolicyAgent) -> list[dict[str, Any]]:
    return [{k: v for k, v in g.items() if k != "params"} for g in agent.optimizer.param_groups]


def _parameters(agent: OffPolicyAgent) -> dict[str, Any]:
    return {k: m.state_dict() for k, m in agent._state_modules().items()}


@FACTORIES
def test_load_keeps_this_agents_learning_rate(make: Factory) -> None:
    """A resume with a changed ``lr`` (``--force --lr``) trains with the new one."""
    trained = make(seed=1, lr=3e-4)
    for i in range(3):
        trained.update(make_batch(seed=i))
    state = _roundtrip(trained.state_dict())
    resumed = make(seed=2, lr=1e-3)
    resumed.load_state_dict(state)
    assert [g["lr"] for g in resumed.optimizer.param_groups] == [1e-3]
    assert _hyperparameters(resumed) == _hyperparameters(make(lr=1e-3))
    # The same checkpoint with lr 1e-3 written into it: Adam at 1e-3 from the same state.
    relabelled = copy.deepcopy(state)
    for group in relabelled["optimizer"]["param_groups"]:
        group["lr"] = 1e-3
    reference, at_old_lr = make(seed=3, lr=1e-3), make(seed=3, lr=3e-4)
    reference.load_state_dict(relabelled)
    at_old_lr.load_state_dict(state)
    batch = make_batch(seed=9)
    for agent in (resumed, reference, at_old_lr):
        agent.update(batch)
    torch.testing.assert_close(_parameters(resumed), _parameters(reference), rtol=0, atol=0)
    with pytest.raises(AssertionError):  # the learning rate matters for this step
        torch.testing.assert_close(_parameters(resumed), _parameters(at_old_lr))


def test_load_keeps_this_agents_adam_settings() -> None:
    """Adam's constants and fused/foreach choice are this agent's, not the checkpoint's."""
    trained = sac(seed=1)
    trained.update(make_batch())
    state = copy.deepcopy(trained.state_dict())
    for group in state["optimizer"]["param_groups"]:  # as another version or device saved it
        group.update(betas=(0.5, 0.6), eps=0.1, fused=None, foreach=True)
    resumed = sac(seed=2)
    resumed.load_state_dict(state)
    assert _hyperparameters(resumed) == _hyperparameters(sac())
    resumed.update(make_batch(seed=1))  # the fused step accepts the loaded step counts


@FACTORIES
def test_load_rejects_other_shapes(make: Factory) -> None:
    state = _roundtrip(make(hidden=(4, 5)).state_dict())
    with pytest.raises(ValueError, match=r"checkpoint shape .*4.*agent shape .*6"):
        make().load_state_dict(state)


@FACTORIES
def test_load_rejects_other_layout(make: Factory) -> None:
    agent = make()
    state = agent.state_dict()
    moved = ObservationLayout("flat", slice(2, 5), slice(0, 2), 2, 1, 5).to_dict()
    with pytest.raises(ValueError, match="observation layout mismatch"):
        agent.load_state_dict({**state, "layout": moved})


def test_load_rejects_other_agent_or_structure() -> None:
    with pytest.raises(ValueError, match=r"not an rtrl agent checkpoint.*'modules'"):
        sac().load_state_dict({k: v for k, v in sac().state_dict().items() if k != "modules"})
    with pytest.raises(ValueError, match="checkpoint format 99"):
        sac().load_state_dict({**sac().state_dict(), "format_version": 99})
    with pytest.raises(ValueError, match="agent 'RTAC', not 'SAC'"):
        sac().load_state_dict(rtac().state_dict())
    with pytest.raises(ValueError, match="pop_art"):
        sac().load_state_dict(sac(pop_art=False).state_dict())
    with pytest.raises(ValueError, match="keys differ"):
        rtac().load_state_dict(rtac_separate().state_dict())


@pytest.mark.parametrize("agent_class", [SAC, RTAC])
def test_non_box_action_space_is_refused(agent_class: type) -> None:
    config = SACConfig() if agent_class is SAC else RTACConfig()
    with pytest.raises(ValueError, match=r"Box action space, got Discrete\(3\)"):
        agent_class(config, obs_space(), gym.spaces.Discrete(3), rtmdp_layout())
    with pytest.raises(ValueError, match=r"RescaleAction"):
        agent_class(config, obs_space(), gym.spaces.Box(-2.0, 2.0, (2,)), rtmdp_layout())
    dict_obs = gym.spaces.Dict({"observation": obs_space(3), "action": action_space()})
    with pytest.raises(ValueError, match="flat 1-D Box observation space"):
        agent_class(config, dict_obs, action_space(), rtmdp_layout())


def test_dict_batches_are_refused(batch: Batch) -> None:
    bad = batch._replace(obs={"observation": batch.obs})
    with pytest.raises(TypeError, match="flat observations"):
        sac().update(bad)


class _LayoutEnv(gym.Env[np.ndarray, np.ndarray]):
    """Spaces of the tiny RTMDP and, optionally, its layout attribute."""

    def __init__(self, layout: ObservationLayout | None) -> None:
        self.observation_space, self.action_space = obs_space(), action_space()
        if layout is not None:
            self.observation_layout = layout


@pytest.mark.parametrize("agent_class", [SAC, RTAC])
def test_from_env_reads_the_layout(agent_class: type) -> None:
    config = (
        SACConfig(hidden_sizes=HIDDEN) if agent_class is SAC else RTACConfig(hidden_sizes=HIDDEN)
    )
    env = gym.wrappers.PassiveEnvChecker(_LayoutEnv(rtmdp_layout()))
    assert agent_class.from_env(config, env).layout == rtmdp_layout()
    plain = _LayoutEnv(None)
    if agent_class is SAC:
        assert SAC.from_env(config, plain).layout is None
    else:
        with pytest.raises(ValueError, match=r"rtrl\.wrappers\.RealTimeMDP\(env\)"):
            RTAC.from_env(config, plain)


def test_checkpoint_from_another_device_type_warns_and_keeps_generator() -> None:
    agent = sac()
    state = agent.state_dict()
    state["generator"] = {"device": "cuda", "state": torch.zeros(16, dtype=torch.uint8)}
    before = agent.generator.get_state()
    with pytest.warns(UserWarning, match="sampled on cuda"):
        agent.load_state_dict(state)
    assert torch.equal(agent.generator.get_state(), before)
