"""MLP builders: a plain ``nn.Sequential`` and an ensemble of MLPs run as one computation.

The paper's networks are 2×256 ReLU MLPs (Table 2). Twin critics (SAC) and twin value
networks (RTAC) are ensembles of ``E = 2`` identical MLPs; :class:`EnsembleMLP` stores each
layer's weights stacked as ``(E, in, out)`` and evaluates all members with one
``torch.baddbmm`` per layer, so "twin Q" is one network call (docs/design.md, "Speed").
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Sequence

import torch
from torch import nn

from rtrl.nn import fused


def check_sizes(in_features: int, hidden_sizes: Sequence[int]) -> None:
    """Raise ``ValueError`` unless ``in_features`` and all ``hidden_sizes`` are positive ints."""
    if in_features < 1:
        raise ValueError(f"in_features must be >= 1, got {in_features!r}")
    if len(hidden_sizes) == 0 or any(int(h) != h or h < 1 for h in hidden_sizes):
        raise ValueError(
            f"hidden_sizes must be a non-empty sequence of positive ints, got {hidden_sizes!r}"
        )


def mlp(
    in_features: int,
    hidden_sizes: Sequence[int],
    out_features: int | None = None,
    activation: type[nn.Module] = nn.ReLU,
) -> nn.Sequential:
    """Build ``Linear → activation`` blocks, optionally followed by a linear output layer.

    Args:
        in_features: width of the input ``(B, in_features)``.
        hidden_sizes: widths of the hidden layers, e.g. ``(256, 256)``.
        out_features: width of a final linear layer (no activation after it); ``None``
            returns the trunk only, ending with an activation: ``(B, hidden_sizes[-1])``.
        activation: activation module class placed after every hidden layer.

    Returns:
        The network as an ``nn.Sequential`` (default PyTorch ``Linear`` initialisation).

    Example:
        >>> net = mlp(4, (8, 8), 2)
        >>> [type(m).__name__ for m in net]
        ['Linear', 'ReLU', 'Linear', 'ReLU', 'Linear']
    """
    check_sizes(in_features, hidden_sizes)
    layers: list[nn.Module] = []
    width = in_features
    for size in hidden_sizes:
        layers += [nn.Linear(width, size), activation()]
        width = size
    if out_features is not None:
        layers.append(nn.Linear(width, out_features))
    return nn.Sequential(*layers)


class EnsembleLinear(nn.Module):
    """``E`` independent affine maps ``y_e = x_e W_e + b_e`` evaluated with one ``baddbmm``.

    Each member is initialised like ``nn.Linear`` (uniform in ``±1/√in``).

    Attributes:
        weight: ``(E, in_features, out_features)``; note the transposed layout compared
            to ``nn.Linear`` (``x @ W``), which is what ``baddbmm`` consumes.
        bias: ``(E, 1, out_features)``.
    """

    def __init__(self, num_members: int, in_features: int, out_features: int) -> None:
        super().__init__()
        if num_members < 1:
            raise ValueError(f"num_members must be >= 1, got {num_members!r}")
        bound = 1.0 / math.sqrt(in_features)
        self.weight = nn.Parameter(
            torch.empty(num_members, in_features, out_features).uniform_(-bound, bound)
        )
        self.bias = nn.Parameter(torch.empty(num_members, 1, out_features).uniform_(-bound, bound))

    def forward(self, x: torch.Tensor, *, frozen: bool = False) -> torch.Tensor:
        """Apply every member to its own input, or all members to one shared input.

        Args:
            x: ``(E, B, in)`` one input per member, or ``(B, in)`` shared by all members.
            frozen: treat the parameters as constants (gradients flow to ``x`` only).

        Returns:
            ``(E, B, out)``.
        """
        weight: torch.Tensor = self.weight
        bias: torch.Tensor = self.bias
        if frozen:
            weight, bias = weight.detach(), bias.detach()
        if weight.shape[-1] == 1:
            # One output column (value heads): a multiply-and-sum is ~4x faster on CPU than
            # a batched matmul with N = 1, forward and backward alike.
            x = x.unsqueeze(0) if x.dim() == 2 else x
            return (x * weight.transpose(1, 2)).sum(-1, keepdim=True) + bias
        if x.dim() == 2:
            x = x.expand(weight.shape[0], *x.shape)
        return torch.baddbmm(bias, x, weight)

    def member(self, x: torch.Tensor, index: int) -> torch.Tensor:
        """Member ``index`` alone on ``x`` ``(B, in)`` → ``(B, out)`` (no copy of weights)."""
        return torch.addmm(self.bias[index], x, self.weight[index])

    def extra_repr(self) -> str:
        """Shape summary for ``print(module)``."""
        e, i, o = self.weight.shape
        return f"num_members={e}, in_features={i}, out_features={o}"


class EnsembleMLP(nn.Module):
    """``E`` MLPs of identical shape, evaluated together (ReLU between layers).

    Args:
        num_members: ensemble size ``E`` (2 for twin critics).
        in_features: input width.
        hidden_sizes: hidden widths, e.g. ``(256, 256)``.
        out_features: width of a final linear layer; ``None`` ends with the last hidden
            activation (a trunk for further heads).

    Example:
        >>> net = EnsembleMLP(2, 5, (8, 8), 1)
        >>> net(torch.zeros(3, 5)).shape
        torch.Size([2, 3, 1])
    """

    def __init__(
        self,
        num_members: int,
        in_features: int,
        hidden_sizes: Sequence[int],
        out_features: int | None = None,
    ) -> None:
        super().__init__()
        check_sizes(in_features, hidden_sizes)
        widths = [in_features, *hidden_sizes]
        if out_features is not None:
            widths.append(out_features)
        self.layers = nn.ModuleList(
            EnsembleLinear(num_members, i, o) for i, o in itertools.pairwise(widths)
        )
        self.activate_last = out_features is None

    @property
    def output_layer(self) -> EnsembleLinear:
        """The last affine layer (the one Pop-Art rescales)."""
        last = self.layers[-1]
        assert isinstance(last, EnsembleLinear)
        return last

    def forward(self, x: torch.Tensor, *, frozen: bool = False) -> torch.Tensor:
        """All members on ``x`` ``(B, in)`` (shared) or ``(E, B, in)`` → ``(E, B, out)``.

        Args:
            x: the input.
            frozen: treat the parameters as constants (gradients flow to ``x`` only), as
                the SAC actor loss and the RTAC policy loss need.
        """
        if fused.applies(x):
            layers = self.affine_layers()
            weights = [w.detach() if frozen else w for w, _ in layers]
            biases = [b.detach() if frozen else b for _, b in layers]
            return fused.ensemble_mlp(x, weights, biases, self.activate_last)
        last = len(self.layers) - 1
        for i, layer in enumerate(self.layers):
            x = layer(x, frozen=frozen)
            if i < last or self.activate_last:
                x = torch.relu(x)
        return x

    def affine_layers(self) -> list[tuple[torch.Tensor, torch.Tensor]]:
        """Every layer as ``(weight (E, in, out), bias (E, 1, out))``, the parameters."""
        return [(layer.weight, layer.bias) for layer in self.layers]  # type: ignore[misc]

    def member_layers(self, index: int) -> list[tuple[torch.Tensor, torch.Tensor]]:
        """Member ``index``'s layers as ``(weight (in, out), bias (out,))`` parameter views."""
        layers = [layer for layer in self.layers if isinstance(layer, EnsembleLinear)]
        return [(layer.weight[index], layer.bias[index, 0]) for layer in layers]

    def member(self, x: torch.Tensor, index: int) -> torch.Tensor:
        """Member ``index`` alone: ``(B, in)`` → ``(B, out)``; the lean acting path."""
        if fused.applies(x):  # an ensemble of one: views of the member's parameters
            layers = self.affine_layers()
            weights = [w[index : index + 1] for w, _ in layers]
            biases = [b[index : index + 1] for _, b in layers]
            return fused.ensemble_mlp(x, weights, biases, self.activate_last)[0]
        last = len(self.layers) - 1
        for i, layer in enumerate(self.layers):
            assert isinstance(layer, EnsembleLinear)
            x = layer.member(x, index)
            if i < last or self.activate_last:
                x = torch.relu(x)
        return x
