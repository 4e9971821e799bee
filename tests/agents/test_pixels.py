"""SAC and RTAC on image observations: the paper's conv networks (rtrl.agents.pixel_networks)."""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np
import pytest
import torch

from rtrl.agents import RTAC, SAC, RTACConfig, SACConfig
from rtrl.agents.pixel_networks import PixelTwinQ, pixel_input
from rtrl.agents.rtac_networks import MergedActorCritic, SeparateActorCritic
from rtrl.buffers.batch import Batch
from rtrl.nn.conv import EnsembleEncoder
from rtrl.wrappers import ObservationLayout

H, W, A, B = 52, 56, 2, 5


def obs_space(action: bool = True) -> gym.spaces.Dict:
    parts: list[tuple[str, gym.spaces.Space]] = [
        ("image", gym.spaces.Box(0, 255, (H, W), np.uint8)),
        ("velocity", gym.spaces.Box(-np.inf, np.inf, (1,), np.float32)),
    ]
    if action:
        parts.append(("action", gym.spaces.Box(-1.0, 1.0, (A,), np.float32)))
    return gym.spaces.Dict(parts)


ACTION_SPACE = gym.spaces.Box(-1.0, 1.0, (A,), np.float32)
# RealTimeMDP's dict-form layout of {"image", "velocity", "action"}: state first.
LAYOUT = ObservationLayout.from_dims("dict", H * W + 1, A, 1)


def random_obs(generator: torch.Generator) -> dict[str, torch.Tensor]:
    return {
        "image": torch.randint(0, 256, (B, H, W), generator=generator, dtype=torch.uint8),
        "velocity": torch.randn(B, 1, generator=generator),
        "action": torch.rand(B, A, generator=generator) * 2 - 1,
    }


def pixel_batch(seed: int = 0, chosen: list[float] | None = None) -> Batch:
    g = torch.Generator().manual_seed(seed)
    extras = {} if chosen is None else {"chosen": torch.tensor(chosen)}
    return Batch(
        obs=random_obs(g),
        action=torch.rand(B, A, generator=g) * 2 - 1,
        reward=torch.randn(B, generator=g),
        next_obs=random_obs(g),
        terminated=torch.tensor([0.0, 0.0, 1.0, 0.0, 0.0]),  # a chosen row (late ones: 1, 3)
        truncated=torch.zeros(B),
        extras=extras,
    )


def make_rtac(separate: bool = False, **overrides: Any) -> RTAC:
    config = RTACConfig(**{"hidden_sizes": (16,), "separate": separate, "beta": 0.3, **overrides})
    return RTAC(config, obs_space(), ACTION_SPACE, LAYOUT, seed=3)


def make_sac(entropy_scale: float = 0.3) -> SAC:
    config = SACConfig(hidden_sizes=(16,), entropy_scale=entropy_scale)
    return SAC(config, obs_space(), ACTION_SPACE, seed=3)


def rtac_losses(agent: RTAC, batch: Batch):  # type: ignore[no-untyped-def]
    noise = torch.randn(batch.action.shape, generator=torch.Generator().manual_seed(9))
    y = agent.value_target(batch, noise)
    return agent.losses(batch, y, noise)


def grad_mass(parameters: list[torch.nn.Parameter], member: int | None = None) -> float:
    total = 0.0
    for p in parameters:
        if p.grad is not None:
            grad = p.grad if member is None else p.grad[member]
            total += float(grad.abs().sum())
    return total


def test_pixel_input_reads_the_image_and_vector_parts() -> None:
    pixels = pixel_input(obs_space(), "RTAC")
    assert pixels.image_key == "image"
    assert pixels.image_shape == (H, W)
    assert pixels.vector_keys == ("velocity", "action")
    assert pixels.vector_dims == (1, A)
    bad = gym.spaces.Dict({"image": obs_space()["image"], "count": gym.spaces.Discrete(3)})
    with pytest.raises(ValueError, match="'count'"):
        pixel_input(bad, "SAC")
    two = gym.spaces.Dict({"a": obs_space()["image"], "b": obs_space()["image"]})
    with pytest.raises(ValueError, match="2 images"):
        pixel_input(two, "SAC")


@pytest.mark.parametrize("term", ["policy", "value"])
def test_merged_conv_rtac_gradient_routing(term: str) -> None:
    """The policy loss reaches only network 1's trunk and policy head; the value loss both
    trunks and both value heads, never a policy head (paper §4, merged networks)."""
    agent = make_rtac()
    model = agent.model
    assert isinstance(model, MergedActorCritic)
    assert isinstance(model.trunk, EnsembleEncoder)
    getattr(rtac_losses(agent, pixel_batch()), term).backward()
    trunk = [list(member.parameters()) for member in model.trunk.members]
    value = [model.value_head.weight, model.value_head.bias]
    policy = [list(head.parameters()) for head in model.policy_heads]
    if term == "policy":
        assert grad_mass(trunk[0]) > 0
        assert grad_mass(policy[0]) > 0
        assert grad_mass(trunk[1]) == 0.0
        assert grad_mass(value) == 0.0
    else:
        assert grad_mass(trunk[0]) > 0
        assert grad_mass(trunk[1]) > 0
        assert grad_mass(value, 0) > 0
        assert grad_mass(value, 1) > 0
        assert grad_mass(policy[0]) == 0.0
    assert grad_mass(policy[1]) == 0.0  # network 2's policy head is never used
    # every conv layer of network 1 gets the policy gradient, not only the FC part
    convs = list(model.trunk.members[0].convs.parameters())
    assert all(grad_mass([p]) > 0 for p in convs)
    assert all(p.grad is None for p in agent.model_target.parameters())


@pytest.mark.parametrize("term", ["policy", "value"])
def test_separate_conv_rtac_gradient_routing(term: str) -> None:
    agent = make_rtac(separate=True)
    model = agent.model
    assert isinstance(model, SeparateActorCritic)
    getattr(rtac_losses(agent, pixel_batch()), term).backward()
    actor, critic = list(model.actor.parameters()), list(model.critic.parameters())
    if term == "policy":
        assert grad_mass(actor) > 0
        assert grad_mass(critic) == 0.0
    else:
        assert grad_mass(actor) == 0.0
        assert grad_mass(critic) > 0


def test_sac_conv_losses_reach_only_their_networks() -> None:
    agent = make_sac()
    batch = pixel_batch()
    noise_next, noise = (
        torch.randn(B, A, generator=torch.Generator().manual_seed(s)) for s in (1, 2)
    )
    y = agent.q_target(batch, noise_next)
    loss = agent.losses(batch, y, noise)
    loss.critic.backward(retain_graph=True)
    assert grad_mass(list(agent.actor.parameters())) == 0.0
    assert grad_mass(list(agent.critic.parameters())) > 0
    # the shared conv pass keeps its graph for the critic term: every conv layer trains
    for member in agent.critic.encoders.members:
        assert all(grad_mass([p]) > 0 for p in member.convs.parameters())
    agent.optimizer.zero_grad(set_to_none=True)
    loss.actor.backward()
    assert grad_mass(list(agent.actor.parameters())) > 0
    assert grad_mass(list(agent.critic.parameters())) == 0.0


def test_rtac_next_state_replaces_the_dict_action() -> None:
    agent = make_rtac()
    batch = pixel_batch()
    action = torch.full((B, A), 0.25)
    next_x = agent.next_state(batch.next_obs, action)
    assert isinstance(next_x, dict)
    assert isinstance(batch.next_obs, dict)
    assert torch.equal(next_x["action"], action)
    assert next_x["image"] is batch.next_obs["image"]
    assert torch.equal(batch.next_obs["action"], pixel_batch().next_obs["action"])  # unchanged


def test_rtac_value_target_on_late_rows_uses_the_stored_action() -> None:
    """A late row bootstraps from the stored x_{t+1} and has no entropy term."""
    agent = make_rtac(pop_art=False)
    batch = pixel_batch(chosen=[1.0, 0.0, 1.0, 0.0, 1.0])
    noise = torch.randn(B, A, generator=torch.Generator().manual_seed(9))
    y = agent.value_target(batch, noise)
    cfg = agent.config
    with torch.no_grad():
        action, log_prob = agent.model.act_policy(batch.obs).reparameterize(noise)
        chosen_x = agent.next_state(batch.next_obs, action)
        v_chosen = agent.model_target.value_at(chosen_x).amin(0)
        v_stored = agent.model_target.value_at(batch.next_obs).amin(0)
    bootstrap = cfg.gamma * (1.0 - batch.terminated)
    base = cfg.reward_scale * batch.reward
    expected_chosen = base + bootstrap * v_chosen - cfg.entropy_scale * log_prob
    expected_late = base + bootstrap * v_stored
    late = torch.tensor([False, True, False, True, False])
    torch.testing.assert_close(y[~late], expected_chosen[~late])
    torch.testing.assert_close(y[late], expected_late[late])


def test_pop_art_preserves_the_conv_critics_outputs() -> None:
    agent = make_sac()
    assert isinstance(agent.critic, PixelTwinQ)
    batch = pixel_batch()
    layers = [agent.critic.output_layer]
    for _ in range(agent.popart.start_rescale):  # rescaling starts after these
        agent.popart.update_(torch.randn(64), layers)
    with torch.no_grad():
        before = agent.popart.unnormalize(
            agent.critic.q(agent.critic.encode(batch.obs), batch.action)
        )
        for scale in (30.0, -50.0, 80.0):  # targets far from the initial statistics
            agent.popart.update_(torch.randn(64) * 10 + scale, layers)
        after = agent.popart.unnormalize(
            agent.critic.q(agent.critic.encode(batch.obs), batch.action)
        )
    torch.testing.assert_close(after, before, rtol=1e-4, atol=1e-4)


@pytest.mark.parametrize("agent_name", ["sac", "rtac", "rtac-separate"])
def test_conv_agents_act_through_torch_and_refuse_numpy_export(agent_name: str) -> None:
    agent = make_sac() if agent_name == "sac" else make_rtac(separate=agent_name.endswith("e"))
    rng = np.random.default_rng(0)
    obs = {
        "image": rng.integers(0, 256, (H, W), dtype=np.uint8),
        "velocity": np.array([3.0], np.float32),
        "action": np.zeros(A, np.float32),
    }
    deterministic = agent.act(obs, deterministic=True)
    assert deterministic.shape == (A,)
    assert deterministic.dtype == np.float32
    np.testing.assert_array_equal(agent.act(obs, deterministic=True), deterministic)
    sampled = [agent.act(obs) for _ in range(3)]
    assert np.all(np.abs(sampled) <= 1.0)
    assert not np.array_equal(sampled[0], sampled[1])
    with pytest.raises(ValueError, match="keys"):
        agent.act({"image": obs["image"]})
    with pytest.raises(ValueError, match="shape"):
        agent.act({**obs, "image": obs["image"][:-1]})
    with pytest.raises(ValueError, match="dtype float32"):  # would truncate to zeros
        agent.act({**obs, "image": obs["image"].astype(np.float32) / 255})
    with pytest.raises(ValueError, match="NumpyPolicy cannot express"):
        agent.numpy_policy()


def test_conv_agent_state_dict_round_trip() -> None:
    agent, other = make_rtac(), make_rtac()
    batch = pixel_batch()
    agent.update(batch)
    other.load_state_dict(agent.state_dict())
    for (name, p), q in zip(agent.model.named_parameters(), other.model.parameters(), strict=True):
        assert torch.equal(p, q), name
    torch.testing.assert_close(other.update(pixel_batch(1)), agent.update(pixel_batch(1)))


def test_rtac_on_images_needs_the_pending_action() -> None:
    with pytest.raises(ValueError, match="observation='dict'"):
        RTAC(RTACConfig(hidden_sizes=(16,)), obs_space(action=False), ACTION_SPACE, LAYOUT)
    wide = gym.spaces.Dict(
        {**obs_space(action=False).spaces, "action": gym.spaces.Box(-1, 1, (A + 1,), np.float32)}
    )
    with pytest.raises(ValueError, match="width 2"):  # a pending action of another width
        RTAC(RTACConfig(hidden_sizes=(16,)), wide, ACTION_SPACE, LAYOUT)
    with pytest.raises(ValueError, match="needs the real-time observation"):
        RTAC(RTACConfig(hidden_sizes=(16,)), obs_space(), ACTION_SPACE, None)


def test_conv_critics_share_one_conv_pass_per_observation(monkeypatch: pytest.MonkeyPatch) -> None:
    """SAC's critic and actor terms read the critics on the same observations: the convs run
    once for both (and the frozen term still moves no critic parameter)."""
    agent = make_sac()
    critic = agent.critic
    batch = pixel_batch()
    assert isinstance(batch.obs, dict)
    code = critic.encode(batch.obs)
    torch.testing.assert_close(
        critic.q(code, batch.action), critic(batch.obs, batch.action)[..., 0]
    )
    action = batch.action.clone().requires_grad_(True)
    frozen = critic.q(code, action, frozen=True)
    torch.testing.assert_close(frozen, critic.q(code, batch.action))
    frozen.sum().backward()
    assert action.grad is not None
    assert float(action.grad.abs().sum()) > 0
    assert all(p.grad is None for p in critic.parameters())

    from rtrl.nn.conv import PixelEncoder

    passes = 0
    original = PixelEncoder.conv_features

    def counted(self: PixelEncoder, obs: dict[str, torch.Tensor]) -> torch.Tensor:
        nonlocal passes
        passes += 1
        return original(self, obs)

    monkeypatch.setattr(PixelEncoder, "conv_features", counted)
    noise = torch.randn(B, A, generator=torch.Generator().manual_seed(1))
    y = agent.q_target(batch, noise)
    assert passes == 3  # the actor and both target critics on s'
    agent.losses(batch, y, noise)
    assert passes == 6  # both critics once, the actor once, all on s


@pytest.mark.parametrize("agent_name", ["rtac", "rtac-separate", "sac"])
def test_policy_gradient_reaches_the_policy_through_the_action(agent_name: str) -> None:
    """Without the entropy term, the policy's only gradient is the one through ã into the
    frozen value of (s_{t+1}, ã) (RTAC) or Q(s, ã) (SAC): it must arrive."""
    batch = pixel_batch()
    if agent_name == "sac":
        agent = make_sac(entropy_scale=0.0)
        noise = torch.randn(B, A, generator=torch.Generator().manual_seed(2))
        agent.losses(batch, agent.q_target(batch, noise), noise).actor.backward()
        policy = list(agent.actor.parameters())
        values = list(agent.critic.parameters())
    else:
        rtac = make_rtac(separate=agent_name.endswith("separate"), entropy_scale=0.0)
        rtac_losses(rtac, batch).policy.backward()
        model = rtac.model
        if isinstance(model, SeparateActorCritic):
            policy, values = list(model.actor.parameters()), list(model.critic.parameters())
        else:
            assert isinstance(model, MergedActorCritic)
            assert isinstance(model.trunk, EnsembleEncoder)
            policy = [*model.trunk.members[0].parameters(), *model.policy_heads[0].parameters()]
            values = [model.value_head.weight, model.value_head.bias]
    assert grad_mass(policy) > 0
    assert grad_mass(values) == 0.0


@pytest.mark.gpu
@pytest.mark.skipif(not torch.cuda.is_available(), reason="needs a CUDA device")
@pytest.mark.parametrize("agent_name", ["sac", "rtac"])
def test_conv_agents_update_and_act_on_cuda(agent_name: str) -> None:
    def build(device: str) -> SAC | RTAC:
        if agent_name == "sac":
            return SAC(SACConfig(hidden_sizes=(16,)), obs_space(), ACTION_SPACE, device=device)
        return RTAC(
            RTACConfig(hidden_sizes=(16,)), obs_space(), ACTION_SPACE, LAYOUT, device=device
        )

    agent = build("cuda")
    for seed in range(3):
        batch = pixel_batch(seed).map(lambda t: t.to("cuda"))
        assert batch.obs["image"].dtype == torch.uint8  # type: ignore[index]
        metrics = agent.update(batch)
    assert all(torch.isfinite(v) for v in metrics.values())
    obs = {
        "image": np.full((H, W), 128, np.uint8),
        "velocity": np.array([2.0], np.float32),
        "action": np.zeros(A, np.float32),
    }
    cpu = build("cpu")
    with pytest.warns(UserWarning, match="random stream"):
        cpu.load_state_dict(agent.state_dict())
    np.testing.assert_allclose(cpu.act(obs, True), agent.act(obs, True), atol=1e-4)
