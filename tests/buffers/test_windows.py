"""Windows of consecutive transitions: cut at episode ends, never stale across the ring's wrap,
the same draws as ``sample``, and the same on the shared buffer.

Observations of :func:`add_episode` are ``[t, t, t]`` with reward ``t``, so a window's rows
say exactly which slots they came from.
"""

from __future__ import annotations

import numpy as np
import pytest
import torch

from rtrl.buffers import ReplayBuffer, SharedReplayBuffer
from rtrl.buffers.windows import Window, sample_windows
from tests.buffers.conftest import add_episode


def check_windows(window: Window, steps: int, ends: dict[int, tuple[int, str | None]]) -> None:
    """Every row is a run of consecutive observations ``t, t + 1, …`` cut where its episode
    ends; ``ends`` maps each episode's first observation to (last observation, how it ends)."""
    assert isinstance(window.obs, torch.Tensor)
    assert window.obs.shape[1:] == (steps + 1, 3)
    assert torch.equal(window.obs, window.obs[..., :1].expand(-1, -1, 3))
    for row in range(window.obs.shape[0]):
        t = int(window.obs[row, 0, 0])
        first = max(start for start in ends if start <= t)
        last, end = ends[first]
        length = min(steps, last - t)
        assert int(window.length[row]) == length, (t, window.length[row])
        positions = np.minimum(np.arange(steps + 1), length)
        np.testing.assert_array_equal(window.obs[row, :, 0].numpy(), t + positions)
        inside = np.arange(steps) < length
        np.testing.assert_array_equal(window.reward[row].numpy(), (t + np.arange(steps)) * inside)
        at_end = np.arange(steps) == last - t - 1
        for flag, name in ((window.terminated, "terminated"), (window.truncated, "truncated")):
            np.testing.assert_array_equal(flag[row].numpy(), at_end & (end == name))


def test_windows_are_cut_at_terminations_and_truncations(obs_space, action_space) -> None:
    buffer = ReplayBuffer(obs_space, action_space, capacity=100, seed=1)
    add_episode(buffer, 0, 10, "terminated")
    add_episode(buffer, 100, 7, "truncated")
    add_episode(buffer, 200, 3, None)  # unfinished: the newest slot has no transition yet
    window = sample_windows(buffer, 2000, 4)
    check_windows(window, 4, {0: (10, "terminated"), 100: (107, "truncated"), 200: (203, None)})
    starts = set(window.obs[:, 0, 0].tolist())
    assert starts == {*range(10), *range(100, 107), *range(200, 203)}  # every transition starts one
    assert set(window.length.tolist()) == {1, 2, 3, 4}


def test_a_reset_to_the_final_observation_is_not_crossed(obs_space, action_space) -> None:
    """The next episode starts from the final observation, so the two share a slot."""
    buffer = ReplayBuffer(obs_space, action_space, capacity=100, seed=2)
    add_episode(buffer, 0, 5, "truncated")
    add_episode(buffer, 5, 4, None)
    assert buffer.slots_used == 10
    window = sample_windows(buffer, 1000, 3)
    check_windows(window, 3, {0: (5, "truncated"), 5: (9, None)})


def test_windows_never_reach_overwritten_slots_at_the_ring_wrap(obs_space, action_space) -> None:
    buffer = ReplayBuffer(obs_space, action_space, capacity=10, seed=3)
    add_episode(buffer, 0, 37, "terminated")  # the ring has wrapped three times
    window = sample_windows(buffer, 1000, 5)
    check_windows(window, 5, {0: (37, "terminated")})
    assert set(window.obs[:, 0, 0].tolist()) == set(range(27, 37))  # the 10 held transitions


def test_one_step_windows_hold_the_transitions_sample_draws(obs_space, action_space) -> None:
    buffers = [ReplayBuffer(obs_space, action_space, capacity=8, seed=4) for _ in range(2)]
    for buffer in buffers:
        add_episode(buffer, 0, 6, "terminated")
        add_episode(buffer, 50, 9, "truncated")
    batch, window = buffers[0].sample(64), sample_windows(buffers[1], 64, 1)
    assert torch.equal(Window.from_batch(batch).obs, window.obs)
    for name in ("reward", "terminated", "truncated"):
        assert torch.equal(getattr(batch, name), getattr(window, name)[:, 0]), name
    assert torch.equal(window.length, torch.ones(64, dtype=torch.int64))


def test_the_shared_buffer_samples_the_same_windows(obs_space, action_space) -> None:
    local = ReplayBuffer(obs_space, action_space, capacity=20, seed=5)
    with SharedReplayBuffer(obs_space, action_space, capacity=20, seed=5) as shared:
        for buffer in (local, shared):
            add_episode(buffer, 0, 15, "terminated")
            add_episode(buffer, 30, 12, None)
        expected, got = sample_windows(local, 300, 3), sample_windows(shared, 300, 3)
        assert expected.weight is None  # no ticks column
        assert got.weight is None
        for name in Window._fields[:-1]:
            assert torch.equal(getattr(expected, name), getattr(got, name)), name
        check_windows(got, 3, {0: (15, "terminated"), 30: (42, None)})


def test_bad_counts_and_an_empty_buffer_are_refused(obs_space, action_space) -> None:
    buffer = ReplayBuffer(obs_space, action_space, capacity=10)
    with pytest.raises(ValueError, match="empty"):
        sample_windows(buffer, 4, 2)
    add_episode(buffer, 0, 3, "terminated")
    with pytest.raises(ValueError, match="steps"):
        sample_windows(buffer, 4, 0)
    with pytest.raises(ValueError, match="batch_size"):
        sample_windows(buffer, 0, 2)


def test_a_clock_s_off_tick_rows_cut_windows_and_weigh_nothing(obs_space, action_space) -> None:
    """A ``ticks`` column (a clock's buffer): a window stops before a row of 0 or 2+ ticks,
    and one that starts on such a row has weight 0 (every other window 1)."""
    extras = {"ticks": ((), np.int32)}
    buffer = ReplayBuffer(obs_space, action_space, capacity=100, seed=4, extras=extras)
    ticks = [1, 1, 1, 0, 1, 1, 2, 1, 1, 1]
    observations = np.arange(11, dtype=np.float32)
    for t in range(10):
        obs, next_obs = np.full(3, t, np.float32), np.full(3, t + 1, np.float32)
        buffer.add(obs, np.zeros(2), float(t), next_obs, False, t == 9, {"ticks": ticks[t]})
    window = sample_windows(buffer, 2000, 4)
    assert window.weight is not None
    for row in range(2000):
        t = int(window.obs[row, 0, 0])
        cut = next((j for j in range(1, 4) if t + j < 10 and ticks[t + j] != 1), None)
        expected = min(4, 10 - t, cut if cut is not None else 4)
        assert int(window.length[row]) == expected, t
        assert float(window.weight[row]) == float(ticks[t] == 1)
    assert set(window.obs[:, 0, 0].tolist()) == set(observations[:10].tolist())
