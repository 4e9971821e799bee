"""RTAC's networks on the augmented state ``x = s ⊕ a`` (paper §4, "Merging actor and critic").

Both variants offer the same four operations, so that one RTAC loss serves both:
``features(x)`` (what the heads read), ``policy(features)`` (the tanh-Gaussian of network
1), ``values(features)`` (``(E, B)`` twin state values) and ``value_at(x)``.

- :class:`MergedActorCritic`: two networks ``s ⊕ a → trunk → (value head, policy head)``,
  the trunks run as one ensemble; the policy comes from network 1 (network 2's policy
  head exists, so that both networks are the same model, but is never used).
- :class:`SeparateActorCritic`: an actor ``s ⊕ a → MLP → policy head`` and two value
  networks ``s ⊕ a → MLP → 1`` (one ensemble).

:func:`build_networks` makes either from MLPs (flat observations) or from the paper's conv
encoders (dict observations with an image, :mod:`rtrl.agents.pixel_networks`); then ``x``
is a dict of tensors and only the torch path can act.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import torch
from torch import nn

from rtrl.agents.pixel_networks import PixelPolicy, PixelValues
from rtrl.buffers.batch import Observation
from rtrl.nn import EnsembleLinear, EnsembleMLP, TanhGaussian, TanhGaussianHead, TanhGaussianPolicy
from rtrl.nn.conv import EnsembleEncoder, PixelInput

NUM_VALUES = 2
"""Twin value functions (paper §4, "Stabilizing learning": min of two approximators)."""


class RTACNetworks(nn.Module):
    """Interface shared by the merged and separate RTAC models."""

    def features(self, x: Observation, *, frozen: bool = False) -> Any:
        """What the heads read for augmented states ``x`` ``(B, obs_dim)``."""
        raise NotImplementedError

    def policy(self, features: Any) -> TanhGaussian:
        """``π(·|x)`` over ``(B, A)`` actions, from network 1."""
        raise NotImplementedError

    def values(self, features: Any, *, frozen: bool = False) -> torch.Tensor:
        """Twin state values ``(E, B)`` (normalised units with Pop-Art)."""
        raise NotImplementedError

    def value_layers(self) -> list[EnsembleLinear]:
        """The last value layers (what Pop-Art rescales)."""
        raise NotImplementedError

    def act_policy(self, x: Observation) -> TanhGaussian:
        """``π(·|x)`` computing only what acting needs."""
        raise NotImplementedError

    def actor_layers(self) -> list[tuple[torch.Tensor, torch.Tensor]]:
        """The policy's path as ``(weight (in, out), bias (out,))`` parameter views."""
        raise NotImplementedError

    def value_at(self, x: Observation, *, frozen: bool = False) -> torch.Tensor:
        """``values(features(x))``: ``(B, obs_dim)`` → ``(E, B)``.

        Args:
            x: augmented states.
            frozen: parameters as constants, gradients flow to ``x`` only (policy loss).
        """
        return self.values(self.features(x, frozen=frozen), frozen=frozen)


def no_numpy_policy() -> ValueError:
    """The error of ``actor_layers`` for conv networks."""
    return ValueError(
        "a conv policy has no numpy form (NumpyPolicy runs MLPs only): it acts through torch"
    )


class MergedActorCritic(RTACNetworks):
    """Two ``s ⊕ a → trunk → (value, policy)`` networks; trunks as one ensemble ``(E, B, H)``.

    Args:
        trunk: an :class:`~rtrl.nn.EnsembleMLP` (ending with its activation) or an
            :class:`~rtrl.nn.conv.EnsembleEncoder` of ``NUM_VALUES`` members.
        width: the trunk's output width ``H``.
        action_dim: ``A``.
    """

    def __init__(self, trunk: EnsembleMLP | EnsembleEncoder, width: int, action_dim: int) -> None:
        super().__init__()
        self.trunk = trunk
        self.value_head = EnsembleLinear(NUM_VALUES, width, 1)
        self.policy_heads = nn.ModuleList(
            TanhGaussianHead(width, action_dim) for _ in range(NUM_VALUES)
        )

    def features(self, x: Observation, *, frozen: bool = False) -> Any:
        """Trunk outputs of both networks, ``(E, B, H)``."""
        return self.trunk(x, frozen=frozen)

    def policy(self, features: Any) -> TanhGaussian:
        """Network 1's policy head on network 1's trunk output."""
        return self.policy_heads[0](features[0])

    def values(self, features: Any, *, frozen: bool = False) -> torch.Tensor:
        """Each network's value head on its own trunk output: ``(E, B)``."""
        return self.value_head(features, frozen=frozen).squeeze(-1)

    def value_layers(self) -> list[EnsembleLinear]:
        """Both value heads (one ensemble layer)."""
        return [self.value_head]

    def act_policy(self, x: Observation) -> TanhGaussian:
        """Network 1's trunk alone, then its policy head."""
        return self.policy_heads[0](self.trunk.member(x, 0))  # type: ignore[arg-type]

    def actor_layers(self) -> list[tuple[torch.Tensor, torch.Tensor]]:
        """Network 1's trunk layers, then its policy head."""
        head = self.policy_heads[0]
        assert isinstance(head, TanhGaussianHead)
        if not isinstance(self.trunk, EnsembleMLP):
            raise no_numpy_policy()
        return [*self.trunk.member_layers(0), head.affine_layer()]


class SeparateActorCritic(RTACNetworks):
    """An actor network and two value networks, all on ``s ⊕ a`` (``separate=True``).

    Args:
        actor: a :class:`~rtrl.nn.TanhGaussianPolicy` or a conv :class:`PixelPolicy`.
        critic: ``NUM_VALUES`` value networks, ``(E, B, 1)``, with an ``output_layer``.
    """

    def __init__(
        self, actor: TanhGaussianPolicy | PixelPolicy, critic: EnsembleMLP | PixelValues
    ) -> None:
        super().__init__()
        self.actor = actor
        self.critic = critic

    def features(self, x: Observation, *, frozen: bool = False) -> Any:
        """The input itself: actor and critics have no shared part."""
        return x

    def policy(self, features: Any) -> TanhGaussian:
        """The actor network."""
        return self.actor(features)

    def values(self, features: Any, *, frozen: bool = False) -> torch.Tensor:
        """The two value networks: ``(E, B)``."""
        return self.critic(features, frozen=frozen).squeeze(-1)

    def value_layers(self) -> list[EnsembleLinear]:
        """The value networks' output layer."""
        return [self.critic.output_layer]

    def act_policy(self, x: Observation) -> TanhGaussian:
        """The actor network."""
        return self.actor(x)

    def actor_layers(self) -> list[tuple[torch.Tensor, torch.Tensor]]:
        """The actor network's layers."""
        if not isinstance(self.actor, TanhGaussianPolicy):
            raise no_numpy_policy()
        return self.actor.affine_layers()


def build_networks(
    separate: bool,
    obs_dim: int,
    pixels: PixelInput | None,
    action_dim: int,
    hidden_sizes: Sequence[int],
) -> RTACNetworks:
    """RTAC's networks: separate or merged, MLPs on ``(B, obs_dim)`` or conv nets on ``pixels``."""
    width = int(hidden_sizes[-1])
    if pixels is None:
        if separate:
            actor: Any = TanhGaussianPolicy(obs_dim, action_dim, hidden_sizes)
            return SeparateActorCritic(actor, EnsembleMLP(NUM_VALUES, obs_dim, hidden_sizes, 1))
        return MergedActorCritic(EnsembleMLP(NUM_VALUES, obs_dim, hidden_sizes), width, action_dim)
    if separate:
        actor = PixelPolicy(pixels, action_dim, hidden_sizes)
        return SeparateActorCritic(actor, PixelValues(pixels, hidden_sizes))
    return MergedActorCritic(EnsembleEncoder(NUM_VALUES, pixels, hidden_sizes), width, action_dim)
