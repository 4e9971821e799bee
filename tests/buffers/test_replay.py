"""ReplayBuffer: add/sample layouts and dtypes, ring semantics, copying, seeding, bad input."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from gymnasium import spaces

from rtrl.buffers import Batch, ReplayBuffer


def test_box_batch_shapes_and_dtypes(obs_space, action_space, fill):
    buffer = ReplayBuffer(obs_space, action_space, capacity=10)
    fill(buffer, range(4))
    batch = buffer.sample(8)
    assert isinstance(batch, Batch)
    expected = {
        "obs": ((8, 3), torch.float32),
        "action": ((8, 2), torch.float32),
        "reward": ((8,), torch.float32),
        "next_obs": ((8, 3), torch.float32),
        "terminated": ((8,), torch.float32),
        "truncated": ((8,), torch.float32),
    }
    for name, (shape, dtype) in expected.items():
        tensor = getattr(batch, name)
        assert tuple(tensor.shape) == shape, name
        assert tensor.dtype == dtype, name
        assert tensor.device.type == "cpu"
        assert tensor.is_contiguous(), name


def test_uint8_images_stay_uint8(action_space):
    image_space = spaces.Box(0, 255, (6, 5, 3), np.uint8)
    buffer = ReplayBuffer(image_space, action_space, capacity=4)
    image = np.full((6, 5, 3), 255, np.uint8)
    image[0, 0, 0] = 7
    buffer.add(image, np.zeros(2), 0.0, image // 5, False, False)
    batch = buffer.sample(2)
    assert batch.obs.dtype == torch.uint8
    assert batch.next_obs.dtype == torch.uint8
    assert torch.equal(batch.obs[1], torch.from_numpy(image))
    assert torch.equal(batch.next_obs[0], torch.from_numpy(image // 5))
    # Storage is uint8 too: 2 images of 90 bytes + 2 action floats + 3 scalar floats.
    assert ReplayBuffer.estimate_bytes(image_space, action_space, 4) == 4 * (2 * 90 + 5 * 4)


def test_dict_observations_keep_native_layouts():
    obs_space = spaces.Dict(
        {
            "pixels": spaces.Box(0, 255, (4, 4, 1), np.uint8),
            "action": spaces.Box(-1.0, 1.0, (2,), np.float64),
            "turn": spaces.Discrete(2),
        }
    )
    buffer = ReplayBuffer(obs_space, spaces.Box(-1.0, 1.0, (2,)), capacity=3)
    obs = {"pixels": np.full((4, 4, 1), 9, np.uint8), "action": np.array([0.5, -0.5]), "turn": 1}
    next_obs = {"pixels": np.zeros((4, 4, 1), np.uint8), "action": np.ones(2), "turn": 0}
    buffer.add(obs, np.array([0.5, -0.5]), 1.0, next_obs, False, False)
    batch = buffer.sample(5)
    assert isinstance(batch.obs, dict)
    assert isinstance(batch.next_obs, dict)
    assert list(batch.obs) == list(obs_space.spaces)
    assert batch.obs["pixels"].dtype == torch.uint8
    assert batch.obs["pixels"].shape == (5, 4, 4, 1)
    assert batch.obs["action"].dtype == torch.float64
    assert batch.obs["turn"].dtype == torch.int64
    assert batch.obs["turn"].shape == (5,)
    assert batch.obs["turn"].tolist() == [1] * 5
    assert batch.next_obs["turn"].tolist() == [0] * 5
    assert torch.equal(batch.next_obs["action"], torch.ones(5, 2, dtype=torch.float64))


def test_truncation_and_termination_are_stored_apart_with_the_real_final_obs(action_space):
    buffer = ReplayBuffer(spaces.Box(-10.0, 10.0, (1,), np.float32), action_space, capacity=8)
    flags = [(False, False), (True, False), (False, True), (True, True)]
    for i, (terminated, truncated) in enumerate(flags):
        # The final observation differs from any reset observation, so a loop that stored
        # the reset one instead would be caught here.
        buffer.add([i], np.zeros(2), 0.0, [i + 0.25], terminated, truncated)
    batch = buffer.sample(200)
    ids = batch.obs[:, 0].long()
    assert set(ids.tolist()) == {0, 1, 2, 3}
    assert torch.equal(batch.next_obs[:, 0], ids.float() + 0.25)
    assert torch.equal(batch.terminated, torch.tensor([flags[i][0] for i in ids]).float())
    assert torch.equal(batch.truncated, torch.tensor([flags[i][1] for i in ids]).float())


def test_samples_are_stored_transitions_only(obs_space, action_space, fill, ids_of):
    buffer = ReplayBuffer(obs_space, action_space, capacity=100)
    fill(buffer, range(3))
    assert len(buffer) == buffer.size == 3
    assert buffer.capacity == 100
    ids = ids_of(buffer.sample(300))
    assert set(ids.tolist()) == {0.0, 1.0, 2.0}


def test_wrap_around_overwrites_the_oldest(obs_space, action_space, fill, ids_of):
    buffer = ReplayBuffer(obs_space, action_space, capacity=5)
    fill(buffer, range(12))
    assert len(buffer) == 5
    assert set(ids_of(buffer.sample(400)).tolist()) == {7.0, 8.0, 9.0, 10.0, 11.0}
    fill(buffer, range(12, 14))
    assert set(ids_of(buffer.sample(400)).tolist()) == {9.0, 10.0, 11.0, 12.0, 13.0}


def test_sampling_is_uniform(obs_space, action_space, fill, ids_of):
    buffer = ReplayBuffer(obs_space, action_space, capacity=4)
    fill(buffer, range(6))  # wrapped: slots hold 4, 5, 2, 3
    counts = torch.bincount(ids_of(buffer.sample(40_000)).long(), minlength=6)[2:]
    # Binomial(40 000, 1/4): std ≈ 87, so ±600 fails only for a biased sampler.
    assert torch.all((counts - 10_000).abs() < 600), counts
    # with replacement: 4 draws from 4 slots repeat one with probability 1 − 4!/4⁴ ≈ 0.91
    repeats = [len(set(ids_of(buffer.sample(4)).tolist())) < 4 for _ in range(20)]
    assert sum(repeats) >= 10  # without replacement: never


def test_add_copies_caller_arrays(action_space):
    obs_space = spaces.Dict({"x": spaces.Box(-9.0, 9.0, (2,), np.float32)})
    buffer = ReplayBuffer(obs_space, action_space, capacity=2)
    obs, next_obs, action = {"x": np.ones(2, np.float32)}, {"x": np.ones(2, np.float32)}, np.ones(2)
    buffer.add(obs, action, 1.0, next_obs, False, False)
    obs["x"][:] = 5.0
    next_obs["x"] += 3.0
    action *= 7.0
    batch = buffer.sample(3)
    assert torch.equal(batch.obs["x"], torch.ones(3, 2))
    assert torch.equal(batch.next_obs["x"], torch.ones(3, 2))
    assert torch.equal(batch.action, torch.ones(3, 2))


def test_batches_are_fresh_and_never_alias(obs_space, action_space, fill):
    buffer = ReplayBuffer(obs_space, action_space, capacity=3, seed=1)
    fill(buffer, range(3))
    first = buffer.sample(16)
    kept = [tensor.clone() for tensor in first]
    second = buffer.sample(16)
    fill(buffer, range(3, 6))  # overwrites every slot
    buffer.sample(16)
    assert all(torch.equal(a, b) for a, b in zip(first, kept, strict=True))
    assert not torch.equal(first.obs, second.obs)
    first.obs.add_(100.0)  # writing into a batch must not reach the storage
    assert buffer.sample(64).obs.max() < 6


def test_same_seed_same_samples(obs_space, action_space, fill):
    def draws(seed: int) -> list[torch.Tensor]:
        buffer = ReplayBuffer(obs_space, action_space, capacity=50, seed=seed)
        fill(buffer, range(50))
        return [buffer.sample(32).obs for _ in range(3)]

    assert all(torch.equal(a, b) for a, b in zip(draws(3), draws(3), strict=True))
    assert not torch.equal(draws(3)[0], draws(4)[0])


def test_actions_are_flattened(obs_space):
    buffer = ReplayBuffer(obs_space, spaces.Box(-1.0, 1.0, (2, 3)), capacity=4)
    action = np.arange(6.0).reshape(2, 3)
    buffer.add(np.zeros(3), action, 0.0, np.zeros(3), False, False)
    buffer.add(np.zeros(3), action.reshape(6), 0.0, np.zeros(3), False, False)
    batch = buffer.sample(4)
    assert batch.action.shape == (4, 6)
    assert torch.equal(batch.action, torch.arange(6.0).expand(4, 6))


@pytest.mark.parametrize(
    ("obs", "action", "match"),
    [
        (np.zeros(4), np.zeros(2), r"obs has shape \(4,\), expected \(3,\)"),
        (np.zeros(3), np.zeros(3), r"action has shape \(3,\)"),
        (np.zeros(3), np.zeros((1, 2)), r"action has shape \(1, 2\), expected \(2,\) or \(2,\)"),
        (0.0, np.zeros(2), r"obs has shape \(\), expected \(3,\)"),
    ],
)
def test_add_refuses_wrong_shapes_and_writes_nothing(obs_space, action_space, obs, action, match):
    buffer = ReplayBuffer(obs_space, action_space, capacity=2)
    with pytest.raises(ValueError, match=match):
        buffer.add(obs, action, 0.0, np.zeros(3), False, False)
    assert len(buffer) == 0


def test_add_refuses_bad_dict_observations_and_float_images(action_space):
    obs_space = spaces.Dict({"img": spaces.Box(0, 255, (2, 2), np.uint8)})
    buffer = ReplayBuffer(obs_space, action_space, capacity=2)
    good = {"img": np.zeros((2, 2), np.uint8)}
    with pytest.raises(ValueError, match=r"next_obs must be a dict with keys \['img'\]"):
        buffer.add(good, np.zeros(2), 0.0, {"img": good["img"], "extra": 1}, False, False)
    float_image = r"obs\['img'\] has dtype float64, cannot store it as uint8"
    with pytest.raises(ValueError, match=float_image):
        buffer.add({"img": np.full((2, 2), 0.5)}, np.zeros(2), 0.0, good, False, False)
    assert len(buffer) == 0


def test_sample_refuses_empty_buffer_and_bad_batch_size(obs_space, action_space, fill):
    buffer = ReplayBuffer(obs_space, action_space, capacity=2)
    with pytest.raises(ValueError, match="empty ReplayBuffer"):
        buffer.sample(1)
    fill(buffer, range(1))
    for bad in (0, -3, 2.0):
        with pytest.raises(ValueError, match=f"batch_size must be a positive int, got {bad!r}"):
            buffer.sample(bad)


@pytest.mark.parametrize("capacity", [0, -5, 1e6, 2.5, True, "100", None])
def test_bad_capacity_is_refused(obs_space, action_space, capacity):
    with pytest.raises(ValueError, match=f"capacity must be a positive int, got {capacity!r}"):
        ReplayBuffer(obs_space, action_space, capacity)


def test_numpy_integer_capacity_is_accepted(obs_space, action_space):
    assert ReplayBuffer(obs_space, action_space, np.int64(7)).capacity == 7


@pytest.mark.gpu
@pytest.mark.skipif(not torch.cuda.is_available(), reason="needs CUDA")
def test_batches_land_on_the_device(obs_space, action_space, fill, ids_of):
    buffer = ReplayBuffer(obs_space, action_space, capacity=8, device="cuda")
    fill(buffer, range(8))
    batch = buffer.sample(64)
    assert all(tensor.device.type == "cuda" for tensor in batch)
    ids_of(Batch(*(tensor.cpu() for tensor in batch)))
