"""Polyak averaging of target parameters."""

from __future__ import annotations

import pytest
import torch

from rtrl.nn import EnsembleMLP, polyak_, target_copy


def test_polyak_formula() -> None:
    target = [torch.tensor([1.0, 2.0]), torch.tensor([[10.0]])]
    source = [torch.tensor([3.0, -2.0]), torch.tensor([[0.0]])]
    polyak_(target, source, 0.005)
    torch.testing.assert_close(target[0], torch.tensor([0.995 * 1 + 0.005 * 3, 0.995 * 2 - 0.01]))
    torch.testing.assert_close(target[1], torch.tensor([[9.95]]))
    polyak_(target, source, 1.0)
    assert torch.equal(target[0], source[0])
    before = target[1].clone()
    polyak_(target, source, 0.0)
    assert torch.equal(target[1], before)


def test_polyak_length_mismatch() -> None:
    with pytest.raises(ValueError, match="1 target and 2 source"):
        polyak_([torch.zeros(1)], [torch.zeros(1), torch.zeros(1)], 0.1)


def test_target_copy_is_detached_and_equal() -> None:
    net = EnsembleMLP(2, 3, (4,), 1)
    target = target_copy(net)
    assert all(not p.requires_grad for p in target.parameters())
    assert all(p.requires_grad for p in net.parameters())
    for p, q in zip(net.parameters(), target.parameters(), strict=True):
        assert torch.equal(p, q)
        assert p.data_ptr() != q.data_ptr()
    params, target_params = list(net.parameters()), list(target.parameters())
    with torch.no_grad():
        params[0].add_(1.0)
    polyak_(target_params, params, 0.5)
    torch.testing.assert_close(target_params[0], params[0] - 0.5)
