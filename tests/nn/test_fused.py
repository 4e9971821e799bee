"""The fused MLP node (``rtrl.nn.fused``): exact gradients, and the same numbers as the
reference path (``torch.baddbmm`` through autograd) in float32."""

from __future__ import annotations

import os
import subprocess
import sys

import pytest
import torch

from rtrl.nn import EnsembleMLP, TanhGaussianPolicy, fused

needs_onednn = pytest.mark.skipif(not fused.available(), reason="no oneDNN in this torch build")


def _params(shapes: list[tuple[int, int]], members: int) -> tuple[list, list]:
    gen = torch.Generator().manual_seed(0)
    weights = [
        torch.randn(members, i, o, generator=gen, dtype=torch.float64).requires_grad_()
        for i, o in shapes
    ]
    biases = [
        torch.randn(members, 1, o, generator=gen, dtype=torch.float64).requires_grad_()
        for _, o in shapes
    ]
    return weights, biases


@pytest.mark.parametrize("shared", [True, False], ids=["shared-input", "member-inputs"])
@pytest.mark.parametrize("relu_last", [True, False])
def test_hand_written_backward_passes_gradcheck(shared: bool, relu_last: bool) -> None:
    weights, biases = _params([(5, 7), (7, 6), (6, 3)], members=2)
    shape = (4, 5) if shared else (2, 4, 5)
    x = torch.randn(*shape, dtype=torch.float64, generator=torch.Generator().manual_seed(1))
    x.requires_grad_()

    def f(x: torch.Tensor, *params: torch.Tensor) -> torch.Tensor:
        return fused.ensemble_mlp(x, params[0::2], params[1::2], relu_last)

    params = [t for pair in zip(weights, biases, strict=True) for t in pair]
    assert torch.autograd.gradcheck(f, (x, *params))


def test_detached_parameters_get_no_gradient_and_the_input_still_does() -> None:
    weights, biases = _params([(5, 7), (7, 3)], members=2)
    x = torch.randn(4, 5, dtype=torch.float64).requires_grad_()
    constants = [w.detach() for w in weights], [b.detach() for b in biases]
    frozen = fused.ensemble_mlp(x, *constants, False)
    live = fused.ensemble_mlp(x, weights, biases, False)
    (grad_frozen,) = torch.autograd.grad(frozen.sum(), x)
    (grad_live,) = torch.autograd.grad(live.sum(), x)
    torch.testing.assert_close(grad_frozen, grad_live)
    assert all(w.grad is None for w in weights)


def test_an_input_without_gradient_gets_none_and_parameters_their_gradients() -> None:
    weights, biases = _params([(5, 7), (7, 3)], members=2)
    x = torch.randn(2, 4, 5, dtype=torch.float64)
    fused.ensemble_mlp(x, weights, biases, False).square().sum().backward()
    for w, b in zip(weights, biases, strict=True):
        assert w.grad is not None
        assert b.grad is not None
        assert w.grad.shape == w.shape
        assert b.grad.shape == b.shape


def _grads(net: torch.nn.Module, x: torch.Tensor, frozen: bool) -> list[torch.Tensor]:
    gen = torch.Generator().manual_seed(2)
    y = net(x, frozen=frozen) if isinstance(net, EnsembleMLP) else net(x).mean
    g = torch.randn(y.shape, generator=gen)
    wanted = [x] if frozen else [x, *net.parameters()]
    return [y, *torch.autograd.grad((y * g).sum(), wanted)]


@needs_onednn
@pytest.mark.parametrize("out", [None, 1, 12], ids=["trunk", "value-head", "wide-head"])
@pytest.mark.parametrize("shared", [True, False], ids=["shared-input", "member-inputs"])
@pytest.mark.parametrize("frozen", [False, True])
def test_fused_ensemble_equals_the_reference_in_float32(
    out: int | None, shared: bool, frozen: bool
) -> None:
    torch.manual_seed(0)
    net = EnsembleMLP(2, 23, (64, 48), out)
    x = (torch.randn(32, 23) if shared else torch.randn(2, 32, 23)).requires_grad_()
    with fused.fused_kernels(True):
        fast = _grads(net, x, frozen)
        assert "EnsembleMLP" in type(fast[0].grad_fn).__name__
    with fused.fused_kernels(False):
        reference = _grads(net, x, frozen)
    for a, b in zip(fast, reference, strict=True):
        torch.testing.assert_close(a, b, rtol=1e-5, atol=1e-5 * float(b.detach().abs().max()))


@needs_onednn
def test_fused_policy_equals_the_reference_in_float32() -> None:
    torch.manual_seed(0)
    policy = TanhGaussianPolicy(23, 6, (64, 64))
    x = torch.randn(32, 23).requires_grad_()
    results = []
    for on in (True, False):
        with fused.fused_kernels(on):
            dist = policy(x)
            loss = (dist.mean * torch.arange(6.0)).sum() + dist.log_std.square().sum()
            results.append([dist.mean, *torch.autograd.grad(loss, [x, *policy.parameters()])])
    for a, b in zip(*results, strict=True):
        torch.testing.assert_close(a, b, rtol=1e-5, atol=1e-5 * float(b.detach().abs().max()))


@needs_onednn
def test_the_fused_path_is_taken_only_for_float32_on_cpu_outside_autocast() -> None:
    net = EnsembleMLP(2, 5, (32, 32), 1)
    x = torch.randn(8, 5)
    with fused.fused_kernels(True):
        assert fused.applies(x)
        assert "EnsembleMLP" in type(net(x).grad_fn).__name__
        assert not fused.applies(x.double())
        with torch.autocast("cpu", dtype=torch.bfloat16):
            assert not fused.applies(x)
    with fused.fused_kernels(False):
        assert not fused.applies(x)
        assert "EnsembleMLP" not in type(net(x).grad_fn).__name__
    assert fused.enabled()  # the block restored the default


def test_no_grad_forward_builds_no_graph() -> None:
    net = EnsembleMLP(2, 5, (32, 32), 1)
    with torch.no_grad():
        y = net(torch.randn(8, 5))
    assert y.grad_fn is None
    assert y.shape == (2, 8, 1)


def test_the_environment_switch_turns_the_fused_path_off() -> None:
    code = "from rtrl.nn import fused; print(fused.enabled())"
    env = {**os.environ, fused.ENV_SWITCH: "0"}
    out = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True)
    assert out.stdout.strip() == "False", out.stderr


@needs_onednn
def test_one_member_alone_equals_the_reference_with_and_without_gradients() -> None:
    torch.manual_seed(0)
    net = EnsembleMLP(2, 23, (64, 48))
    x = torch.randn(32, 23)
    results = []
    for on in (True, False):
        with fused.fused_kernels(on):
            with torch.no_grad():
                alone = net.member(x, 1)
            y = net.member(x.requires_grad_(), 1)  # DCAC's resampling: the actor loss flows
            grads = torch.autograd.grad(y.square().sum(), [x, *net.parameters()])
            results.append([alone, y, *grads])
    for a, b in zip(*results, strict=True):
        torch.testing.assert_close(a, b, rtol=1e-5, atol=1e-5 * float(b.detach().abs().max()))
    torch.testing.assert_close(results[0][0], net(x)[1].detach(), rtol=1e-5, atol=1e-4)
    assert not results[0][-2][0].any()  # member 0's weights get no gradient


def test_a_policy_on_a_batch_of_sequences_keeps_its_shape() -> None:
    policy = TanhGaussianPolicy(23, 6, (32, 32))
    x = torch.randn(4, 3, 23)
    with fused.fused_kernels(True):
        fast = policy(x).mean
    with fused.fused_kernels(False):
        reference = policy(x).mean
    assert fast.shape == (4, 3, 6)
    torch.testing.assert_close(fast, reference)
