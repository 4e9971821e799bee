"""Pop-Art: exact running statistics, output preservation, clamping, target following."""

from __future__ import annotations

import io

import numpy as np
import pytest
import torch
from torch import nn

from rtrl.nn import EnsembleLinear, IdentityNormalizer, PopArt


def _batches(n: int, seed: int = 0) -> list[torch.Tensor]:
    """Value-like targets whose scale drifts over 10^0 … 10^3 (as returns do)."""
    rng = np.random.default_rng(seed)
    return [torch.from_numpy(rng.normal(10.0 * i, 3.0 + 50.0 * i, 32)).float() for i in range(n)]


def test_statistics_are_exact_running_moments_while_step_is_one_over_n() -> None:
    popart = PopArt(beta=3e-4)
    seen: list[np.ndarray] = []
    for y in _batches(20):
        popart.update_(y)
        seen.append(y.numpy().astype(np.float64))
        all_y = np.concatenate(seen)
        assert popart.mean.item() == pytest.approx(all_y.mean(), rel=1e-5)
        assert popart.mean_square.item() == pytest.approx((all_y**2).mean(), rel=1e-5)
        assert popart.std.item() == pytest.approx(all_y.std(), rel=1e-4)
    assert popart.updates == 20


def test_step_size_floor_turns_into_an_ema() -> None:
    popart = PopArt(beta=0.25)  # 1/(n+1) >= 0.25 for the first 4 updates only
    batches = _batches(7)
    for y in batches[:4]:
        popart.update_(y)
    all_y = torch.cat(batches[:4]).double()
    assert popart.mean.item() == pytest.approx(all_y.mean().item(), rel=1e-5)
    mean, mean_square = all_y.mean().item(), all_y.square().mean().item()
    for y in batches[4:]:
        popart.update_(y)
        mean = 0.75 * mean + 0.25 * y.double().mean().item()
        mean_square = 0.75 * mean_square + 0.25 * y.double().square().mean().item()
    assert popart.mean.item() == pytest.approx(mean, rel=1e-5)
    assert popart.std.item() == pytest.approx(np.sqrt(mean_square - mean**2), rel=1e-4)


@pytest.mark.parametrize("ensemble", [False, True])
def test_outputs_preserved_once_rescaling_is_on(ensemble: bool) -> None:
    torch.manual_seed(0)
    popart = PopArt(beta=3e-4, start_rescale=8)
    layer: nn.Linear | EnsembleLinear = EnsembleLinear(2, 6, 1) if ensemble else nn.Linear(6, 1)
    h = torch.randn(2, 16, 6) if ensemble else torch.randn(16, 6)
    for i, y in enumerate(_batches(30)):
        before_w = layer.weight.detach().clone()
        before = popart.unnormalize(layer(h)).detach()
        popart.update_(y, [layer])
        after = popart.unnormalize(layer(h)).detach()
        if i < 8:  # the first 8 updates only move the statistics
            assert torch.equal(layer.weight, before_w)
        else:
            torch.testing.assert_close(after, before, rtol=1e-5, atol=1e-5 * before.abs().max())
    assert popart.std.item() > 100  # the test did exercise a large rescale


def test_normalize_inverts_unnormalize() -> None:
    popart = PopArt()
    popart.update_(torch.tensor([100.0, 300.0, 500.0]))
    x = torch.tensor([-3.0, 0.0, 2.5])
    torch.testing.assert_close(popart.normalize(popart.unnormalize(x)), x)
    torch.testing.assert_close(popart.normalize(torch.tensor(300.0)), torch.tensor(0.0))


def test_sigma_is_clamped_and_finite_for_constant_targets() -> None:
    popart = PopArt()
    for _ in range(3):
        popart.update_(torch.full((8,), 1234.5))
    assert popart.std.item() == pytest.approx(1e-4)
    huge = PopArt()
    huge.update_(torch.tensor([-1e7, 1e7]))
    assert huge.std.item() == pytest.approx(1e6)


def test_follow_is_polyak_on_mean_square_and_std() -> None:
    online, target = PopArt(), PopArt()
    online.update_(torch.tensor([2.0, 6.0]))  # mean 4, mean_square 20, std 2
    target.follow_(online, 0.1)
    assert target.mean.item() == pytest.approx(0.9 * 0.0 + 0.1 * 4.0)
    assert target.mean_square.item() == pytest.approx(0.9 * 1.0 + 0.1 * 20.0)
    assert target.std.item() == pytest.approx(0.9 * 1.0 + 0.1 * 2.0)


def test_metrics_name_mu_and_sigma_and_stay_valid_after_updates() -> None:
    popart = PopArt()
    popart.update_(torch.tensor([2.0, 6.0]))  # mean 4, std 2
    metrics = popart.metrics()
    assert metrics == {"train/popart_mu": popart.mean, "train/popart_sigma": popart.std}
    assert (metrics["train/popart_mu"].item(), metrics["train/popart_sigma"].item()) == (4.0, 2.0)
    popart.update_(torch.tensor([100.0, 300.0]))
    # a metric returned earlier still holds its value (no in-place update of the statistics)
    assert (metrics["train/popart_mu"].item(), metrics["train/popart_sigma"].item()) == (4.0, 2.0)


def test_state_dict_round_trip_keeps_counter() -> None:
    popart = PopArt()
    for y in _batches(9):
        popart.update_(y)
    buffer = io.BytesIO()
    torch.save(popart.state_dict(), buffer)
    buffer.seek(0)
    restored = PopArt()
    restored.load_state_dict(torch.load(buffer, weights_only=True))
    assert restored.updates == 9
    assert torch.equal(restored.std, popart.std)
    assert torch.equal(restored.mean, popart.mean)


def test_identity_normalizer() -> None:
    identity = IdentityNormalizer()
    x = torch.tensor([1.0, -2.0])
    identity.update_(x)
    assert identity.normalize(x) is x
    assert identity.unnormalize(x) is x
    assert identity.metrics() == {}
    assert identity.state_dict() == {}


def test_bad_beta() -> None:
    for bad in (0.0, 1.5):
        with pytest.raises(ValueError, match=f"beta must be in \\(0, 1\\], got {bad}"):
            PopArt(beta=bad)
    PopArt(beta=1.0).update_(torch.tensor([3.0]))  # β = 1: the statistics of the last batch
