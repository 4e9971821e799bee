"""FastAdam is torch's fused Adam, number for number, with a lean step."""

from __future__ import annotations

import copy
import pickle

import pytest
import torch
from torch import nn

from rtrl.nn.adam import FastAdam


def _pair() -> tuple[nn.Module, nn.Module]:
    torch.manual_seed(0)
    net = nn.Sequential(nn.Linear(5, 7), nn.ReLU(), nn.Linear(7, 2))
    return net, copy.deepcopy(net)


def _step(net: nn.Module, opt: torch.optim.Optimizer, seed: int, skip_last: bool = False) -> None:
    x = torch.randn(16, 5, generator=torch.Generator().manual_seed(seed))
    opt.zero_grad()
    net(x).square().sum().backward()
    if skip_last:  # a parameter without gradient this step
        list(net.parameters())[-1].grad = None
    opt.step()


def _assert_same(a: nn.Module, b: nn.Module) -> None:
    for p, q in zip(a.parameters(), b.parameters(), strict=True):
        torch.testing.assert_close(p, q, rtol=0, atol=0)


def test_equals_torch_fused_adam_with_group_changes_mid_run() -> None:
    fast_net, ref_net = _pair()
    fast, ref = (
        FastAdam(fast_net.parameters(), lr=1e-2),
        torch.optim.Adam(ref_net.parameters(), lr=1e-2, fused=True),
    )
    for i in range(40):
        if i == 10:  # the lean step reads every hyperparameter of the group each step
            for opt in (fast, ref):
                opt.param_groups[0].update(lr=3e-3, weight_decay=0.1, betas=(0.8, 0.9), eps=1e-6)
        for net, opt in ((fast_net, fast), (ref_net, ref)):
            _step(net, opt, seed=i, skip_last=i == 20)
    _assert_same(fast_net, ref_net)
    assert fast.state_dict()["state"][0]["step"] == ref.state_dict()["state"][0]["step"] == 40


def test_a_loaded_state_continues_like_torch() -> None:
    fast_net, ref_net = _pair()
    ref = torch.optim.Adam(ref_net.parameters(), lr=1e-2, fused=True)
    for i in range(5):
        _step(ref_net, ref, seed=i)
    fast_net.load_state_dict(ref_net.state_dict())
    fast = FastAdam(fast_net.parameters(), lr=1e-2)
    _step(fast_net, fast, seed=99)  # its own state first, then replaced by the checkpoint's
    fast_net.load_state_dict(ref_net.state_dict())
    fast.load_state_dict(copy.deepcopy(ref.state_dict()))  # a checkpoint shares no tensor
    for i in range(5, 15):
        for net, opt in ((fast_net, fast), (ref_net, ref)):
            _step(net, opt, seed=i)
    _assert_same(fast_net, ref_net)


def test_after_the_first_step_torch_step_is_not_called(monkeypatch: pytest.MonkeyPatch) -> None:
    net, _ = _pair()
    opt = FastAdam(net.parameters(), lr=1e-2)
    calls = []
    original = torch.optim.Adam.step

    def counting(self: torch.optim.Adam, closure: object = None) -> object:
        calls.append(1)
        return original(self, closure)  # type: ignore[arg-type]

    monkeypatch.setattr(torch.optim.Adam, "step", counting)
    for i in range(4):
        _step(net, opt, seed=i)
    assert len(calls) == 1


def test_zero_grad_drops_or_zeroes() -> None:
    net, _ = _pair()
    opt = FastAdam(net.parameters(), lr=1e-2)
    net(torch.ones(2, 5)).sum().backward()
    opt.zero_grad(set_to_none=False)
    assert all(p.grad is not None and not p.grad.any() for p in net.parameters())
    opt.zero_grad()
    assert all(p.grad is None for p in net.parameters())


def test_a_pickled_copy_steps_like_the_original() -> None:
    fast_net, _ = _pair()
    fast = FastAdam(fast_net.parameters(), lr=1e-2)
    for i in range(3):
        _step(fast_net, fast, seed=i)
    copy_net, copy_opt = pickle.loads(pickle.dumps((fast_net, fast)))  # as a learner process
    for i in range(3, 8):
        for net, opt in ((fast_net, fast), (copy_net, copy_opt)):
            _step(net, opt, seed=i)
    _assert_same(copy_net, fast_net)
