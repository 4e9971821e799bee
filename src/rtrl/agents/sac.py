"""Soft Actor-Critic, the paper's baseline (Haarnoja et al. 2018; docs/design.md, "SAC").

Twin Q networks (one batched :class:`~rtrl.nn.EnsembleMLP`), Polyak target critics (only
the critics have targets), a tanh-Gaussian actor, rewards scaled by ``reward_scale`` and
the entropy term weighted by ``entropy_scale`` on those scaled rewards. With Pop-Art (the
default, as the paper's SAC runs) the Q heads predict normalised values. :meth:`SAC.update`
runs steps 1–2, which change the agent, then :meth:`SAC.losses` (steps 3–5), a pure
function of the parameters, the batch, ``y`` and the noise:

1. ``y = reward_scale·r + γ(1 − terminated)(min_i Q̄_i(s', a') − entropy_scale·log π(a'|s'))``
   with ``a' ~ π(·|s')`` from the current policy and ``Q̄`` un-normalised by the *target*
   statistics (:meth:`SAC.q_target`, no gradient);
2. Pop-Art statistics update with ``y`` and output-preserving rescale of the Q output layer
   (in place);
3. ``y`` normalised with the new statistics;
4. critic loss ``Σ_i MSE(Q_i(s, a), y_norm)`` in normalised units;
5. actor loss ``E[entropy_scale·log π(ã|s) − min_i Q_i(s, ã)]`` with the online Q
   un-normalised (parameters frozen: the gradient reaches only the actor through ``ã``),
   then, by analogy with docs/design.md's RTAC rule and as the reference code does, the
   subtraction of ``μ`` and division by ``σ``: ``(L − μ)/σ``. Dividing by ``σ`` keeps the
   actor's gradient scale independent of the return scale; ``μ`` changes no gradient.

``update`` draws the noise from the agent's generator up front, in this order: ``ε'`` of
``a'`` (step 1), then ``ε`` of ``ã``.
One fused Adam steps actor, critics (and the entropy coefficient): Adam is per-parameter,
so this equals the reference code's separate optimisers with the same learning rate.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Sequence
from typing import Any, NamedTuple

import gymnasium as gym
import torch
from torch import nn

from rtrl.agents.common import OffPolicyAgent, autocast, flat, make_adam, seeded_init
from rtrl.agents.config import AgentConfig
from rtrl.agents.pixel_networks import PixelPolicy, PixelTwinQ
from rtrl.agents.weights import mse_sum, one_tick, tick_weights, weighted_mean
from rtrl.buffers.batch import Batch, Observation
from rtrl.nn import (
    EnsembleMLP,
    TanhGaussian,
    TanhGaussianPolicy,
    target_copy,
)
from rtrl.wrappers.layout import ObservationLayout


@dataclasses.dataclass(frozen=True)
class SACConfig(AgentConfig):
    """SAC hyperparameters (paper Table 2 defaults)."""

    auto_entropy: bool = False
    """Learn the entropy coefficient (starting at entropy_scale) instead of fixing it."""
    target_entropy: float | None = None
    """Entropy target of auto_entropy; None means −action_dim."""

    def __post_init__(self) -> None:
        super().__post_init__()
        if self.auto_entropy and self.entropy_scale <= 0:
            raise ValueError(
                f"auto_entropy needs entropy_scale > 0 (its initial value), "
                f"got {self.entropy_scale!r}"
            )


class SACLoss(NamedTuple):
    """Named loss terms of one SAC update (0-d, with graph) and the actor's log-probs."""

    critic: torch.Tensor
    actor: torch.Tensor
    alpha: torch.Tensor | None
    """Entropy-coefficient loss (``auto_entropy`` only)."""
    log_prob: torch.Tensor
    """``(B,)`` detached ``log π(ã|s)``."""

    def total(self) -> torch.Tensor:
        """Sum of the terms; each reaches only its own parameters."""
        total = self.critic + self.actor
        return total if self.alpha is None else total + self.alpha


class EntropyCoefficient(nn.Module):
    """Learned entropy coefficient ``exp(log_alpha)`` (Haarnoja et al. 2018b, Eq. 18)."""

    def __init__(self, initial: float, target_entropy: float) -> None:
        super().__init__()
        self.log_alpha = nn.Parameter(torch.tensor(math.log(initial)))
        self.target_entropy = target_entropy

    def forward(self) -> torch.Tensor:
        """The current coefficient, detached (0-d)."""
        return self.log_alpha.detach().exp()

    def loss(self, log_prob: torch.Tensor, weights: torch.Tensor | None = None) -> torch.Tensor:
        """``−E[log α·(log π + target_entropy)]``, gradient to ``log α`` only (the mean over
        the rows of weight 1 with ``weights``)."""
        return -weighted_mean(self.log_alpha * (log_prob.detach() + self.target_entropy), weights)


class TwinQ(EnsembleMLP):
    """Twin Q networks on ``s ⊕ a``: one :class:`~rtrl.nn.EnsembleMLP` of two members."""

    def __init__(self, obs_dim: int, action_dim: int, hidden_sizes: Sequence[int]) -> None:
        super().__init__(2, obs_dim + action_dim, hidden_sizes, 1)

    def encode(self, obs: Observation) -> torch.Tensor:
        """The observations themselves (the conv critics' ``encode`` runs their convs)."""
        return flat(obs)

    def q(self, obs: torch.Tensor, action: torch.Tensor, *, frozen: bool = False) -> torch.Tensor:
        """``(E, B)`` Q values of ``action`` ``(B, A)`` at ``obs`` ``(B, obs_dim)``."""
        return self(torch.cat([obs, action], -1), frozen=frozen).squeeze(-1)


class SAC(OffPolicyAgent):
    """Soft Actor-Critic with twin Q, target critics and optional Pop-Art.

    Args:
        config: hyperparameters.
        observation_space: a 1-D ``Box`` (``(obs_dim,)``, e.g. 17 for HalfCheetah, 23 for
            its RTMDP), or a ``Dict`` with one uint8 image and 1-D float parts (the
            paper's conv actor and critics, :mod:`rtrl.agents.pixel_networks`).
        action_space: a 1-D ``Box`` in ``[-1, 1]``.
        layout: the observation layout, if the env has one (stored in checkpoints only).
        device: torch device of all networks and of the batches passed to :meth:`update`.
        seed: seeds network initialisation and the agent's generator (see ``common``).
    """

    name = "SAC"
    config: SACConfig
    metric_keys = (
        "train/loss_critic",
        "train/loss_actor",
        "train/entropy",
        "train/popart_mu",
        "train/popart_sigma",
        "train/loss_alpha",
        "train/entropy_scale",
    )

    def __init__(
        self,
        config: SACConfig,
        observation_space: gym.Space[Any],
        action_space: gym.Space[Any],
        layout: ObservationLayout | None = None,
        *,
        device: str | torch.device = "cpu",
        seed: int = 0,
    ) -> None:
        super().__init__(config, observation_space, action_space, layout, device=device, seed=seed)
        obs_dim, action_dim, hidden = self.obs_dim, self.action_dim, config.hidden_sizes
        pixels = self.pixels
        with seeded_init(seed):
            if pixels is None:
                self.actor: Any = TanhGaussianPolicy(obs_dim, action_dim, hidden)
                self.critic: Any = TwinQ(obs_dim, action_dim, hidden)
            else:
                self.actor = PixelPolicy(pixels, action_dim, hidden)
                self.critic = PixelTwinQ(pixels, action_dim, hidden)
        self.actor, self.critic = self.actor.to(self.device), self.critic.to(self.device)
        self.critic_target = target_copy(self.critic)
        params = [*self.actor.parameters(), *self.critic.parameters()]
        self.temperature: EntropyCoefficient | None = None
        if config.auto_entropy:
            target = config.target_entropy
            target = -float(action_dim) if target is None else target
            self.temperature = EntropyCoefficient(config.entropy_scale, target).to(self.device)
            params.append(self.temperature.log_alpha)
        self.optimizer = make_adam(params, config.lr, self.device)
        self._critic_params = list(self.critic.parameters())
        self._critic_target_params = list(self.critic_target.parameters())

    def entropy_coefficient(self) -> float | torch.Tensor:
        """``entropy_scale``, or the learned coefficient with ``auto_entropy``."""
        return self.config.entropy_scale if self.temperature is None else self.temperature()

    def update(self, batch: Batch) -> dict[str, torch.Tensor]:
        """One gradient step on ``batch`` (steps 1–5); returns detached 0-d metrics."""
        noise_next, noise = self.draw_noise(2, batch.action.shape)  # ε' for a', then ε for ã
        with autocast(self.config.bf16, self.device):
            y = self.q_target(batch, noise_next)  # (1)
            self.popart.update_(one_tick(y, tick_weights(batch)), [self.critic.output_layer])  # (2)
            loss = self.losses(batch, y, noise)  # (3)-(5)
        self.optimizer.zero_grad(set_to_none=True)
        loss.total().backward()
        self.optimizer.step()
        self._update_targets(self._critic_params, self._critic_target_params)

        metrics = {
            "train/loss_critic": loss.critic.detach(),
            "train/loss_actor": loss.actor.detach(),
            "train/entropy": -loss.log_prob.mean(),
            **self.popart.metrics(),
        }
        if self.temperature is not None and loss.alpha is not None:
            metrics["train/loss_alpha"] = loss.alpha.detach()
            metrics["train/entropy_scale"] = self.temperature()  # after this step
        return metrics

    def losses(self, batch: Batch, y: torch.Tensor, noise: torch.Tensor) -> SACLoss:
        """Steps (3)–(5) of the module docstring: the named loss terms for ``batch``.

        A pure function of the parameters, ``batch``, ``y`` and ``noise``: it changes
        nothing (no Pop-Art step, no draw from the generator), so calling it twice gives the
        same terms. The Pop-Art statistics must already have seen ``y`` (step 2).

        Args:
            batch: the transitions.
            y: ``(B,)`` un-normalised critic targets of :meth:`q_target` (step 1).
            noise: standard-normal ``ε`` ``(B, A)`` of ``ã ~ π(·|s)``.
        """
        alpha = self.entropy_coefficient()
        obs, weights = batch.obs, tick_weights(batch)  # rows of 0 or 2+ ticks weigh nothing
        encoded = self.critic.encode(obs)  # conv critics: one conv pass for (4) and (5)
        q = self.critic.q(encoded, batch.action)  # (2, B)
        critic = mse_sum(q, self.popart.normalize(y), weights)  # (3), (4)

        action, log_prob = self.actor(obs).reparameterize(noise)  # (5): ã ~ π(·|s)
        q_pi = self.critic.q(encoded, action, frozen=True).amin(0)
        actor = weighted_mean(alpha * log_prob - self.popart.unnormalize(q_pi), weights)
        actor = self.popart.normalize(actor)

        alpha_loss = None
        if self.temperature is not None:
            alpha_loss = self.temperature.loss(log_prob, weights)
        return SACLoss(critic, actor, alpha_loss, log_prob.detach())

    @torch.no_grad()
    def q_target(self, batch: Batch, noise: torch.Tensor) -> torch.Tensor:
        """Step (1): the un-normalised critic target ``y`` ``(B,)`` (no gradient).

        Args:
            batch: the transitions.
            noise: standard-normal ``ε'`` ``(B, A)`` of ``a' ~ π(·|s')``.
        """
        cfg, alpha = self.config, self.entropy_coefficient()
        next_action, next_log_prob = self.actor(batch.next_obs).reparameterize(noise)
        q_next = self.critic_target.q(self.critic_target.encode(batch.next_obs), next_action)
        q_next = self.popart_target.unnormalize(q_next.amin(0))
        bootstrap = cfg.gamma * (1.0 - batch.terminated)
        return cfg.reward_scale * batch.reward + bootstrap * (q_next - alpha * next_log_prob)

    def _policy(self, obs: Observation) -> TanhGaussian:
        return self.actor(obs)

    def _actor_layers(self) -> list[tuple[torch.Tensor, torch.Tensor]]:
        layers: list[tuple[torch.Tensor, torch.Tensor]] = self.actor.affine_layers()
        return layers

    def _state_modules(self) -> dict[str, nn.Module]:
        modules: dict[str, nn.Module] = {
            "actor": self.actor,
            "critic": self.critic,
            "critic_target": self.critic_target,
        }
        modules.update(self._normalizer_modules())
        if self.temperature is not None:
            modules["temperature"] = self.temperature
        return modules
