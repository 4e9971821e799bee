"""SAC: hand-computed losses (Pop-Art order of operations), gradient routing, targets."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from rtrl.agents import SAC, SACConfig
from rtrl.buffers.batch import Batch
from tests.agents import numpy_reference as ref
from tests.agents.agent_testlib import (
    ACTION_DIM,
    HIDDEN,
    OBS_DIM,
    action_space,
    grad_norm,
    obs_space,
    perturb_,
    set_popart,
)


def make_sac(**overrides: object) -> SAC:
    config = SACConfig(hidden_sizes=HIDDEN, **overrides)  # type: ignore[arg-type]
    return SAC(config, obs_space(), action_space(), seed=1)


def _noise(agent: SAC, count: int, size: int) -> list[np.ndarray]:
    """The next ``count`` ``(size, A)`` normal draws of the agent's generator."""
    g = torch.Generator()
    g.set_state(agent.generator.get_state())
    return [torch.randn((size, ACTION_DIM), generator=g).double().numpy() for _ in range(count)]


@pytest.mark.parametrize("pop_art", [True, False])
def test_update_matches_hand_computed_losses(pop_art: bool, batch: Batch) -> None:
    agent = make_sac(pop_art=pop_art)
    perturb_(agent.critic_target)  # the target critic must differ from the online one
    mu, sigma, mu_bar, sigma_bar = (3.0, 2.0, -1.0, 4.0) if pop_art else (0.0, 1.0, 0.0, 1.0)
    if pop_art:  # rescaling is on (updates >= 8); target statistics differ from online ones
        set_popart(agent.popart, mu, sigma, updates=10)
        set_popart(agent.popart_target, mu_bar, sigma_bar, updates=10)
    s, a, r = ref.np64(batch.obs), ref.np64(batch.action), ref.np64(batch.reward)
    s2, done = ref.np64(batch.next_obs), ref.np64(batch.terminated)
    eps_next, eps = _noise(agent, 2, len(r))  # a' is drawn first, then ã
    critic, target = ref.ensemble_weights(agent.critic), ref.ensemble_weights(agent.critic_target)

    def actor(x: np.ndarray, noise: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        h = ref.sequential(agent.actor.trunk, x)
        return ref.squashed_sample(*ref.gaussian_head(agent.actor.head.linear, h), noise)

    def q(layers: list, x: np.ndarray, act: np.ndarray) -> np.ndarray:
        xa = np.concatenate([x, act], -1)
        return np.stack([ref.ensemble(layers, xa, False, e)[:, 0] for e in range(2)])

    # (1) target with the target critic and the *target* statistics
    a2, logp2 = actor(s2, eps_next)
    y = 5.0 * r + 0.99 * (1 - done) * (sigma_bar * q(target, s2, a2).min(0) + mu_bar - logp2)
    # (2) statistics update; (3) normalised target; (4) loss with the rescaled output layer
    if pop_art:
        mu2, _, sigma2 = ref.popart_step(mu, mu**2 + sigma**2, 10, y)
        rescaled = ref.rescaled(critic, (mu, sigma), (mu2, sigma2))
    else:
        mu2, sigma2, rescaled = 0.0, 1.0, critic
    y_norm = (y - mu2) / sigma2
    loss_critic = sum(((q(rescaled, s, a)[e] - y_norm) ** 2).mean() for e in range(2))
    # (5) actor loss: un-normalised online Q, then (L - μ')/σ'
    a_new, logp = actor(s, eps)
    q_pi = (sigma2 * q(rescaled, s, a_new) + mu2).min(0)
    loss_actor = ((logp - q_pi).mean() - mu2) / sigma2

    metrics = agent.update(batch)
    assert metrics["train/loss_critic"].item() == pytest.approx(loss_critic, rel=1e-4)
    assert metrics["train/loss_actor"].item() == pytest.approx(loss_actor, rel=1e-4, abs=1e-5)
    assert metrics["train/entropy"].item() == pytest.approx(-logp.mean(), rel=1e-4)
    if pop_art:
        assert metrics["train/popart_mu"].item() == pytest.approx(mu2, rel=1e-5)
        assert metrics["train/popart_sigma"].item() == pytest.approx(sigma2, rel=1e-5)
        # target statistics follow by Polyak τ
        assert agent.popart_target.mean.item() == pytest.approx(0.995 * mu_bar + 0.005 * mu2)
    else:
        assert "train/popart_sigma" not in metrics


def test_targets_follow_by_polyak_and_never_get_gradients(batch: Batch) -> None:
    agent = make_sac()
    perturb_(agent.critic_target)
    before = [p.clone() for p in agent.critic_target.parameters()]
    agent.update(batch)
    for old, new, online in zip(
        before, agent.critic_target.parameters(), agent.critic.parameters(), strict=True
    ):
        torch.testing.assert_close(new, 0.995 * old + 0.005 * online)
        assert new.grad is None
        assert not new.requires_grad


def _groups(agent: SAC) -> dict[str, list[torch.Tensor]]:
    groups = {
        "actor": list(agent.actor.parameters()),
        "critic": list(agent.critic.parameters()),
        "critic_target": list(agent.critic_target.parameters()),
    }
    if agent.temperature is not None:
        groups["alpha"] = [agent.temperature.log_alpha]
    return groups


@pytest.mark.parametrize(
    ("term", "reaches"),
    [("critic", {"critic"}), ("actor", {"actor"}), ("alpha", {"alpha"})],
)
def test_each_loss_reaches_only_its_parameters(term: str, reaches: set[str], batch: Batch) -> None:
    agent = make_sac(auto_entropy=True)
    loss = agent.losses(batch)
    getattr(loss, term).backward()
    for name, params in _groups(agent).items():
        got = sum(grad_norm(p.grad) for p in params)
        if name in reaches:
            assert all(grad_norm(p.grad) > 0 for p in params), f"{term} misses part of {name}"
        else:
            assert got == 0.0, f"{term} loss leaked into {name}"


def test_auto_entropy_moves_the_coefficient(batch: Batch) -> None:
    agent = make_sac(auto_entropy=True, target_entropy=50.0)  # far above: alpha must grow
    metrics = {}
    for _ in range(5):
        metrics = agent.update(batch)
    assert metrics["train/entropy_scale"].item() > 1.0
    assert set(metrics) <= set(SAC.metric_keys)
    with pytest.raises(ValueError, match="entropy_scale > 0"):
        SACConfig(auto_entropy=True, entropy_scale=0.0)


def test_metrics_are_detached_scalars(batch: Batch) -> None:
    agent = make_sac()
    metrics = agent.update(batch)
    assert set(metrics) <= set(SAC.metric_keys)
    for value in metrics.values():
        assert isinstance(value, torch.Tensor)
        assert value.dim() == 0
        assert not value.requires_grad


def test_sac_accepts_turn_based_obs_without_layout() -> None:
    agent = SAC(SACConfig(hidden_sizes=HIDDEN), obs_space(OBS_DIM - ACTION_DIM), action_space())
    assert agent.layout is None
    assert agent.act(np.zeros(OBS_DIM - ACTION_DIM, np.float32)).shape == (ACTION_DIM,)
