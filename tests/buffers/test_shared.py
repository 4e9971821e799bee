"""SharedReplayBuffer: one block seen by two processes, its lifetime, its size check, pickling.

Transition ``i`` of a Dict-observation stream (``image`` uint8, ``velocity`` float32) is built
from ``i`` (see ``observation``), in episodes of 1 to 4 transitions whose last next observation
is ``observation(-(i + 1))``, so every sampled row can be traced back to the ``add`` it came
from, across processes. One child process (``spawn``) runs for the whole module.
"""

from __future__ import annotations

import gc
import itertools
import multiprocessing
import os
import pickle
import sys
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import torch
from gymnasium import spaces

from rtrl.buffers import InsufficientMemoryError, ReplayBuffer, SharedReplayBuffer
from rtrl.buffers import shared as shared_module

OBS_SPACE = spaces.Dict(
    {
        "image": spaces.Box(0, 255, (4, 4, 3), np.uint8),
        "velocity": spaces.Box(-np.inf, np.inf, (3,), np.float32),
    }
)
ACTION_SPACE = spaces.Box(-1.0, 1.0, (2,), np.float32)
EXTRAS = {"on_time": ((), bool), "applied": ((2,), np.float32)}
CAPACITY = 64
EPISODE_LENGTHS = [3, 1, 4, 2, 1, 3]  # 14 transitions, 20 slots


def observation(k: int) -> dict[str, np.ndarray]:
    """A distinct observation per integer ``k`` (negative: an episode's final observation)."""
    image = (7 * k + np.arange(48)) % 256
    return {
        "image": image.reshape(4, 4, 3).astype(np.uint8),
        "velocity": np.array([k, k + 0.5, -2.0 * k], np.float32),
    }


def transitions() -> list[dict[str, Any]]:
    """The stream, as the ``add`` arguments of each transition (``i`` is its index)."""
    result, i = [], 0
    for length in EPISODE_LENGTHS:
        for t in range(length):
            last = t == length - 1
            result.append(
                {
                    "obs": observation(i),
                    "action": np.array([i / 16, -i / 16], np.float32),
                    "reward": 10.0 * i + 0.25,
                    "next_obs": observation(-(i + 1) if last else i + 1),
                    "terminated": last and i % 2 == 0,
                    "truncated": last and i % 2 == 1,
                    "extras": {"on_time": i % 3 != 0, "applied": np.array([i, 1 - i], np.float32)},
                }
            )
            i += 1
    return result


def fill(buffer: ReplayBuffer) -> None:
    for step in transitions():
        buffer.add(**step)


def make(seed: int = 0, cls: type[ReplayBuffer] = SharedReplayBuffer) -> Any:
    return cls(OBS_SPACE, ACTION_SPACE, CAPACITY, seed=seed, extras=EXTRAS)


def as_numpy(batch: Any) -> dict[str, Any]:
    """A batch's fields as numpy arrays (dict observations as dicts), to travel by queue."""
    return {
        field: {k: v.numpy() for k, v in value.items()}
        if isinstance(value, dict)
        else value.numpy()
        for field, value in batch._asdict().items()
    }


def child_session(to_fill: SharedReplayBuffer, filled: SharedReplayBuffer, results: Any) -> None:
    """The child process: fills one buffer, samples the other, forgets a buffer of its own."""
    torch.set_num_threads(1)
    fill(to_fill)
    results.put(
        {
            "contents": filled.contents(),
            "batch": as_numpy(filled.sample(64)),
            "batch_dtypes": {k: str(v.dtype) for k, v in filled.sample(1).obs.items()},
        }
    )
    forgotten = make()  # never closed: this process's normal exit must unlink it
    results.put(forgotten.handle)


@pytest.fixture(scope="module")
def child() -> Any:
    """Runs ``child_session`` once; yields the parent's two buffers and what the child sent."""
    context = multiprocessing.get_context("spawn")
    results = context.Queue()
    with make() as to_fill, make() as filled, pytest.MonkeyPatch.context() as patch:
        patch.setenv("OMP_NUM_THREADS", "1")
        fill(filled)
        process = context.Process(target=child_session, args=(to_fill, filled, results))
        process.start()
        sent, forgotten = results.get(timeout=60), results.get(timeout=60)
        process.join(timeout=60)
        assert process.exitcode == 0
        yield {"to_fill": to_fill, "filled": filled, "forgotten": forgotten, **sent}


def assert_rows_are_transitions(rows: dict[str, Any]) -> None:
    """Every row of ``rows`` (numpy fields, as ``contents`` or ``as_numpy`` give them) equals
    the transition of the stream that its ``velocity[0]`` names, in every field and dtype."""
    expected = transitions()
    assert rows["obs"]["image"].dtype == np.uint8
    assert rows["obs"]["velocity"].dtype == np.float32
    for row, i in enumerate(rows["obs"]["velocity"][:, 0].astype(int).tolist()):
        step = expected[i]
        for key in ("image", "velocity"):
            np.testing.assert_array_equal(rows["obs"][key][row], step["obs"][key])
            np.testing.assert_array_equal(rows["next_obs"][key][row], step["next_obs"][key])
        np.testing.assert_array_equal(rows["action"][row], step["action"])
        assert rows["reward"][row] == np.float32(step["reward"])
        assert bool(rows["terminated"][row]) == step["terminated"]
        assert bool(rows["truncated"][row]) == step["truncated"]
        assert rows["extras"]["on_time"][row] == step["extras"]["on_time"]
        np.testing.assert_array_equal(rows["extras"]["applied"][row], step["extras"]["applied"])


def test_the_parent_samples_what_a_child_process_added(child):
    buffer = child["to_fill"]
    assert len(buffer) == len(transitions())
    contents = buffer.contents()
    assert_rows_are_transitions(contents)
    assert contents["obs"]["velocity"][:, 0].tolist() == list(range(len(transitions())))
    batch = buffer.sample(256)
    assert batch.obs["image"].dtype == torch.uint8
    assert batch.extras["on_time"].dtype == torch.bool
    assert_rows_are_transitions(as_numpy(batch))


def test_a_child_process_samples_what_the_parent_added(child):
    assert_rows_are_transitions(child["contents"])
    assert child["contents"]["obs"]["velocity"][:, 0].tolist() == list(range(len(transitions())))
    assert_rows_are_transitions(child["batch"])
    assert child["batch_dtypes"] == {"image": "torch.uint8", "velocity": "torch.float32"}


def test_an_attached_process_neither_unlinks_nor_leaks_a_block(child):
    SharedReplayBuffer.attach(child["to_fill"].handle).close()  # still there after the child
    with pytest.raises(FileNotFoundError):  # the child's unclosed buffer went at its exit
        SharedReplayBuffer.attach(child["forgotten"])


def test_close_unlinks_the_block_and_empties_the_buffer():
    buffer = make()
    fill(buffer)
    handle = buffer.handle
    reader = SharedReplayBuffer.attach(handle)
    reader.close()  # an attached copy only unmaps its view
    assert len(SharedReplayBuffer.attach(handle)) == len(transitions())
    buffer.close()
    buffer.close()  # twice is fine
    with pytest.raises(FileNotFoundError):
        SharedReplayBuffer.attach(handle)
    if sys.platform.startswith("linux"):
        assert not (Path(shared_module.SHM_DIR) / handle.name).exists()
    assert len(buffer) == 0
    with pytest.raises(ValueError, match="closed"):
        buffer.sample(1)
    with pytest.raises(ValueError, match="closed"):
        fill(buffer)


def close_in_child(buffer: SharedReplayBuffer) -> None:
    buffer.close()


@pytest.mark.skipif(not hasattr(os, "fork"), reason="needs fork")
def test_a_forked_copy_of_the_creator_does_not_unlink_the_block():
    with make() as buffer:
        child = multiprocessing.get_context("fork").Process(target=close_in_child, args=(buffer,))
        child.start()
        child.join(timeout=60)
        assert child.exitcode == 0
        SharedReplayBuffer.attach(buffer.handle).close()


def test_a_with_block_and_a_forgotten_buffer_unlink_the_block():
    with make() as buffer:
        handle = buffer.handle
    with pytest.raises(FileNotFoundError):
        SharedReplayBuffer.attach(handle)
    forgotten = make()
    handle = forgotten.handle
    del forgotten
    gc.collect()
    with pytest.raises(FileNotFoundError):
        SharedReplayBuffer.attach(handle)


@pytest.mark.skipif(not Path("/proc/self/fd").is_dir(), reason="counts /proc/self/fd")
def test_forgotten_buffers_and_copies_leave_no_open_file():
    def open_files() -> int:
        return len(list(Path("/proc/self/fd").iterdir()))

    make().close()  # whatever is opened once (the resource tracker's pipe)
    before = open_files()
    for _ in range(5):
        buffer = make()
        SharedReplayBuffer.attach(buffer.handle)  # a forgotten attached copy, too
        del buffer
    gc.collect()
    assert open_files() == before


def test_a_too_small_dev_shm_is_refused_before_allocating(monkeypatch):
    needed = ReplayBuffer.estimate_bytes(OBS_SPACE, ACTION_SPACE, CAPACITY, EXTRAS)
    monkeypatch.setattr(shared_module, "shm_available_bytes", lambda: needed)  # 90% is usable
    created = []
    monkeypatch.setattr(
        shared_module.shared_memory, "SharedMemory", lambda **kwargs: created.append(kwargs)
    )
    with pytest.raises(InsufficientMemoryError, match="/dev/shm") as refusal:
        make()
    assert isinstance(refusal.value, ValueError)
    message = str(refusal.value)
    assert "docker run --shm-size=1g" in message
    assert "use ReplayBuffer" in message
    assert created == []
    make(cls=ReplayBuffer)  # the same spaces fit in one process


def test_dev_shm_is_not_checked_where_there_is_none(monkeypatch):
    monkeypatch.setattr(shared_module, "shm_available_bytes", lambda: None)
    make().close()


def test_the_pickle_is_a_small_handle_and_attaches_to_the_same_block():
    obs_space = spaces.Box(-np.inf, np.inf, (3,), np.float32)
    with SharedReplayBuffer(obs_space, ACTION_SPACE, 100_000) as buffer:
        for i in range(10):
            buffer.add(np.full(3, i), np.zeros(2), 0.0, np.full(3, i + 1), False, False)
        data = pickle.dumps(buffer)
        assert len(data) < 1_000  # the block is 3 MB
        reader = pickle.loads(data)
        assert isinstance(reader, SharedReplayBuffer)
        assert reader.handle == buffer.handle
        buffer.add(np.full(3, 10), np.zeros(2), 0.0, np.full(3, 11), False, False)
        assert len(reader) == 11
        reader.close()
        assert len(SharedReplayBuffer.attach(buffer.handle)) == 11  # not unlinked


def test_an_attached_copy_has_the_state_of_a_constructed_one():
    with make() as buffer:
        reader = SharedReplayBuffer.attach(buffer.handle)
        assert vars(reader).keys() == vars(buffer).keys()
        reader.close()


def test_an_attached_copy_samples_with_its_own_seeded_generator():
    plain = make(seed=3, cls=ReplayBuffer)
    fill(plain)
    with make(seed=0) as buffer:
        fill(buffer)
        reader = SharedReplayBuffer.attach(buffer.handle, seed=3)
        ours, theirs = as_numpy(reader.sample(32)), as_numpy(plain.sample(32))
        np.testing.assert_array_equal(ours["obs"]["velocity"], theirs["obs"]["velocity"])
        mine = as_numpy(buffer.sample(32))["obs"]["velocity"]
        assert not np.array_equal(mine, theirs["obs"]["velocity"])  # the creator's is seed 0
        reader.close()


def test_save_load_and_clear_work_on_the_shared_block(tmp_path):
    plain = make(cls=ReplayBuffer)
    fill(plain)
    plain.save(tmp_path / "plain.npz")
    with make() as buffer:
        reader = SharedReplayBuffer.attach(buffer.handle)
        buffer.load(tmp_path / "plain.npz")
        assert_rows_are_transitions(reader.contents())  # loaded into the shared block
        assert len(reader) == len(transitions())
        buffer.save(tmp_path / "shared.npz")
        loaded = make(cls=ReplayBuffer)
        loaded.load(tmp_path / "shared.npz")
        np.testing.assert_array_equal(loaded.contents()["reward"], plain.contents()["reward"])
        buffer.clear()
        assert len(reader) == 0
        reader.close()


def test_columns_start_on_cache_lines_and_do_not_overlap():
    with make() as buffer:
        spans = sorted(
            (column.ctypes.data, column.ctypes.data + column.nbytes)
            for column in buffer._columns.values()
        )
        spans.insert(0, (buffer._counters.ctypes.data, buffer._counters.ctypes.data + 24))
        assert all(start % 64 == 0 for start, _ in spans)  # cache lines
        assert all(end <= start for (_, end), (start, _) in itertools.pairwise(spans))
