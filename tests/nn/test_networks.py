"""MLP builder and the batched ensemble: one call equals E separate networks."""

from __future__ import annotations

import pytest
import torch
from torch import nn

from rtrl.nn import EnsembleLinear, EnsembleMLP, mlp


def test_mlp_structure_and_trunk() -> None:
    net = mlp(3, (5, 4), 2)
    assert [type(m) for m in net] == [nn.Linear, nn.ReLU, nn.Linear, nn.ReLU, nn.Linear]
    assert net(torch.zeros(7, 3)).shape == (7, 2)
    trunk = mlp(3, (5, 4))
    assert isinstance(trunk[-1], nn.ReLU)
    assert trunk(torch.zeros(7, 3)).shape == (7, 4)


@pytest.mark.parametrize(("in_features", "hidden"), [(0, (4,)), (3, ()), (3, (4, 0))])
def test_bad_sizes_raise(in_features: int, hidden: tuple[int, ...]) -> None:
    with pytest.raises(ValueError, match="must be"):
        mlp(in_features, hidden, 1)
    with pytest.raises(ValueError, match="must be"):
        EnsembleMLP(2, in_features, hidden, 1)


def _member_reference(net: EnsembleMLP, x: torch.Tensor, e: int) -> torch.Tensor:
    """Member ``e`` evaluated layer by layer with plain matmuls."""
    layers = list(net.layers)
    for i, layer in enumerate(layers):
        assert isinstance(layer, EnsembleLinear)
        x = x @ layer.weight[e] + layer.bias[e, 0]
        if i < len(layers) - 1 or net.activate_last:
            x = torch.relu(x)
    return x


@pytest.mark.parametrize("out_features", [1, 3, None])
def test_ensemble_equals_separate_members(out_features: int | None) -> None:
    torch.manual_seed(0)
    net = EnsembleMLP(3, 4, (6, 5), out_features)
    x = torch.randn(8, 4)
    out = net(x)
    assert out.shape == (3, 8, out_features or 5)
    for e in range(3):
        expected = _member_reference(net, x, e)
        torch.testing.assert_close(out[e], expected)
        torch.testing.assert_close(net.member(x, e), expected)
    # one input per member
    xs = torch.randn(3, 8, 4)
    per_member = net(xs)
    for e in range(3):
        torch.testing.assert_close(per_member[e], _member_reference(net, xs[e], e))


def test_members_are_initialised_independently_like_linear() -> None:
    torch.manual_seed(0)
    layer = EnsembleLinear(2, 16, 8)
    assert not torch.equal(layer.weight[0], layer.weight[1])
    bound = 1 / 16**0.5
    assert layer.weight.abs().max() <= bound
    assert layer.bias.abs().max() <= bound
    # ... and fill it, as nn.Linear does: 256 uniform weights all below 0.9·bound has p ≈ 1e-6
    assert layer.weight.abs().max() > 0.9 * bound
    assert layer.weight.abs().mean().item() == pytest.approx(bound / 2, rel=0.15)


def test_frozen_passes_gradient_to_input_only() -> None:
    torch.manual_seed(0)
    net = EnsembleMLP(2, 4, (6,), 1)
    x = torch.randn(5, 4, requires_grad=True)
    net(x, frozen=True).sum().backward()
    assert all(p.grad is None for p in net.parameters())
    assert x.grad is not None
    assert x.grad.abs().sum() > 0
    # and not frozen: gradients reach every layer of every member
    net(x).sum().backward()
    for p in net.parameters():
        assert p.grad is not None
        assert all(p.grad[e].abs().sum() > 0 for e in range(2))


def test_member_layers_are_views_of_that_member() -> None:
    torch.manual_seed(0)
    net = EnsembleMLP(3, 4, (6, 5), 2)
    x = torch.randn(7, 4)
    for e in range(3):
        layers = net.member_layers(e)
        shapes = [(*w.shape, *b.shape) for w, b in layers]
        assert shapes == [(4, 6, 6), (6, 5, 5), (5, 2, 2)]  # (in, out) weights, (out,) biases
        h = x
        for i, (w, b) in enumerate(layers):
            h = h @ w + b
            h = torch.relu(h) if i < len(layers) - 1 else h
        torch.testing.assert_close(h, net(x)[e])
        assert layers[0][0].data_ptr() == net.layers[0].weight[e].data_ptr()  # no copies


def test_output_layer_is_last() -> None:
    net = EnsembleMLP(2, 4, (6, 6), 1)
    assert net.output_layer is net.layers[-1]
    assert net.output_layer.weight.shape == (2, 6, 1)
