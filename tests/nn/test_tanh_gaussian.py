"""Tanh-Gaussian: stable log-prob vs a float64 change-of-variables reference, sampling, head."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

from rtrl.nn import LOG_STD_MAX, LOG_STD_MIN, TanhGaussian, TanhGaussianHead, TanhGaussianPolicy


def reference_log_prob(u: np.ndarray, mean: np.ndarray, log_std: np.ndarray) -> np.ndarray:
    """float64 ``log N(u) − Σ log(1 − tanh(u)²)``, with ``1 − tanh² = 1/cosh²`` exactly."""
    std = np.exp(log_std)
    log_normal = -0.5 * ((u - mean) / std) ** 2 - log_std - 0.5 * math.log(2 * math.pi)
    log_det = -2.0 * np.log(np.cosh(u))
    return (log_normal - log_det).sum(-1)


def test_log_prob_matches_reference_on_grid() -> None:
    u = np.linspace(-10, 10, 2001)[:, None] * np.ones((1, 2))
    u[:, 1] *= -0.37
    mean = np.tile([0.3, -1.2], (len(u), 1))
    log_std = np.tile([-0.5, 0.8], (len(u), 1))
    expected = reference_log_prob(u, mean, log_std)
    t = {k: torch.from_numpy(v) for k, v in {"u": u, "m": mean, "s": log_std}.items()}
    got64 = TanhGaussian(t["m"], t["s"]).log_prob(t["u"]).numpy()
    np.testing.assert_allclose(got64, expected, rtol=1e-12, atol=1e-12)
    got32 = TanhGaussian(t["m"].float(), t["s"].float()).log_prob(t["u"].float()).numpy()
    np.testing.assert_allclose(got32, expected, rtol=1e-5, atol=1e-4)


@settings(max_examples=200, deadline=None)
@given(
    u=st.floats(-10, 10),
    mean=st.floats(-5, 5),
    log_std=st.floats(LOG_STD_MIN / 4, LOG_STD_MAX),
)
def test_log_prob_matches_reference_property(u: float, mean: float, log_std: float) -> None:
    expected = reference_log_prob(np.array([[u]]), np.array([[mean]]), np.array([[log_std]]))
    f64 = torch.float64
    pi = TanhGaussian(torch.tensor([[mean]], dtype=f64), torch.tensor([[log_std]], dtype=f64))
    got = pi.log_prob(torch.tensor([[u]], dtype=f64)).numpy()
    np.testing.assert_allclose(got, expected, rtol=1e-10, atol=1e-9)


def test_rsample_log_prob_and_gradients() -> None:
    mean = torch.tensor([[0.5, -2.0, 0.0]], requires_grad=True)
    log_std = torch.tensor([[-1.0, 0.3, 1.5]], requires_grad=True)
    pi = TanhGaussian(mean, log_std)
    g1 = torch.Generator().manual_seed(3)
    action, log_prob = pi.rsample(g1)
    noise = torch.randn((1, 3), generator=torch.Generator().manual_seed(3))
    u = mean + log_std.exp() * noise
    torch.testing.assert_close(action, torch.tanh(u))
    torch.testing.assert_close(log_prob, pi.log_prob(u))
    assert log_prob.shape == (1,)
    (action.sum() + log_prob.sum()).backward()
    assert mean.grad is not None
    assert log_std.grad is not None
    assert mean.grad.abs().min() > 0
    assert log_std.grad.abs().min() > 0


def test_sample_mode_and_generator() -> None:
    pi = TanhGaussian(torch.full((1000, 2), 0.4), torch.full((1000, 2), 1.0))
    torch.testing.assert_close(pi.mode(), torch.tanh(torch.full((1000, 2), 0.4)))
    a = pi.sample(torch.Generator().manual_seed(0))
    b = pi.sample(torch.Generator().manual_seed(0))
    c = pi.sample(torch.Generator().manual_seed(1))
    assert torch.equal(a, b)
    assert not torch.equal(a, c)
    assert a.abs().max() <= 1.0
    rs, _ = pi.rsample(torch.Generator().manual_seed(0))
    torch.testing.assert_close(rs, a)


def test_head_clamps_log_std_and_starts_near_unit_std() -> None:
    torch.manual_seed(0)
    head = TanhGaussianHead(8, 3)
    pi = head(torch.randn(16, 8))
    assert pi.mean.shape == pi.log_std.shape == (16, 3)
    assert pi.log_std.abs().max() < 0.05  # std ≈ 1 at initialisation
    with torch.no_grad():
        head.linear.bias[3:] = torch.tensor([-100.0, 0.0, 100.0])
    log_std = head(torch.zeros(1, 8)).log_std
    assert log_std.tolist() == [[LOG_STD_MIN, pytest.approx(0.0, abs=1e-3), LOG_STD_MAX]]


def test_head_keeps_float32_under_bf16_autocast() -> None:
    head = TanhGaussianHead(8, 3)
    with torch.autocast("cpu", dtype=torch.bfloat16):
        pi = head(torch.randn(4, 8))
    assert pi.mean.dtype == pi.log_std.dtype == torch.float32  # log-prob math stays float32


def test_policy_shapes() -> None:
    policy = TanhGaussianPolicy(5, 2, (7, 7))
    pi = policy(torch.zeros(4, 5))
    assert pi.mean.shape == (4, 2)
