"""The paper's conv networks (rtrl.nn.conv)."""

from __future__ import annotations

import pytest
import torch

from rtrl.nn.conv import (
    CHANNELS,
    KERNELS,
    STRIDES,
    EnsembleEncoder,
    PixelEncoder,
    PixelInput,
    conv_output_shape,
)

PIXELS = PixelInput("image", (64, 64), ("velocity", "action"), (1, 2))


def obs(batch: int, image: torch.Tensor | None = None) -> dict[str, torch.Tensor]:
    g = torch.Generator().manual_seed(0)
    return {
        "image": torch.randint(0, 256, (batch, 64, 64), generator=g, dtype=torch.uint8)
        if image is None
        else image,
        "velocity": torch.randn(batch, 1, generator=g),
        "action": torch.randn(batch, 2, generator=g),
    }


def test_the_paper_architecture() -> None:
    assert (KERNELS, STRIDES, CHANNELS) == ((8, 4, 4, 4), (2, 2, 2, 1), (64, 64, 128, 128))
    encoder = PixelEncoder(PIXELS, (512, 512))
    convs = [m for m in encoder.convs if isinstance(m, torch.nn.Conv2d)]
    assert [c.kernel_size for c in convs] == [(8, 8), (4, 4), (4, 4), (4, 4)]
    assert [c.stride for c in convs] == [(2, 2), (2, 2), (2, 2), (1, 1)]
    assert [c.out_channels for c in convs] == [64, 64, 128, 128]
    assert [c.in_channels for c in convs] == [1, 64, 64, 128]
    # the vector parts join the conv features before the two 512-unit layers
    assert [(fc.in_features, fc.out_features) for fc in encoder.fc] == [
        (128 * 2 * 2 + 3, 512),
        (512, 512),
    ]


@pytest.mark.parametrize(
    ("size", "expected"),
    [((84, 96), (128, 5, 6)), ((64, 64), (128, 2, 2)), ((50, 50), (128, 1, 1))],
)
def test_conv_output_shape(size: tuple[int, int], expected: tuple[int, int, int]) -> None:
    assert conv_output_shape(*size) == expected
    convs = PixelEncoder(PixelInput("image", size, (), ()), (8,)).convs
    image = torch.zeros(2, 1, *size)
    assert tuple(convs(image).shape) == (2, *expected)


def test_too_small_an_image_is_refused() -> None:
    with pytest.raises(ValueError, match="too small"):
        conv_output_shape(49, 64)


def test_images_are_scaled_into_half_unit_range() -> None:
    image = torch.tensor([[[0, 255], [51, 204]]], dtype=torch.uint8)
    pixels = PixelInput("image", (2, 2), (), ())
    scaled = pixels.image({"image": image})
    assert scaled.shape == (1, 1, 2, 2)
    torch.testing.assert_close(scaled[0, 0], torch.tensor([[-0.5, 0.5], [-0.3, 0.3]]))
    rgb = PixelInput("image", (2, 2, 3), (), ())
    colour = torch.arange(12, dtype=torch.uint8).reshape(1, 2, 2, 3)
    assert torch.equal(rgb.image({"image": colour})[0, 2], colour[0, :, :, 2] / 255.0 - 0.5)


def test_encoder_output_and_vector_parts() -> None:
    encoder = PixelEncoder(PIXELS, (32, 16))
    x = obs(3)
    out = encoder(x)
    assert out.shape == (3, 16)
    changed = dict(x, velocity=x["velocity"] + 1.0)
    assert not torch.equal(encoder(changed), out)  # velocity reaches the output
    assert torch.equal(PIXELS.vector(x), torch.cat([x["velocity"], x["action"]], -1))


def test_ensemble_members_and_frozen_gradients() -> None:
    ensemble = EnsembleEncoder(2, PIXELS, (16,), extra_dim=2)
    x = obs(4)
    extra = torch.randn(4, 2, requires_grad=True)
    out = ensemble(x, extra)
    assert out.shape == (2, 4, 16)
    torch.testing.assert_close(out[1], ensemble.members[1](x, extra))
    assert not torch.allclose(out[0], out[1])  # independently initialised members
    frozen = ensemble(x, extra, frozen=True)
    torch.testing.assert_close(frozen, out)
    frozen.sum().backward()
    assert extra.grad is not None
    assert float(extra.grad.abs().sum()) > 0
    assert all(p.grad is None for p in ensemble.parameters())


def test_frozen_gradient_reaches_the_vector_parts_of_the_observation() -> None:
    """RTAC's route: ã enters as obs["action"], a vector part, not as ``extra``."""
    ensemble = EnsembleEncoder(2, PIXELS, (16,))
    x = obs(4)
    action = x["action"].clone().requires_grad_(True)
    out = ensemble({**x, "action": action}, frozen=True)
    out.sum().backward()
    assert action.grad is not None
    assert float(action.grad.abs().sum()) > 0
    assert all(p.grad is None for p in ensemble.parameters())
