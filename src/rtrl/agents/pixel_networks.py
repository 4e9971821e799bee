"""The agents' networks for image observations: the paper's conv nets (§5.3; rtrl.nn.conv).

A dict observation with one image (a uint8 ``Box`` ``(H, W)`` or ``(H, W, C)``) and 1-D
float parts (``{"image", "velocity", "action"}`` for the driving task) is read by
:func:`pixel_input`. The modules here offer what the MLP versions offer, so SAC and RTAC
run one loss for both:

- :class:`PixelPolicy`: conv encoder → tanh-Gaussian head (SAC's actor, RTAC's separate
  actor);
- :class:`PixelTwinQ`: two conv encoders with the action joined to the vector parts →
  ``(E, B)`` Q values (SAC's critics), ``output_layer`` for Pop-Art; ``q(encode(obs), a)``
  runs the convs once for all the terms that read ``obs``;
- :class:`PixelValues`: two conv encoders → ``(E, B, 1)`` state values (RTAC's separate
  value networks);
- RTAC's merged networks are :class:`~rtrl.agents.rtac_networks.MergedActorCritic` on an
  :class:`~rtrl.nn.conv.EnsembleEncoder` trunk.

None of them can run as a numpy policy: acting goes through torch, and export refuses.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any, NamedTuple

import numpy as np
import torch
from gymnasium import spaces
from torch import nn

from rtrl.buffers.specs import FieldSpec, check_entry
from rtrl.envs.make import is_image
from rtrl.nn import EnsembleLinear, TanhGaussian, TanhGaussianHead
from rtrl.nn.conv import EnsembleEncoder, PixelEncoder, PixelInput

NUM_CRITICS = 2


def pixel_input(space: spaces.Space[Any], agent: str) -> PixelInput:
    """Where the image and the vector parts of the ``Dict`` ``space`` are.

    Raises:
        ValueError: unless ``space`` is a one-level ``Dict`` with exactly one image and
            otherwise 1-D float ``Box`` parts (the message names the part).
    """
    if not isinstance(space, spaces.Dict):
        raise ValueError(f"{agent} needs a Dict observation space for images, got {space}")
    images = [key for key, sub in space.spaces.items() if is_image(sub)]
    if len(images) != 1:
        raise ValueError(
            f"{agent} needs a flat 1-D Box observation space (RealTimeMDP's flat form) or a "
            "Dict with exactly one image (a uint8 Box of shape (H, W) or (H, W, C)) and 1-D "
            f"float32 parts, got a Dict with {len(images)} images: {space}"
        )
    keys, dims = [], []
    for key, sub in space.spaces.items():
        if key == images[0]:
            continue
        if not (isinstance(sub, spaces.Box) and len(sub.shape) == 1 and sub.dtype == np.float32):
            raise ValueError(
                f"{agent}: observation part {key!r} is {sub}; besides the image, dict "
                "observations may hold only 1-D float32 Box parts"
            )
        keys.append(key)
        dims.append(int(sub.shape[0]))
    shape = tuple(int(d) for d in space.spaces[images[0]].shape)  # type: ignore[union-attr]
    return PixelInput(images[0], shape, tuple(keys), tuple(dims))


def dict_batch_of_one(
    space: spaces.Space[Any], obs: Any, device: torch.device, where: str
) -> dict[str, torch.Tensor]:
    """One dict observation as a batch of one on ``device``, each part in its space's dtype.

    Raises:
        ValueError: for other keys, a wrong shape, or a float value for a uint8 image (the
            replay buffer's rule: it would truncate silently); ``where`` names the caller.
    """
    assert isinstance(space, spaces.Dict)
    if not isinstance(obs, dict) or obs.keys() != space.spaces.keys():
        got = sorted(obs) if isinstance(obs, dict) else type(obs).__name__
        raise ValueError(f"{where} expects a dict with keys {list(space.spaces)}, got {got}")
    batch = {}
    for key, sub in space.spaces.items():
        array = np.asarray(obs[key])
        spec = FieldSpec(tuple(sub.shape or ()), np.dtype(sub.dtype))
        check_entry(array, spec, f"obs[{key!r}]")
        array = array.astype(sub.dtype, copy=False)
        batch[key] = torch.from_numpy(array).to(device).unsqueeze(0)
    return batch


class PixelPolicy(nn.Module):
    """Conv encoder → tanh-Gaussian head: dict observations → ``π(·|x)`` over ``(B, A)``."""

    def __init__(self, pixels: PixelInput, action_dim: int, hidden_sizes: Sequence[int]) -> None:
        super().__init__()
        self.encoder = PixelEncoder(pixels, hidden_sizes)
        self.head = TanhGaussianHead(self.encoder.out_features, action_dim)

    def forward(self, obs: Mapping[str, torch.Tensor]) -> TanhGaussian:
        """The policy for a batch of observations."""
        return self.head(self.encoder(obs))


class PixelValues(nn.Module):
    """``E`` conv value networks (an extra input, e.g. the action, joins the vector parts)."""

    def __init__(self, pixels: PixelInput, hidden_sizes: Sequence[int], extra_dim: int = 0) -> None:
        super().__init__()
        self.encoders = EnsembleEncoder(NUM_CRITICS, pixels, hidden_sizes, extra_dim)
        self.head = EnsembleLinear(NUM_CRITICS, self.encoders.out_features, 1)

    @property
    def output_layer(self) -> EnsembleLinear:
        """The last affine layer of every member (the one Pop-Art rescales)."""
        return self.head

    def forward(
        self,
        obs: Mapping[str, torch.Tensor],
        extra: torch.Tensor | None = None,
        *,
        frozen: bool = False,
    ) -> torch.Tensor:
        """``(E, B, 1)`` values; ``frozen``: parameters as constants (gradient to ``extra``)."""
        return self.head(self.encoders(obs, extra, frozen=frozen), frozen=frozen)


class PixelCode(NamedTuple):
    """What :meth:`PixelTwinQ.encode` computed once for a batch: each member's conv features."""

    features: list[torch.Tensor]
    obs: Mapping[str, torch.Tensor]


class PixelTwinQ(PixelValues):
    """SAC's twin conv critics ``Q_i(x, a)``: the action joins the vector parts.

    ``q(encode(obs), action)``: the conv pass is done once per batch of observations, and
    both the critic term and the actor's frozen term read it.
    """

    def __init__(self, pixels: PixelInput, action_dim: int, hidden_sizes: Sequence[int]) -> None:
        super().__init__(pixels, hidden_sizes, extra_dim=action_dim)

    def encode(self, obs: Mapping[str, torch.Tensor]) -> PixelCode:
        """Both members' conv features of ``obs`` (with a graph when gradients are on)."""
        return PixelCode(self.encoders.conv_features(obs), obs)

    def q(self, code: PixelCode, action: torch.Tensor, *, frozen: bool = False) -> torch.Tensor:
        """``(E, B)`` Q values of ``action`` ``(B, A)`` at the encoded observations;
        ``frozen``: parameters (conv features included) as constants, gradient to ``action``."""
        h = self.encoders.heads(code.features, code.obs, action, frozen=frozen)
        return self.head(h, frozen=frozen).squeeze(-1)
