"""ReplayBuffer.save/load: exact resume, partial buffers, corrupt files, mismatches, old files."""

from __future__ import annotations

import json
import zipfile
from pathlib import Path

import numpy as np
import pytest
import torch
from gymnasium import spaces

from rtrl.buffers import Batch, ReplayBuffer
from tests.buffers.conftest import add_episode

LEGACY = Path(__file__).parent / "data" / "legacy-v1.npz"


def same_batches(a: ReplayBuffer, b: ReplayBuffer, n: int = 3) -> bool:
    return all(equal_batches(a.sample(16), b.sample(16)) for _ in range(n))


def equal_batches(x: Batch, y: Batch) -> bool:
    """Every tensor equal (Dict observations and extras included)."""
    flat_x, flat_y = [], []
    x.map(lambda t: flat_x.append(t) or t)
    y.map(lambda t: flat_y.append(t) or t)
    return len(flat_x) == len(flat_y) and all(map(torch.equal, flat_x, flat_y))


def test_round_trip_continues_identically(obs_space, action_space, fill, tmp_path):
    original = ReplayBuffer(obs_space, action_space, capacity=7, seed=5)
    fill(original, range(10))  # wrapped
    add_episode(original, start=50, length=3)
    original.sample(4)  # advance the generator: its state, not the seed, must be restored
    original.save(tmp_path / "buffer.npz")
    resumed = ReplayBuffer(obs_space, action_space, capacity=7, seed=99)
    resumed.load(tmp_path / "buffer.npz")
    assert len(resumed) == len(original) == 5  # 2 + 2 + 4 of the 8 slots
    assert same_batches(original, resumed)
    fill(original, range(10, 13))  # same slots overwritten in both
    fill(resumed, range(10, 13))
    assert same_batches(original, resumed)


def test_partial_buffer_saves_only_its_transitions(obs_space, action_space, fill, ids_of, tmp_path):
    buffer = ReplayBuffer(obs_space, action_space, capacity=100_000)
    fill(buffer, range(3))
    path = tmp_path / "partial.npz"
    buffer.save(path)
    assert path.stat().st_size < 10_000  # 100 000 slots would take 2.7 MB
    resumed = ReplayBuffer(obs_space, action_space, capacity=100_000)
    resumed.load(path)
    assert len(resumed) == 3
    assert set(ids_of(resumed.sample(100)).tolist()) == {0.0, 1.0, 2.0}
    fill(resumed, range(3, 5))  # continues after slot 6
    assert set(ids_of(resumed.sample(200)).tolist()) == {0.0, 1.0, 2.0, 3.0, 4.0}


def test_empty_buffer_round_trip(obs_space, action_space, tmp_path):
    ReplayBuffer(obs_space, action_space, capacity=4).save(tmp_path / "empty.npz")
    buffer = ReplayBuffer(obs_space, action_space, capacity=4)
    buffer.load(tmp_path / "empty.npz")
    assert len(buffer) == 0


def test_dict_uint8_round_trip_at_exact_path(action_space, tmp_path):
    obs_space = spaces.Dict(
        {"a/b": spaces.Box(0, 255, (2, 2), np.uint8), "n": spaces.Discrete(3)}
    )  # a key that is no valid archive member name
    buffer = ReplayBuffer(obs_space, action_space, capacity=2)
    obs = {"a/b": np.full((2, 2), 200, np.uint8), "n": 2}
    buffer.add(obs, np.zeros(2), 1.0, obs, False, False)
    buffer.save(tmp_path / "ckpt.bin")
    assert [p.name for p in tmp_path.iterdir()] == ["ckpt.bin"]  # no ".npz" appended
    resumed = ReplayBuffer(obs_space, action_space, capacity=2)
    resumed.load(tmp_path / "ckpt.bin")
    batch = resumed.sample(2)
    assert batch.obs["a/b"].dtype == torch.uint8
    assert int(batch.obs["a/b"].min()) == 200
    assert batch.obs["n"].tolist() == [2, 2]


@pytest.fixture
def saved(obs_space, action_space, fill, tmp_path):
    buffer = ReplayBuffer(obs_space, action_space, capacity=8)
    fill(buffer, range(5))
    path = tmp_path / "buffer.npz"
    buffer.save(path)
    return path


@pytest.mark.parametrize(
    "damage",
    [
        lambda data: data[: len(data) // 2],  # truncated write
        lambda data: b"",
        lambda data: b"not a replay buffer at all",
        lambda data: data[:100] + bytes(len(data) - 100),  # zeroed contents
    ],
)
def test_corrupt_files_name_the_path(obs_space, action_space, fill, saved, damage):
    saved.write_bytes(damage(saved.read_bytes()))
    buffer = ReplayBuffer(obs_space, action_space, capacity=8)
    fill(buffer, range(2))
    with pytest.raises(ValueError, match="not a valid replay buffer file") as error:
        buffer.load(saved)
    assert str(saved) in str(error.value)


def rewrite(path, edit) -> None:
    """Rewrites the archive at ``path`` with ``edit(members)`` applied to its arrays."""
    with np.load(path) as file:
        members = {name: file[name] for name in file.files}
    edit(members)
    with open(path, "wb") as out:
        np.savez(out, **members)


def test_foreign_archives_and_bad_metadata_are_refused(obs_space, action_space, saved, tmp_path):
    buffer = ReplayBuffer(obs_space, action_space, capacity=8)
    np.save(tmp_path / "single.npy", np.zeros(3))
    with pytest.raises(ValueError, match=r"single array, not an \.npz"):
        buffer.load(tmp_path / "single.npy")
    np.savez(tmp_path / "other.npz", x=np.zeros(3))
    with pytest.raises(ValueError, match=r"other.npz: not a valid .* bad metadata"):
        buffer.load(tmp_path / "other.npz")
    rewrite(saved, lambda m: m.update(meta=np.array(json.dumps({"size": "5"}))))
    with pytest.raises(ValueError, match="bad metadata"):
        buffer.load(saved)


def edit_header(path, **changes) -> None:
    """Rewrites the JSON metadata of the archive at ``path`` with ``changes``."""

    def edit(members) -> None:
        header = json.loads(str(members["meta"][()]))
        members["meta"] = np.array(json.dumps({**header, **changes}))

    rewrite(path, edit)


@pytest.mark.parametrize(
    ("changes", "match"),
    [
        ({"head": 4}, "size 4 and head 4 are inconsistent"),  # 4 transitions need 5+ slots
        ({"size": 9, "head": 20}, "size 9 and head 20 are inconsistent"),  # capacity 8
        ({"size": 0}, "size 0 and head 10 are inconsistent"),
        ({"head": 11}, r"holds the slots range\(1, 10\), its head says range\(2, 11\)"),
        ({"format_version": 3}, r"format version 3 is not supported \(this version reads 2\)"),
        ({"head": "10"}, "bad metadata"),
    ],
)
def test_inconsistent_metadata_is_refused(obs_space, action_space, fill, saved, changes, match):
    edit_header(saved, **changes)
    buffer = ReplayBuffer(obs_space, action_space, capacity=8)
    fill(buffer, range(2))
    with pytest.raises(ValueError, match=match) as error:
        buffer.load(saved)
    assert str(saved) in str(error.value)
    assert (len(buffer), buffer.added) == (2, 4)


def test_damaged_rows_leave_the_buffer_empty(obs_space, action_space, fill, saved):
    rewrite(saved, lambda m: m.update({"1": m["1"][:2]}))  # action rows cut short
    buffer = ReplayBuffer(obs_space, action_space, capacity=8)
    fill(buffer, range(2))
    with pytest.raises(ValueError, match=r"field 'action' holds \(2, 2\)"):
        buffer.load(saved)
    assert len(buffer) == 0


@pytest.mark.parametrize(
    ("obs", "action", "capacity", "match"),
    [
        (spaces.Box(-1.0, 1.0, (3,)), spaces.Box(-1.0, 1.0, (2,)), 9, "saved with capacity 8"),
        (
            spaces.Box(-1.0, 1.0, (4,)),
            spaces.Box(-1.0, 1.0, (2,)),
            8,
            r"field 'obs' was saved with shape \(3,\).*stores shape \(4,\)",
        ),
        (
            spaces.Box(0, 255, (3,), np.uint8),
            spaces.Box(-1.0, 1.0, (2,)),
            8,
            r"dtype float32, this buffer stores shape \(3,\), dtype uint8",
        ),
        (
            spaces.Box(-1.0, 1.0, (3,)),
            spaces.Box(-1.0, 1.0, (5,)),
            8,
            r"field 'action' was saved with shape \(2,\)",
        ),
        (
            spaces.Dict({"x": spaces.Box(-1.0, 1.0, (3,))}),
            spaces.Box(-1.0, 1.0, (2,)),
            8,
            r"saved fields .* differ .*'obs.x'",
        ),
    ],
)
def test_mismatches_are_named_and_change_nothing(saved, obs, action, capacity, match):
    buffer = ReplayBuffer(obs, action, capacity=capacity)
    x = obs.sample()
    buffer.add(x, action.sample(), 0.0, x, False, False)
    with pytest.raises(ValueError, match=match) as error:
        buffer.load(saved)
    assert str(saved) in str(error.value)
    assert len(buffer) == 1


def test_missing_file(obs_space, action_space, tmp_path):
    with pytest.raises(FileNotFoundError):
        ReplayBuffer(obs_space, action_space, capacity=2).load(tmp_path / "missing.npz")


def test_file_is_an_uncompressed_npz(saved):
    with zipfile.ZipFile(saved) as archive:
        assert {info.compress_type for info in archive.infolist()} == {zipfile.ZIP_STORED}


def test_other_extra_columns_are_refused(obs_space, action_space, saved):
    buffer = ReplayBuffer(obs_space, action_space, capacity=8, extras={"on_time": ((), bool)})
    with pytest.raises(ValueError, match=r"differ .*'extra.on_time'.*other extra columns"):
        buffer.load(saved)


def test_extra_columns_round_trip(obs_space, action_space, tmp_path):
    extras = {"on_time": ((), bool), "applied": ((2,), np.float32)}
    buffer = ReplayBuffer(obs_space, action_space, capacity=8, extras=extras, seed=2)
    for t in range(5):
        x = np.full(3, t, np.float32)
        values = {"on_time": t % 2 == 0, "applied": np.array([t, t / 2])}
        buffer.add(x, np.zeros(2), 0.0, x + 1, False, False, extras=values)
    buffer.save(tmp_path / "b.npz")
    resumed = ReplayBuffer(obs_space, action_space, capacity=8, extras=extras)
    resumed.load(tmp_path / "b.npz")
    a, b = buffer.sample(20), resumed.sample(20)
    assert all(torch.equal(a.extras[k], b.extras[k]) for k in extras)
    assert torch.equal(a.obs, b.obs)


def test_rtrl_0_2_files_load_their_transitions_oldest_first(obs_space, action_space):
    # LEGACY was written by rtrl 0.2.0.dev0 (commit 60c83f9: obs and next_obs apart) with
    # capacity 6 and seed 4 after two episodes of consecutive numbers (3 → 4 truncated; 10 … 14 → 15
    # truncated, wrapping the ring) and one sample(3); that buffer's next sample(5) drew the
    # rows holding 3, 11, 11, 11, 12.
    buffer = ReplayBuffer(obs_space, action_space, capacity=6, seed=0)
    buffer.load(LEGACY)
    stored = buffer.contents()
    # 3 → 4 took two of the seven slots and is overwritten by the last transition's 15:
    # 10 … 14 with their next observations fill the other six.
    assert stored["obs"][:, 0].tolist() == [10.0, 11.0, 12.0, 13.0, 14.0]
    np.testing.assert_array_equal(stored["next_obs"], stored["obs"] + 1)
    assert stored["truncated"].tolist() == [False] * 4 + [True]
    np.testing.assert_array_equal(stored["action"][:, 0], np.arange(5, dtype=np.float32) / 10)
    assert stored["reward"].tolist() == [10.0, 11.0, 12.0, 13.0, 14.0]
    # the generator continues from the saved state (draws differ: the slots are others)
    other = ReplayBuffer(obs_space, action_space, capacity=6, seed=0)
    other.load(LEGACY)
    assert torch.equal(buffer.sample(9).obs, other.sample(9).obs)
    with np.load(LEGACY) as file:
        state = json.loads(str(file["meta"][()]))["rng_state"]
    assert buffer._rng.bit_generator.state["state"] != state["state"]  # advanced by sample(9)
    fresh = ReplayBuffer(obs_space, action_space, capacity=6, seed=0)
    fresh.load(LEGACY)
    assert fresh._rng.bit_generator.state == state


def test_rtrl_0_2_files_of_another_layout_are_refused(action_space):
    buffer = ReplayBuffer(spaces.Box(-1.0, 1.0, (4,)), action_space, capacity=6)
    with pytest.raises(ValueError, match=r"obs.*differ|field 'obs'"):
        buffer.load(LEGACY)
    with_extras = ReplayBuffer(
        spaces.Box(-1.0, 1.0, (3,)), action_space, capacity=6, extras={"x": ((), bool)}
    )
    with pytest.raises(ValueError, match="holds no extra columns"):
        with_extras.load(LEGACY)
