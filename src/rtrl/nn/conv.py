"""The paper's convolutional networks for image observations (§5.3, driving).

An image observation is a dict of tensors: one uint8 image ``(B, H, W)`` or
``(B, H, W, C)`` and float vector parts ``(B, d)`` (the car's velocity, the pending or
previous action). :class:`PixelInput` says which key is which. :class:`PixelEncoder` is
the paper's trunk: the image scaled to ``[-0.5, 0.5]`` inside the forward pass (so frames
stay uint8 in the replay buffer), four convolutions with kernels (8, 4, 4, 4), strides
(2, 2, 2, 1), channels (64, 64, 128, 128) and ReLUs, flattened, then the vector parts
(and an extra input such as a critic's action) joined to the conv features, then fully
connected ReLU layers (the paper: two of 512). :class:`EnsembleEncoder` holds ``E`` of
them (twin critics, RTAC's twin networks) and returns ``(E, B, H)`` like
:class:`~rtrl.nn.EnsembleMLP`; its conv features and fully connected heads can also be run
apart, so that terms that read the same observation share one conv pass.
"""

from __future__ import annotations

import itertools
from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import torch
import torch.nn.functional as F
from torch import nn

from rtrl.nn.networks import check_sizes

KERNELS = (8, 4, 4, 4)
STRIDES = (2, 2, 2, 1)
CHANNELS = (64, 64, 128, 128)


def conv_output_shape(height: int, width: int) -> tuple[int, int, int]:
    """``(channels, h, w)`` of the conv stack's output for an ``height × width`` image.

    Raises:
        ValueError: for an image too small for the four convolutions (at least 50 × 50).
    """
    h, w = height, width
    for kernel, stride in zip(KERNELS, STRIDES, strict=True):
        h, w = (h - kernel) // stride + 1, (w - kernel) // stride + 1
    if h < 1 or w < 1:
        raise ValueError(
            f"an image of {height} x {width} is too small for the conv stack (>= 50 x 50)"
        )
    return CHANNELS[-1], h, w


@dataclass(frozen=True)
class PixelInput:
    """Where the image and the vector parts of a dict observation are.

    Attributes:
        image_key: key of the uint8 image.
        image_shape: ``(H, W)`` (grayscale) or ``(H, W, C)``, as stored.
        vector_keys: keys of the 1-D float parts, in the observation's order.
        vector_dims: their widths.
    """

    image_key: str
    image_shape: tuple[int, ...]
    vector_keys: tuple[str, ...]
    vector_dims: tuple[int, ...]

    @property
    def channels(self) -> int:
        """Image channels (1 for grayscale)."""
        return 1 if len(self.image_shape) == 2 else self.image_shape[2]

    @property
    def vector_dim(self) -> int:
        """Total width of the vector parts."""
        return sum(self.vector_dims)

    def image(self, obs: Mapping[str, torch.Tensor]) -> torch.Tensor:
        """``(B, C, H, W)`` float in ``[-0.5, 0.5]`` from the stored uint8 ``(B, H, W[, C])``."""
        image = obs[self.image_key]
        image = image.unsqueeze(1) if image.dim() == 3 else image.permute(0, 3, 1, 2)
        return image.to(torch.float32) / 255.0 - 0.5

    def vector(self, obs: Mapping[str, torch.Tensor]) -> torch.Tensor:
        """``(B, vector_dim)`` float32: the vector parts concatenated in order."""
        parts = [obs[key].reshape(obs[key].shape[0], -1) for key in self.vector_keys]
        return torch.cat(parts, -1).to(torch.float32) if parts else obs[self.image_key].new_zeros(0)


def conv_stack(in_channels: int) -> nn.Sequential:
    """The paper's four ReLU convolutions (no padding), ``(B, C, H, W)`` → ``(B, 128, h, w)``."""
    layers: list[nn.Module] = []
    for kernel, stride, channels in zip(KERNELS, STRIDES, CHANNELS, strict=True):
        layers += [nn.Conv2d(in_channels, channels, kernel, stride), nn.ReLU()]
        in_channels = channels
    return nn.Sequential(*layers)


class PixelEncoder(nn.Module):
    """Image → conv stack → flatten ⊕ vector parts ⊕ ``extra`` → ReLU FC layers → ``(B, H)``.

    Args:
        pixels: where the image and the vector parts are.
        hidden_sizes: widths of the fully connected layers, e.g. ``(512, 512)``.
        extra_dim: width of an extra input joined with the vector parts (a critic's action).
    """

    def __init__(self, pixels: PixelInput, hidden_sizes: Sequence[int], extra_dim: int = 0) -> None:
        super().__init__()
        self.pixels = pixels
        channels, h, w = conv_output_shape(*pixels.image_shape[:2])
        in_features = channels * h * w + pixels.vector_dim + extra_dim
        check_sizes(in_features, hidden_sizes)
        self.convs = conv_stack(pixels.channels)
        widths = [in_features, *hidden_sizes]
        self.fc = nn.ModuleList(nn.Linear(i, o) for i, o in itertools.pairwise(widths))
        self.out_features = int(hidden_sizes[-1])

    def forward(
        self, obs: Mapping[str, torch.Tensor], extra: torch.Tensor | None = None
    ) -> torch.Tensor:
        """``(B, H)`` features of the observations ``obs`` (and ``extra`` ``(B, extra_dim)``)."""
        return self.head(self.conv_features(obs), obs, extra)

    def conv_features(self, obs: Mapping[str, torch.Tensor]) -> torch.Tensor:
        """The flattened conv stack output ``(B, F)`` of the images of ``obs``."""
        return self.convs(self.pixels.image(obs)).flatten(1)

    def head(
        self,
        features: torch.Tensor,
        obs: Mapping[str, torch.Tensor],
        extra: torch.Tensor | None = None,
        *,
        frozen: bool = False,
    ) -> torch.Tensor:
        """The fully connected part on conv ``features`` ``(B, F)``, ``obs``'s vector parts
        and ``extra`` → ``(B, H)``; ``frozen``: parameters as constants."""
        parts = [features]
        if self.pixels.vector_keys:
            parts.append(self.pixels.vector(obs))
        if extra is not None:
            parts.append(extra)
        x = torch.cat(parts, -1)
        for layer in self.fc:
            assert isinstance(layer, nn.Linear)
            weight: torch.Tensor = layer.weight
            bias: torch.Tensor = layer.bias
            if frozen:
                weight, bias = weight.detach(), bias.detach()
            x = torch.relu(F.linear(x, weight, bias))
        return x


class EnsembleEncoder(nn.Module):
    """``E`` :class:`PixelEncoder` members of the same shape; outputs stacked ``(E, B, H)``."""

    def __init__(
        self, num_members: int, pixels: PixelInput, hidden_sizes: Sequence[int], extra_dim: int = 0
    ) -> None:
        super().__init__()
        if num_members < 1:
            raise ValueError(f"num_members must be >= 1, got {num_members!r}")
        self.members = nn.ModuleList(
            PixelEncoder(pixels, hidden_sizes, extra_dim) for _ in range(num_members)
        )
        self.out_features = int(hidden_sizes[-1])

    def forward(
        self,
        obs: Mapping[str, torch.Tensor],
        extra: torch.Tensor | None = None,
        *,
        frozen: bool = False,
    ) -> torch.Tensor:
        """Every member on ``obs`` (and ``extra``) → ``(E, B, H)``.

        Args:
            obs: a batch of dict observations.
            extra: ``(B, extra_dim)`` joined with the vector parts, or None.
            frozen: the parameters as constants (gradients flow to ``extra`` only).
        """
        return self.heads(self.conv_features(obs, frozen=frozen), obs, extra, frozen=frozen)

    def conv_features(
        self, obs: Mapping[str, torch.Tensor], *, frozen: bool = False
    ) -> list[torch.Tensor]:
        """Each member's conv features ``(B, F)``; ``frozen``: without a graph (the images
        need no gradient, so the parameters' is all a graph would carry)."""
        with torch.set_grad_enabled(torch.is_grad_enabled() and not frozen):
            return [self._member(i).conv_features(obs) for i in range(len(self.members))]

    def heads(
        self,
        features: list[torch.Tensor],
        obs: Mapping[str, torch.Tensor],
        extra: torch.Tensor | None = None,
        *,
        frozen: bool = False,
    ) -> torch.Tensor:
        """Each member's fully connected part on its own conv ``features`` → ``(E, B, H)``.

        ``frozen`` also detaches ``features``, so that conv features computed once with a
        graph (for a loss that trains the convs) serve a frozen term too.
        """
        outputs = []
        for i, member_features in enumerate(features):
            if frozen:
                member_features = member_features.detach()
            outputs.append(self._member(i).head(member_features, obs, extra, frozen=frozen))
        return torch.stack(outputs)

    def member(
        self,
        obs: Mapping[str, torch.Tensor],
        index: int,
        extra: torch.Tensor | None = None,
        *,
        frozen: bool = False,
    ) -> torch.Tensor:
        """Member ``index`` alone → ``(B, H)``."""
        encoder = self._member(index)
        with torch.set_grad_enabled(torch.is_grad_enabled() and not frozen):
            features = encoder.conv_features(obs)
        return encoder.head(features, obs, extra, frozen=frozen)

    def _member(self, index: int) -> PixelEncoder:
        encoder = self.members[index]
        assert isinstance(encoder, PixelEncoder)
        return encoder
