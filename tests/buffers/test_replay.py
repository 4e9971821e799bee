"""ReplayBuffer: add/sample layouts and dtypes, ring semantics, copying, seeding, bad input."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from gymnasium import spaces
from hypothesis import given, settings
from hypothesis import strategies as st

from rtrl.buffers import Batch, ReplayBuffer
from rtrl.buffers.replay import BEGIN
from tests.buffers.conftest import add_episode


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
    assert dict(batch.extras) == {}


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
    # 5 slots of one 90-byte image, 2 action floats, a reward float and 3 one-byte flags.
    assert ReplayBuffer.estimate_bytes(image_space, action_space, 4) == 5 * (90 + 3 * 4 + 3)


def test_each_observation_of_an_episode_is_stored_once(obs_space, action_space):
    buffer = ReplayBuffer(obs_space, action_space, capacity=50)
    observations = add_episode(buffer, start=0, length=20, end="truncated")
    assert (len(buffer), buffer.slots_used) == (20, 21)
    stored = buffer.contents()
    np.testing.assert_array_equal(stored["obs"], observations[:-1])
    np.testing.assert_array_equal(stored["next_obs"], observations[1:])
    assert stored["truncated"].tolist() == [False] * 19 + [True]
    assert not stored["terminated"].any()


def test_a_final_observation_stays_apart_from_the_next_reset(obs_space, action_space):
    buffer = ReplayBuffer(obs_space, action_space, capacity=50)
    first = add_episode(buffer, start=0, length=3, end="terminated")
    second = add_episode(buffer, start=100, length=4, end="truncated")
    # 4 + 5 observations, one slot each; the final one of each episode holds no transition.
    assert (len(buffer), buffer.slots_used) == (7, 9)
    batch = buffer.sample(500)
    obs, next_obs = batch.obs[:, 0], batch.next_obs[:, 0]
    assert set(obs.tolist()) == set(first[:-1, 0].tolist()) | set(second[:-1, 0].tolist())
    # next_obs is always the same episode's next observation, the real final one included
    assert torch.equal(next_obs, obs + 1)
    assert torch.equal(batch.terminated, (obs == 2).float())
    assert torch.equal(batch.truncated, (obs == 103).float())


def test_float64_observations_of_an_episode_share_slots_as_stored(obs_space, action_space):
    buffer = ReplayBuffer(obs_space, action_space, capacity=10)
    x = np.full(3, 0.1)  # float64: 0.1 is not a float32, its stored copy is
    for t in range(3):
        buffer.add(x + t, np.zeros(2), 0.0, x + t + 1, False, False)
    assert (len(buffer), buffer.slots_used) == (3, 4)


def test_a_final_observation_equal_to_the_reset_one_is_shared(obs_space, action_space):
    buffer = ReplayBuffer(obs_space, action_space, capacity=10)
    x = np.zeros(3, np.float32)
    buffer.add(x, np.zeros(2), 1.0, x + 1, True, False)
    buffer.add(x + 1, np.zeros(2), 2.0, x + 2, False, False)  # reset to the final observation
    assert (len(buffer), buffer.slots_used) == (2, 3)
    assert buffer.contents()["terminated"].tolist() == [True, False]


def test_wrap_around_keeps_the_newest_transitions_that_fit(obs_space, action_space, fill, ids_of):
    buffer = ReplayBuffer(obs_space, action_space, capacity=5)
    fill(buffer, range(12))  # unrelated transitions: two of the six slots each
    assert len(buffer) == 3
    assert set(ids_of(buffer.sample(400)).tolist()) == {9.0, 10.0, 11.0}
    fill(buffer, range(12, 14))
    assert set(ids_of(buffer.sample(400)).tolist()) == {11.0, 12.0, 13.0}


def test_an_unbroken_stream_fills_the_capacity_and_overwrites_the_oldest(obs_space, action_space):
    buffer = ReplayBuffer(obs_space, action_space, capacity=5)
    add_episode(buffer, start=0, length=5, end=None)
    assert len(buffer) == 5
    assert set(buffer.sample(300).obs[:, 0].tolist()) == {0.0, 1.0, 2.0, 3.0, 4.0}
    x = np.full(3, 5.0, np.float32)
    buffer.add(x, np.zeros(2), 0.0, x + 1, False, False)
    assert len(buffer) == 5
    batch = buffer.sample(300)
    assert set(batch.obs[:, 0].tolist()) == {1.0, 2.0, 3.0, 4.0, 5.0}
    assert torch.equal(batch.next_obs, batch.obs + 1)  # never the overwritten slot


def test_sampling_is_uniform_over_transitions(obs_space, action_space):
    buffer = ReplayBuffer(obs_space, action_space, capacity=6)
    add_episode(buffer, start=0, length=1, end="terminated")  # 2 slots, 1 transition
    add_episode(buffer, start=10, length=3, end="terminated")  # 4 slots, 3 transitions
    assert len(buffer) == 4  # slots 0..5 + the final one: the first episode is kept
    ids = buffer.sample(40_000).obs[:, 0].long()
    counts = torch.bincount(ids, minlength=13)[[0, 10, 11, 12]]
    # Binomial(40 000, 1/4): std ≈ 87; a sampler that favoured slots next to final ones fails.
    assert torch.all((counts - 10_000).abs() < 600), counts
    repeats = [len(set(buffer.sample(4).obs[:, 0].tolist())) < 4 for _ in range(20)]
    assert sum(repeats) >= 10  # with replacement (P ≈ 0.91 each); without: never


def test_extra_columns_are_stored_and_sampled(obs_space, action_space):
    extras = {"on_time": ((), bool), "applied": ((2,), np.float32), "age": ((), np.int64)}
    buffer = ReplayBuffer(obs_space, action_space, capacity=20, extras=extras)
    for t in range(10):
        x = np.full(3, t, np.float32)
        values = {"on_time": t % 3 != 0, "applied": np.array([t, -t]), "age": 7 * t}
        buffer.add(x, np.zeros(2), float(t), x + 1, False, False, extras=values)
    batch = buffer.sample(200)
    t = batch.obs[:, 0]
    assert batch.extras["on_time"].dtype == torch.bool
    assert torch.equal(batch.extras["on_time"], t.long() % 3 != 0)
    assert torch.equal(batch.extras["applied"], torch.stack([t, -t], dim=1))
    assert torch.equal(batch.extras["age"], 7 * t.long())
    assert "extras=['on_time', 'applied', 'age']" in repr(buffer)


def test_extra_columns_are_checked(obs_space, action_space):
    with pytest.raises(ValueError, match="extra column 'x' must be declared as"):
        ReplayBuffer(obs_space, action_space, capacity=2, extras={"x": "bool"})
    buffer = ReplayBuffer(obs_space, action_space, capacity=2, extras={"late": ((), bool)})
    x = np.zeros(3)
    with pytest.raises(ValueError, match=r"exactly the declared columns \['late'\], got \[\]"):
        buffer.add(x, np.zeros(2), 0.0, x, False, False)
    with pytest.raises(ValueError, match=r"got \['late', 'other'\]"):
        buffer.add(x, np.zeros(2), 0.0, x, False, False, extras={"late": True, "other": 1})
    with pytest.raises(ValueError, match=r"extras\['late'\] has shape \(2,\)"):
        buffer.add(x, np.zeros(2), 0.0, x, False, False, extras={"late": [True, False]})
    assert len(buffer) == 0


def test_dict_observations_keep_native_layouts():
    obs_space = spaces.Dict(
        {
            "pixels": spaces.Box(0, 255, (4, 4, 1), np.uint8),
            "velocity": spaces.Box(-1.0, 1.0, (2,), np.float64),
            "turn": spaces.Discrete(2),
        }
    )
    buffer = ReplayBuffer(obs_space, spaces.Box(-1.0, 1.0, (2,)), capacity=3)
    obs = {"pixels": np.full((4, 4, 1), 9, np.uint8), "velocity": np.array([0.5, -0.5]), "turn": 1}
    next_obs = {"pixels": np.zeros((4, 4, 1), np.uint8), "velocity": np.ones(2), "turn": 0}
    buffer.add(obs, np.array([0.5, -0.5]), 1.0, next_obs, False, False)
    buffer.add(next_obs, np.array([0.5, -0.5]), 1.0, obs, False, False)  # shares a slot
    assert (len(buffer), buffer.slots_used) == (2, 3)
    batch = buffer.sample(50)
    assert isinstance(batch.obs, dict)
    assert isinstance(batch.next_obs, dict)
    assert list(batch.obs) == list(obs_space.spaces)
    assert batch.obs["pixels"].dtype == torch.uint8
    assert batch.obs["pixels"].shape == (50, 4, 4, 1)
    assert batch.obs["velocity"].dtype == torch.float64
    assert batch.obs["turn"].dtype == torch.int64
    assert batch.obs["turn"].shape == (50,)
    assert torch.equal(batch.next_obs["turn"], 1 - batch.obs["turn"])
    first = batch.obs["turn"] == 1
    assert torch.equal(
        batch.next_obs["pixels"][first], torch.zeros(int(first.sum()), 4, 4, 1).byte()
    )
    assert int(batch.next_obs["pixels"][~first].min()) == 9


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
    buffer = ReplayBuffer(obs_space, action_space, capacity=5, seed=1)
    fill(buffer, range(3))
    first = buffer.sample(16)
    kept = first.map(torch.clone)
    second = buffer.sample(16)
    fill(buffer, range(3, 6))  # overwrites every slot
    buffer.sample(16)
    assert all(torch.equal(a, b) for a, b in zip(first[:6], kept[:6], strict=True))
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


def test_clear_forgets_everything(obs_space, action_space, fill):
    buffer = ReplayBuffer(obs_space, action_space, capacity=4)
    fill(buffer, range(3))
    buffer.clear()
    assert (len(buffer), buffer.slots_used, buffer.added) == (0, 0, 0)
    with pytest.raises(ValueError, match="empty ReplayBuffer"):
        buffer.sample(1)
    fill(buffer, range(7, 8))
    assert buffer.sample(3).obs[:, 0].tolist() == [7.0] * 3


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
    assert (len(buffer), buffer.added) == (0, 0)


def test_add_refuses_bad_dict_observations_and_float_images(action_space):
    obs_space = spaces.Dict({"img": spaces.Box(0, 255, (2, 2), np.uint8)})
    buffer = ReplayBuffer(obs_space, action_space, capacity=2)
    good = {"img": np.zeros((2, 2), np.uint8)}
    with pytest.raises(ValueError, match=r"next_obs must be a dict with keys \['img'\]"):
        buffer.add(good, np.zeros(2), 0.0, {"img": good["img"], "extra": 1}, False, False)
    float_image = r"obs\['img'\] has dtype float64, cannot store it as uint8"
    with pytest.raises(ValueError, match=float_image):
        buffer.add({"img": np.full((2, 2), 0.5)}, np.zeros(2), 0.0, good, False, False)
    assert (len(buffer), buffer.added) == (0, 0)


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
    extras = {"on_time": ((), bool)}
    buffer = ReplayBuffer(obs_space, action_space, capacity=8, device="cuda", extras=extras)
    x = np.zeros(3, np.float32)
    buffer.add(x, np.zeros(2), 0.25, x + 0.5, True, False, extras={"on_time": True})
    batch = buffer.sample(64)
    assert all(tensor.device.type == "cuda" for tensor in batch[:6])
    assert batch.extras["on_time"].device.type == "cuda"
    assert ids_of(batch.map(torch.Tensor.cpu)).tolist() == [0.0] * 64


@settings(max_examples=60, deadline=None)
@given(
    capacity=st.integers(1, 9),
    steps=st.lists(
        st.tuples(
            st.booleans(),  # the transition continues the previous one
            st.sampled_from([(False, False), (True, False), (False, True)]),  # its end
        ),
        min_size=1,
        max_size=40,
    ),
)
def test_the_buffer_holds_the_newest_transitions_whose_slots_fit(capacity, steps):
    # Reference model: a growing list of [observation, transition leaving it] slots; a
    # transition shares the newest slot when its obs equals that slot's observation.
    buffer = ReplayBuffer(
        spaces.Box(-1e6, 1e6, (1,), np.float32), spaces.Box(-1.0, 1.0, (1,)), capacity
    )
    slots: list[list] = []
    obs, fresh = 0.0, 1000.0
    for k, (continues, (terminated, truncated)) in enumerate(steps):
        if not continues or not slots:
            obs, fresh = fresh, fresh + 1000.0  # an observation never seen before
        next_obs = obs + 1.0
        buffer.add([obs], [k / 100], float(k), [next_obs], terminated, truncated)
        if not slots or slots[-1][0] != obs:
            slots.append([obs, None])
        slots[-1][1] = (obs, k / 100, float(k), next_obs, terminated, truncated)
        slots.append([next_obs, None])
        obs = next_obs
    held = [t for _, t in slots[-(capacity + 1) :] if t is not None]
    stored = buffer.contents()
    got = list(
        zip(
            stored["obs"][:, 0].tolist(),
            stored["action"][:, 0].tolist(),
            stored["reward"].tolist(),
            stored["next_obs"][:, 0].tolist(),
            stored["terminated"].tolist(),
            stored["truncated"].tolist(),
            strict=True,
        )
    )
    assert got == [(o, pytest.approx(a), r, n, te, tr) for o, a, r, n, te, tr in held]
    assert (len(buffer), buffer.slots_used) == (len(held), min(len(slots), capacity + 1))
    batch = buffer.sample(64)
    pairs = set(zip(batch.obs[:, 0].tolist(), batch.next_obs[:, 0].tolist(), strict=True))
    assert pairs <= {(o, n) for o, _, _, n, _, _ in held}


def test_a_reader_gives_up_on_a_writer_that_keeps_overwriting_its_rows(
    obs_space, action_space, fill
):
    buffer = ReplayBuffer(obs_space, action_space, capacity=4)
    fill(buffer, range(2))
    buffer._counters[BEGIN] = 10**9  # as if the writer were always a lap ahead of the gather
    with pytest.raises(RuntimeError, match="overwrote the rows being sampled 1000 times"):
        buffer.sample(2)
