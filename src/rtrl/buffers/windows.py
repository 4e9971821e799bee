"""Windows of consecutive transitions, sampled from the one-copy replay memory (DCAC).

DCAC (Bouteiller et al., ICLR 2021, §4; docs/delays.md, "DCAC") backs its value up along
``K`` consecutive transitions ``x_t → … → x_{t+K}``. A window is index arithmetic on a
:class:`~rtrl.buffers.ReplayBuffer`: slot ``g + j`` holds ``x_{t+j}`` and the transition that
leaves it, so nothing is stored twice and a window needs no buffer of its own.

**Off-tick rows** (a clock's buffer, whose ``ticks`` column counts the world's steps a
transition spans: docs/realtime.md): a window is also cut before a row that is not exactly
one tick, and a window that starts on one has ``weight`` 0 (no loss counts it).

**Episode ends** (a choice; rlrd's ``TrajMemoryNoHidden`` differs): every held transition
starts a window, and a window is *cut* at the first transition that ends its episode
(terminated or truncated) or that is not held (the newest slot): ``length`` counts the
transitions that belong to it, ``1 ≤ length ≤ K``. Past the cut, observations repeat the
window's last one and rewards and flags are 0, so a consumer backs up at most ``length``
steps and bootstraps from ``x_{t+length}`` (masked by the last ``terminated``). rlrd instead
never starts a window in an episode's last ``K`` states and drops windows that reach a
time-limit truncation, so its terminal rewards are seen by one window in ``K + 1`` and the
states before a time limit not at all; a cut loses neither.

Sampling follows the buffer's one-writer protocol (:mod:`rtrl.buffers.replay`): the start
slots are drawn as :meth:`ReplayBuffer.sample` draws them (same generator, same numbers, so
``sample_windows(buffer, B, 1)`` holds the transitions ``buffer.sample(B)`` would), only
slots below the published ``head`` are read, and a batch whose oldest slot the writer may
have begun to overwrite is drawn again. It therefore works on a
:class:`~rtrl.buffers.SharedReplayBuffer` as well.
"""

from __future__ import annotations

from typing import Any, NamedTuple

import numpy as np
import torch

from rtrl.buffers.batch import Batch, Observation, tick_weights
from rtrl.buffers.replay import BEGIN, HEAD, ReplayBuffer
from rtrl.buffers.specs import SCALAR_DTYPE, positive_int

#: Whole-batch redraws before giving up on a writer that keeps overwriting the drawn slots.
_MAX_LAPS = 1000


class Window(NamedTuple):
    """A batch of ``B`` windows of ``K`` consecutive transitions of one episode each.

    Attributes:
        obs: ``(B, K + 1, *obs_shape)`` observations ``x_t … x_{t+K}`` (a dict of them for Dict
            spaces); past the cut, copies of ``x_{t+length}``.
        reward: ``(B, K)`` float32 raw rewards ``r_t … r_{t+K−1}`` (0 past the cut).
        terminated: ``(B, K)`` float32, 1.0 where ``x_{t+j+1}`` is terminal (only at
            ``j = length − 1``).
        truncated: ``(B, K)`` float32, 1.0 where the episode was cut by a time limit there.
        length: ``(B,)`` int64 transitions of the window's episode that are held, in
            ``[1, K]``.
        weight: ``(B,)`` float32, 0.0 for a window that starts on an off-tick row (a
            clock's buffer); None when the buffer has no ``ticks`` column (all count).
    """

    obs: Observation
    reward: torch.Tensor
    terminated: torch.Tensor
    truncated: torch.Tensor
    length: torch.Tensor
    weight: torch.Tensor | None = None

    @property
    def steps(self) -> int:
        """``K``, the transitions a full window holds."""
        return int(self.reward.shape[1])

    @classmethod
    def from_batch(cls, batch: Batch) -> Window:
        """The one-step windows ``(x_t, x_{t+1})`` of a batch of transitions (``K = 1``)."""

        def pair(obs: torch.Tensor, next_obs: torch.Tensor) -> torch.Tensor:
            return torch.stack([obs, next_obs], 1)

        if isinstance(batch.obs, dict):
            assert isinstance(batch.next_obs, dict)
            obs: Observation = {k: pair(v, batch.next_obs[k]) for k, v in batch.obs.items()}
        else:
            assert isinstance(batch.next_obs, torch.Tensor)
            obs = pair(batch.obs, batch.next_obs)
        length = torch.ones(batch.reward.shape[0], dtype=torch.int64, device=batch.reward.device)
        return cls(
            obs,
            batch.reward.unsqueeze(1),
            batch.terminated.unsqueeze(1),
            batch.truncated.unsqueeze(1),
            length,
            tick_weights(batch),
        )


def window_slots(
    starts: np.ndarray,
    steps: int,
    head: int,
    slots: int,
    valid: np.ndarray,
    terminated: np.ndarray,
    truncated: np.ndarray,
    ticks: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """Index arithmetic of a window: ``(lengths (B,), observation slots (B, K + 1))``.

    Transition ``g + j`` belongs to the window of ``g`` while it is held (``valid`` and its
    next observation published: ``g + j + 1 < head``) and no transition before it ended the
    episode. Observation slot ``j`` is ``g + min(j, length)`` (global slot numbers).

    Args:
        starts: ``(B,)`` global slots of held transitions.
        steps: ``K``.
        head: the published ``head`` (slots below it are complete).
        slots: ring size (``capacity + 1``).
        valid, terminated, truncated: ``(slots,)`` the buffer's columns, by storage row.
        ticks: ``(slots,)`` a clock's ``ticks`` column: rows after the first that are not
            one tick are not held (None: all are).
    """
    transition = starts[:, None] + np.arange(steps)  # (B, K)
    rows = transition % slots
    held = (transition + 1 < head) & valid.take(rows)
    if ticks is not None:
        held[:, 1:] &= ticks.take(rows[:, 1:]) == 1
    ended = terminated.take(rows) | truncated.take(rows)
    ended_before = (np.cumsum(ended, axis=1) - ended) > 0  # an end strictly before j
    lengths = np.logical_and.accumulate(held & ~ended_before, axis=1).sum(1)
    positions = np.minimum(np.arange(steps + 1), lengths[:, None])  # (B, K + 1)
    return lengths, starts[:, None] + positions


def sample_windows(buffer: ReplayBuffer, batch_size: int, steps: int) -> Window:
    """Draws ``batch_size`` windows of ``steps`` transitions, each starting at a held
    transition drawn uniformly with replacement (the generator of ``buffer.sample``).

    Raises:
        ValueError: if the buffer is empty or a count is not a positive int.
        RuntimeError: if a concurrent writer overwrote the drawn slots ``_MAX_LAPS`` times.
    """
    batch_size = positive_int(batch_size, "batch_size")
    steps = positive_int(steps, "steps")
    columns, counters, slots = buffer._columns, buffer._counters, buffer._slots
    for _ in range(_MAX_LAPS):
        starts = buffer._draw(batch_size)
        head = int(counters[HEAD])  # read after the draw: everything below is complete
        flags = columns["valid"], columns["terminated"], columns["truncated"]
        ticks = columns.get("extra.ticks")
        lengths, obs_slots = window_slots(starts, steps, head, slots, *flags, ticks)
        arrays = _gather(buffer, starts, lengths, obs_slots)
        if ticks is not None:
            arrays["weight"] = (ticks.take(starts % slots) == 1).astype(SCALAR_DTYPE)
        if int(starts.min()) + slots > int(counters[BEGIN]):  # read after the gather
            return _to_window(buffer, arrays, lengths)
    raise RuntimeError(
        f"the writer overwrote the windows being sampled {_MAX_LAPS} times in a row: the ring "
        "is too small for this batch size and rate of adds; use a larger capacity"
    )


def _gather(
    buffer: ReplayBuffer, starts: np.ndarray, lengths: np.ndarray, obs_slots: np.ndarray
) -> dict[str, np.ndarray]:
    """The window's columns as numpy arrays; rewards and flags zeroed past the cut."""
    columns, slots = buffer._columns, buffer._slots
    steps = obs_slots.shape[1] - 1
    rows = (starts[:, None] + np.arange(steps)) % slots
    inside = np.arange(steps) < lengths[:, None]
    arrays = {
        name: np.where(inside, columns[name].take(rows), 0).astype(SCALAR_DTYPE)
        for name in ("reward", "terminated", "truncated")
    }
    obs_rows = (obs_slots % slots).reshape(-1)
    for key, name in buffer._obs_columns.items():
        stored = columns[name]
        arrays["obs." + key] = stored.take(obs_rows, axis=0).reshape(
            *obs_slots.shape, *stored.shape[1:]
        )
    return arrays


def _to_window(buffer: ReplayBuffer, arrays: dict[str, np.ndarray], lengths: np.ndarray) -> Window:
    obs = {key: buffer._tensor(arrays["obs." + key]) for key in buffer._obs_columns}
    return Window(
        obs=obs if buffer._is_dict else next(iter(obs.values())),
        reward=buffer._tensor(arrays["reward"]),
        terminated=buffer._tensor(arrays["terminated"]),
        truncated=buffer._tensor(arrays["truncated"]),
        length=buffer._tensor(lengths.astype(np.int64)),
        weight=buffer._tensor(arrays["weight"]) if "weight" in arrays else None,
    )


def sample_batch(agent: Any, buffer: ReplayBuffer, batch_size: int) -> Any:
    """What ``agent.update`` trains on: the agent's own sampler where it has one (DCAC's
    windows, ``agent.sample_from``), else ``buffer.sample(batch_size)`` transitions. Both
    training loops (``rtrl.training``, ``rtrl.realtime``) sample through it."""
    sample_from = getattr(agent, "sample_from", None)
    if sample_from is None:
        return buffer.sample(batch_size)
    return sample_from(buffer, batch_size)
