"""BufferStore: checkpoints that write only the new slots, exact restores, pruning, damage."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import torch
from gymnasium import spaces
from hypothesis import given, settings
from hypothesis import strategies as st

from rtrl.buffers import BufferDropped, BufferStore, ReplayBuffer, persistence
from tests.buffers.conftest import add_episode
from tests.buffers.test_persistence import equal_batches

OBS = spaces.Box(-np.inf, np.inf, (64,), np.float32)
ACT = spaces.Box(-1.0, 1.0, (2,), np.float32)


def stream(buffer: ReplayBuffer, start: int, n: int) -> None:
    """``n`` transitions of one unbroken stream of observations ``[t] * 64``."""
    for t in range(start, start + n):
        x = np.full(64, t, np.float32)
        buffer.add(x, np.array([t, -t]) / 1e6, float(t), x + 1, False, False)


def same_contents(a: ReplayBuffer, b: ReplayBuffer) -> bool:
    x, y = a.contents(), b.contents()
    arrays = [(x[k], y[k]) for k in ("obs", "action", "reward", "next_obs", "terminated")]
    return (a.added, a.size) == (b.added, b.size) and all(np.array_equal(p, q) for p, q in arrays)


def chunk_files(folder: Path) -> list[str]:
    return sorted(path.name for path in folder.iterdir())


def test_a_save_writes_the_new_slots_not_the_buffer(tmp_path):
    written = {}
    for capacity in (2_000, 200_000):
        buffer = ReplayBuffer(OBS, ACT, capacity=capacity)
        store = BufferStore(tmp_path / f"c{capacity}")
        stream(buffer, 0, 1_000)
        first = store.save(buffer, tmp_path / f"a{capacity}.json")
        stream(buffer, 1_000, 100)
        second = store.save(buffer, tmp_path / f"b{capacity}.json")
        third = store.save(buffer, tmp_path / f"c{capacity}.json")  # nothing new
        written[capacity] = (first, second, third)
    slot = 64 * 4 + 2 * 4 + 4 + 3
    for first, second, third in written.values():
        assert 1_001 * slot < first < 1_001 * slot + 4_000  # the rows, meta and manifest
        assert 100 * slot < second < 100 * slot + 4_000
        assert third < 2_000  # the manifest only
    # The same bytes whatever the capacity: a checkpoint grows with the rows added.
    assert abs(written[2_000][1] - written[200_000][1]) < 50


def test_restore_reproduces_the_buffer_and_its_samples(tmp_path):
    original = ReplayBuffer(OBS, ACT, capacity=50, seed=3)
    store = BufferStore(tmp_path / "chunks")
    for i, n in enumerate([10, 7, 60, 1, 20]):  # the third save is more than a ring lap
        stream(original, 1_000 * i, n)
        add_episode(original, start=10_000 * i, length=3, end="terminated")
        original.sample(5)
        store.save(original, tmp_path / f"m{i}.json")
    resumed = ReplayBuffer(OBS, ACT, capacity=50, seed=99)
    BufferStore(tmp_path / "chunks").load(resumed, tmp_path / "m4.json")
    assert same_contents(original, resumed)
    assert all(equal_batches(original.sample(32), resumed.sample(32)) for _ in range(3))
    stream(original, 9_000, 13)
    stream(resumed, 9_000, 13)
    assert same_contents(original, resumed)


def test_the_manifest_references_only_live_chunks_and_prune_deletes_the_rest(tmp_path):
    buffer = ReplayBuffer(OBS, ACT, capacity=30)
    store = BufferStore(tmp_path / "chunks")
    for i in range(5):  # one unbroken stream: 11, then 10 slots per save; 31 in the ring
        stream(buffer, 10 * i, 10)
        store.save(buffer, tmp_path / f"m{i}.json")
    names = chunk_files(tmp_path / "chunks")
    assert names[:2] == [
        "chunk-000000000000-000000000011.npz",
        "chunk-000000000011-000000000021.npz",
    ]
    manifest = json.loads((tmp_path / "m4.json").read_text())
    live = [name for name, _, _ in manifest["chunks"]]
    # head 51: slots 0-19 were overwritten, slot 20 is the oldest held
    assert live == names[1:]
    assert store.prune() == [names[0]]
    assert chunk_files(tmp_path / "chunks") == live
    resumed = ReplayBuffer(OBS, ACT, capacity=30)
    BufferStore(tmp_path / "chunks").load(resumed, tmp_path / "m4.json")
    assert same_contents(buffer, resumed)


def test_a_crash_before_the_manifest_leaves_the_previous_one_loadable(tmp_path):
    buffer = ReplayBuffer(OBS, ACT, capacity=100, seed=1)
    store = BufferStore(tmp_path / "chunks")
    stream(buffer, 0, 20)
    store.save(buffer, tmp_path / "kept.json")
    kept = ReplayBuffer(OBS, ACT, capacity=100, seed=1)
    stream(kept, 0, 20)
    stream(buffer, 20, 5)
    # The checkpoint folder of the next manifest never appeared: its chunk is an orphan.
    with pytest.raises(FileNotFoundError):
        store.save(buffer, tmp_path / "missing-folder" / "manifest.json")
    assert len(chunk_files(tmp_path / "chunks")) == 2
    restarted = BufferStore(tmp_path / "chunks")
    resumed = ReplayBuffer(OBS, ACT, capacity=100)
    restarted.load(resumed, tmp_path / "kept.json")
    assert same_contents(kept, resumed)
    stream(resumed, 20, 5)
    restarted.save(resumed, tmp_path / "next.json")  # rewrites the orphan's range
    assert restarted.prune() == []
    assert len(chunk_files(tmp_path / "chunks")) == 2


def test_a_failed_chunk_write_leaves_no_file_and_the_previous_manifest(tmp_path, monkeypatch):
    buffer = ReplayBuffer(OBS, ACT, capacity=100)
    store = BufferStore(tmp_path / "chunks")
    stream(buffer, 0, 10)
    store.save(buffer, tmp_path / "m0.json")
    stream(buffer, 10, 10)

    def full_disk(*args, **kwargs):
        raise OSError(28, "No space left on device")

    monkeypatch.setattr(persistence, "write_rows", full_disk)
    with pytest.raises(OSError, match="No space left"):
        store.save(buffer, tmp_path / "m1.json")
    assert chunk_files(tmp_path / "chunks") == ["chunk-000000000000-000000000011.npz"]
    assert not (tmp_path / "m1.json").exists()
    monkeypatch.undo()
    store.save(buffer, tmp_path / "m1.json")  # the retry writes the rows the failure missed
    resumed = ReplayBuffer(OBS, ACT, capacity=100)
    BufferStore(tmp_path / "chunks").load(resumed, tmp_path / "m1.json")
    assert same_contents(buffer, resumed)


def test_missing_or_damaged_chunks_and_manifests_are_named(tmp_path):
    buffer = ReplayBuffer(OBS, ACT, capacity=100)
    store = BufferStore(tmp_path / "chunks")
    stream(buffer, 0, 10)
    store.save(buffer, tmp_path / "m0.json")
    stream(buffer, 10, 10)
    store.save(buffer, tmp_path / "m1.json")
    first, second = chunk_files(tmp_path / "chunks")
    fresh = ReplayBuffer(OBS, ACT, capacity=100)
    stream(fresh, 500, 3)

    (tmp_path / "chunks" / second).write_bytes(b"garbage")
    with pytest.raises(ValueError, match=f"{second}: not a valid replay buffer file"):
        BufferStore(tmp_path / "chunks").load(fresh, tmp_path / "m1.json")
    assert fresh.added == 0  # damaged rows are found while reading: the buffer is left empty
    stream(fresh, 500, 3)
    (tmp_path / "chunks" / first).unlink()
    with pytest.raises(ValueError, match=f"its chunk .*{first}' is missing"):
        BufferStore(tmp_path / "chunks").load(fresh, tmp_path / "m0.json")
    assert fresh.added == 4  # refused before anything changed
    manifest = json.loads((tmp_path / "m1.json").read_text())
    manifest["chunks"] = manifest["chunks"][1:]
    (tmp_path / "gap.json").write_text(json.dumps(manifest))
    with pytest.raises(ValueError, match=r"chunks do not cover the slots range\(0, 21\)"):
        BufferStore(tmp_path / "chunks").load(fresh, tmp_path / "gap.json")
    (tmp_path / "bad.json").write_text("{")
    with pytest.raises(ValueError, match=r"bad.json: not a valid .* unreadable manifest"):
        BufferStore(tmp_path / "chunks").load(fresh, tmp_path / "bad.json")
    other = ReplayBuffer(spaces.Box(-1.0, 1.0, (3,)), ACT, capacity=100)
    with pytest.raises(ValueError, match=r"field 'obs' was saved with shape \(64,\)"):
        BufferStore(tmp_path / "chunks").load(other, tmp_path / "m1.json")
    with pytest.raises(FileNotFoundError):
        BufferStore(tmp_path / "chunks").load(fresh, tmp_path / "none.json")


def test_a_dropped_buffer_deletes_its_chunks_and_says_so_on_load(tmp_path):
    buffer = ReplayBuffer(OBS, ACT, capacity=100)
    store = BufferStore(tmp_path / "chunks")
    stream(buffer, 0, 10)
    store.save(buffer, tmp_path / "m0.json")
    assert store.save_dropped(buffer, tmp_path / "m1.json") < 2_000
    assert store.prune() == ["chunk-000000000000-000000000011.npz"]
    fresh = ReplayBuffer(OBS, ACT, capacity=100)
    with pytest.raises(BufferDropped, match=r"m1\.json: the replay buffer was dropped"):
        BufferStore(tmp_path / "chunks").load(fresh, tmp_path / "m1.json")


@settings(max_examples=40, deadline=None)
@given(
    capacity=st.integers(1, 12),
    plan=st.lists(
        st.tuples(
            st.integers(0, 15),  # transitions before the next save
            st.sampled_from(["none", "terminated", "truncated", "break"]),
            st.booleans(),  # sample between saves
        ),
        min_size=1,
        max_size=8,
    ),
)
def test_any_sequence_of_saves_restores_exactly(tmp_path_factory, capacity, plan):
    folder = tmp_path_factory.mktemp("store")
    buffer = ReplayBuffer(OBS, ACT, capacity=capacity, seed=7)
    store, t = BufferStore(folder / "chunks"), 0
    for i, (n, end, draw) in enumerate(plan):
        for k in range(n):
            x = np.full(64, t, np.float32)
            last = k == n - 1
            next_x = x + (0.5 if last and end == "break" else 1.0)
            buffer.add(
                x,
                np.zeros(2),
                float(t),
                next_x,
                last and end == "terminated",
                last and end == "truncated",
            )
            t += 1 if not (last and end != "none") else 10
        if draw and len(buffer):
            buffer.sample(3)
        store.save(buffer, folder / f"m{i}.json")
        store.prune()
    resumed = ReplayBuffer(OBS, ACT, capacity=capacity, seed=0)
    BufferStore(folder / "chunks").load(resumed, folder / f"m{len(plan) - 1}.json")
    assert same_contents(buffer, resumed)
    if len(buffer):
        assert torch.equal(buffer.sample(8).obs, resumed.sample(8).obs)
