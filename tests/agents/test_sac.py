"""SAC: hand-computed losses (Pop-Art order of operations), gradient routing, targets.

The hand-computed tests read every hyperparameter from the agent's config, which moves all
of them away from their defaults (``agent_testlib.REFERENCE``).
"""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from rtrl.agents import SAC
from rtrl.agents.sac import SACLoss
from rtrl.buffers.batch import Batch
from tests.agents import numpy_reference as ref
from tests.agents.agent_testlib import (
    ACTION_DIM,
    OBS_DIM,
    action_space,
    grad_norm,
    obs_space,
    outside_noise,
    perturb_,
    sac_config,
    set_popart,
)


def make_sac(**overrides: object) -> SAC:
    return SAC(sac_config(**overrides), obs_space(), action_space(), seed=1)


def _noise(agent: SAC, count: int, size: int) -> list[np.ndarray]:
    """The next ``count`` ``(size, A)`` normal draws of the agent's generator."""
    g = torch.Generator()
    g.set_state(agent.generator.get_state())
    return [torch.randn((size, ACTION_DIM), generator=g).double().numpy() for _ in range(count)]


def losses(agent: SAC, batch: Batch) -> SACLoss:
    """The loss terms on ``batch`` with noise that leaves the agent's generator alone."""
    noise_next, noise = outside_noise(batch.action.shape, 2)
    return agent.losses(batch, agent.q_target(batch, noise_next), noise)


@pytest.mark.parametrize(
    ("pop_art", "auto_entropy", "updates"),
    [(True, False, 30), (True, False, ref.START_RESCALE - 1), (False, False, 0), (True, True, 30)],
    ids=["popart-rescaling", "popart-warm-up", "no-popart", "auto-entropy"],
)
def test_update_matches_hand_computed_losses(
    pop_art: bool, auto_entropy: bool, updates: int, batch: Batch
) -> None:
    agent = make_sac(pop_art=pop_art, auto_entropy=auto_entropy)
    cfg = agent.config
    perturb_(agent.critic_target)  # the target critic must differ from the online one
    mu, sigma, mu_bar, sigma_bar = (3.0, 2.0, -1.0, 4.0) if pop_art else (0.0, 1.0, 0.0, 1.0)
    if pop_art:  # target statistics differ from online ones
        set_popart(agent.popart, mu, sigma, updates)
        set_popart(agent.popart_target, mu_bar, sigma_bar, updates)
    s, a, r = ref.np64(batch.obs), ref.np64(batch.action), ref.np64(batch.reward)
    s2, done = ref.np64(batch.next_obs), ref.np64(batch.terminated)
    assert 0 < done.sum() < len(done)  # the (1 − terminated) mask matters
    eps_next, eps = _noise(agent, 2, len(r))  # a' is drawn first, then ã
    critic, target = ref.ensemble_weights(agent.critic), ref.ensemble_weights(agent.critic_target)
    alpha = cfg.entropy_scale  # also the learned coefficient's initial value

    def actor(x: np.ndarray, noise: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        h = ref.sequential(agent.actor.trunk, x)
        return ref.squashed_sample(*ref.gaussian_head(agent.actor.head.linear, h), noise)

    def q(layers: list, x: np.ndarray, act: np.ndarray) -> np.ndarray:
        xa = np.concatenate([x, act], -1)
        return np.stack([ref.ensemble(layers, xa, False, e)[:, 0] for e in range(2)])

    # (1) target with the target critic and the *target* statistics
    a2, logp2 = actor(s2, eps_next)
    q_bar = sigma_bar * q(target, s2, a2).min(0) + mu_bar
    y = cfg.reward_scale * r + cfg.gamma * (1 - done) * (q_bar - alpha * logp2)
    # (2) statistics update and, after the warm-up, the rescaled output layer
    mu2, nu2, sigma2 = mu, mu**2 + sigma**2, sigma  # without Pop-Art: the identity
    if pop_art:
        mu2, nu2, sigma2 = ref.popart_step(mu, mu**2 + sigma**2, updates, y, cfg.pop_art_beta)
    rescaling = pop_art and updates >= ref.START_RESCALE
    rescaled = ref.rescaled(critic, (mu, sigma), (mu2, sigma2)) if rescaling else critic
    # (3) normalised target; (4) loss in normalised units
    y_norm = (y - mu2) / sigma2
    loss_critic = sum(((q(rescaled, s, a)[e] - y_norm) ** 2).mean() for e in range(2))
    # (5) actor loss: un-normalised online Q, then (L - μ')/σ'
    a_new, logp = actor(s, eps)
    q_pi = (sigma2 * q(rescaled, s, a_new) + mu2).min(0)
    loss_actor = ((alpha * logp - q_pi).mean() - mu2) / sigma2

    metrics = agent.update(batch)
    assert metrics["train/loss_critic"].item() == pytest.approx(loss_critic, rel=1e-4)
    assert metrics["train/loss_actor"].item() == pytest.approx(loss_actor, rel=1e-4, abs=1e-5)
    assert metrics["train/entropy"].item() == pytest.approx(-logp.mean(), rel=1e-4)
    if auto_entropy:
        loss_alpha = -(math.log(alpha) * (logp + cfg.target_entropy)).mean()
        assert metrics["train/loss_alpha"].item() == pytest.approx(loss_alpha, rel=1e-4)
    if not pop_art:
        assert "train/popart_sigma" not in metrics
        return
    assert metrics["train/popart_mu"].item() == pytest.approx(mu2, rel=1e-5)
    assert metrics["train/popart_sigma"].item() == pytest.approx(sigma2, rel=1e-5)
    assert agent.popart.updates == updates + 1
    # target statistics follow by Polyak τ
    stats = agent.popart_target
    for name, old, new in [("mean", mu_bar, mu2), ("std", sigma_bar, sigma2)]:
        expected = (1 - cfg.tau) * old + cfg.tau * new
        assert getattr(stats, name).item() == pytest.approx(expected, rel=1e-5), name
    nu_bar = (1 - cfg.tau) * (mu_bar**2 + sigma_bar**2) + cfg.tau * nu2
    assert stats.mean_square.item() == pytest.approx(nu_bar, rel=1e-5)


def test_targets_follow_by_polyak_and_never_get_gradients(batch: Batch) -> None:
    agent = make_sac()
    tau = agent.config.tau
    perturb_(agent.critic_target)
    before = [p.clone() for p in agent.critic_target.parameters()]
    agent.update(batch)
    for old, new, online in zip(
        before, agent.critic_target.parameters(), agent.critic.parameters(), strict=True
    ):
        torch.testing.assert_close(new, (1 - tau) * old + tau * online)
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
    getattr(losses(agent, batch), term).backward()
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
    assert metrics["train/entropy_scale"].item() > agent.config.entropy_scale
    assert set(metrics) <= set(SAC.metric_keys)
    with pytest.raises(ValueError, match="entropy_scale > 0"):
        sac_config(auto_entropy=True, entropy_scale=0.0)


def test_metrics_are_detached_scalars(batch: Batch) -> None:
    agent = make_sac()
    metrics = agent.update(batch)
    assert set(metrics) <= set(SAC.metric_keys)
    for value in metrics.values():
        assert isinstance(value, torch.Tensor)
        assert value.dim() == 0
        assert not value.requires_grad


def test_sac_accepts_turn_based_obs_without_layout() -> None:
    agent = SAC(sac_config(), obs_space(OBS_DIM - ACTION_DIM), action_space())
    assert agent.layout is None
    assert agent.act(np.zeros(OBS_DIM - ACTION_DIM, np.float32)).shape == (ACTION_DIM,)
