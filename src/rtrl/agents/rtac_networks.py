"""RTAC's networks on the augmented state ``x = s ⊕ a`` (paper §4, "Merging actor and critic").

Both variants offer the same four operations, so that one RTAC loss serves both:
``features(x)`` (what the heads read), ``policy(features)`` (the tanh-Gaussian of network
1), ``values(features)`` (``(E, B)`` twin state values) and ``value_at(x)``.

- :class:`MergedActorCritic`: two networks ``s ⊕ a → trunk → (value head, policy head)``,
  the trunks run as one ensemble; the policy comes from network 1 (network 2's policy
  head exists, so that both networks are the same model, but is never used).
- :class:`SeparateActorCritic`: an actor ``s ⊕ a → MLP → policy head`` and two value
  networks ``s ⊕ a → MLP → 1`` (one ensemble).
"""

from __future__ import annotations

from collections.abc import Sequence

import torch
from torch import nn

from rtrl.nn import EnsembleLinear, EnsembleMLP, TanhGaussian, TanhGaussianHead, TanhGaussianPolicy

NUM_VALUES = 2
"""Twin value functions (paper §4, "Stabilizing learning": min of two approximators)."""


class RTACNetworks(nn.Module):
    """Interface shared by the merged and separate RTAC models."""

    def features(self, x: torch.Tensor, *, frozen: bool = False) -> torch.Tensor:
        """What the heads read for augmented states ``x`` ``(B, obs_dim)``."""
        raise NotImplementedError

    def policy(self, features: torch.Tensor) -> TanhGaussian:
        """``π(·|x)`` over ``(B, A)`` actions, from network 1."""
        raise NotImplementedError

    def values(self, features: torch.Tensor, *, frozen: bool = False) -> torch.Tensor:
        """Twin state values ``(E, B)`` (normalised units with Pop-Art)."""
        raise NotImplementedError

    def value_layers(self) -> list[EnsembleLinear]:
        """The last value layers (what Pop-Art rescales)."""
        raise NotImplementedError

    def act_policy(self, x: torch.Tensor) -> TanhGaussian:
        """``π(·|x)`` computing only what acting needs."""
        raise NotImplementedError

    def actor_layers(self) -> list[tuple[torch.Tensor, torch.Tensor]]:
        """The policy's path as ``(weight (in, out), bias (out,))`` parameter views."""
        raise NotImplementedError

    def value_at(self, x: torch.Tensor, *, frozen: bool = False) -> torch.Tensor:
        """``values(features(x))``: ``(B, obs_dim)`` → ``(E, B)``.

        Args:
            x: augmented states.
            frozen: parameters as constants, gradients flow to ``x`` only (policy loss).
        """
        return self.values(self.features(x, frozen=frozen), frozen=frozen)


class MergedActorCritic(RTACNetworks):
    """Two ``s ⊕ a → trunk → (value, policy)`` networks; trunks as one ensemble ``(E, B, H)``."""

    def __init__(self, obs_dim: int, action_dim: int, hidden_sizes: Sequence[int]) -> None:
        super().__init__()
        self.trunk = EnsembleMLP(NUM_VALUES, obs_dim, hidden_sizes)
        self.value_head = EnsembleLinear(NUM_VALUES, hidden_sizes[-1], 1)
        self.policy_heads = nn.ModuleList(
            TanhGaussianHead(hidden_sizes[-1], action_dim) for _ in range(NUM_VALUES)
        )

    def features(self, x: torch.Tensor, *, frozen: bool = False) -> torch.Tensor:
        """Trunk outputs of both networks, ``(E, B, H)``."""
        return self.trunk(x, frozen=frozen)

    def policy(self, features: torch.Tensor) -> TanhGaussian:
        """Network 1's policy head on network 1's trunk output."""
        return self.policy_heads[0](features[0])

    def values(self, features: torch.Tensor, *, frozen: bool = False) -> torch.Tensor:
        """Each network's value head on its own trunk output: ``(E, B)``."""
        return self.value_head(features, frozen=frozen).squeeze(-1)

    def value_layers(self) -> list[EnsembleLinear]:
        """Both value heads (one ensemble layer)."""
        return [self.value_head]

    def act_policy(self, x: torch.Tensor) -> TanhGaussian:
        """Network 1's trunk alone, then its policy head."""
        return self.policy_heads[0](self.trunk.member(x, 0))

    def actor_layers(self) -> list[tuple[torch.Tensor, torch.Tensor]]:
        """Network 1's trunk layers, then its policy head."""
        head = self.policy_heads[0]
        assert isinstance(head, TanhGaussianHead)
        return [*self.trunk.member_layers(0), head.affine_layer()]


class SeparateActorCritic(RTACNetworks):
    """An actor network and two value networks, all on ``s ⊕ a`` (``separate=True``)."""

    def __init__(self, obs_dim: int, action_dim: int, hidden_sizes: Sequence[int]) -> None:
        super().__init__()
        self.actor = TanhGaussianPolicy(obs_dim, action_dim, hidden_sizes)
        self.critic = EnsembleMLP(NUM_VALUES, obs_dim, hidden_sizes, 1)

    def features(self, x: torch.Tensor, *, frozen: bool = False) -> torch.Tensor:
        """The input itself: actor and critics have no shared part."""
        return x

    def policy(self, features: torch.Tensor) -> TanhGaussian:
        """The actor network."""
        return self.actor(features)

    def values(self, features: torch.Tensor, *, frozen: bool = False) -> torch.Tensor:
        """The two value networks: ``(E, B)``."""
        return self.critic(features, frozen=frozen).squeeze(-1)

    def value_layers(self) -> list[EnsembleLinear]:
        """The value networks' output layer."""
        return [self.critic.output_layer]

    def act_policy(self, x: torch.Tensor) -> TanhGaussian:
        """The actor network."""
        return self.actor(x)

    def actor_layers(self) -> list[tuple[torch.Tensor, torch.Tensor]]:
        """The actor network's layers."""
        return self.actor.affine_layers()
