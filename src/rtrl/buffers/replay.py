"""Preallocated ring-buffer replay memory that stores each observation once.

The ring has ``capacity + 1`` *slots*. Slot ``g`` (a global index that only grows; storage
row ``g % slots``) holds an observation and, when its ``valid`` flag is set, the transition
that leaves it (action, reward, the episode-end flags, the producer's extra columns), whose
next observation is that of slot ``g + 1``. ``add`` writes ``next_obs`` into a new slot, and
``obs`` too unless it equals the newest stored observation (as inside an episode). So an
episode's final observation keeps a slot of its own, apart from the next episode's first;
the buffer holds ``capacity`` transitions of an unbroken stream, one fewer per episode end,
never fewer than half. Writing slot ``g`` first clears the transition of the slot it
overwrites; sampling draws uniformly among valid slots, so a next observation is always of
the same episode and written, wrap-around included.

One writer, concurrent readers: ``add`` announces the highest slot it writes (``begin``),
writes, then publishes ``head`` last; ``sample`` draws below ``head`` and, after gathering,
redraws every row whose slot the writer may have begun to overwrite. In one process the GIL
orders the counters; across processes (:mod:`rtrl.buffers.shared`) the protocol relies on
x86-64's store order. Layout, bytes and protocol: docs/design.md, "Replay memory".
"""

from __future__ import annotations

import os
from collections.abc import Mapping
from typing import Any

import numpy as np
import torch
from gymnasium import spaces

from rtrl.buffers import persistence
from rtrl.buffers.batch import Batch, Observation
from rtrl.buffers.specs import (
    FLAT_KEY,
    SCALAR_DTYPE,
    SlotLayout,
    check_fits_in_memory,
    extra_arrays_of,
    observation_arrays,
    positive_int,
)

#: Positions in the counters array: slots written and published, the highest slot whose
#: write has begun (-1: none), and the number of held transitions.
HEAD, BEGIN, SIZE, COUNTERS = 0, 1, 2, 3
#: Rejection rounds before a reader re-reads ``head`` (only a racing writer needs more), and
#: gathers it retries before it gives up on a writer that keeps overwriting its rows.
_MAX_ROUNDS, _MAX_LAPS = 64, 1000


class ReplayBuffer:
    """Fixed-capacity replay memory of ``(x_t, a_t, r_t, x_{t+1}, terminated, truncated)``.

    ``sample`` draws uniformly with replacement using the buffer's own seeded
    ``numpy.random.Generator``, whose state is saved with the contents, so a loaded buffer
    continues with exactly the samples the original would have drawn. Sampled batches are
    fresh tensors: they never alias the storage nor each other.

    Example:
        >>> import numpy as np
        >>> from gymnasium import spaces
        >>> obs_space = spaces.Box(-10.0, 10.0, (3,), np.float32)
        >>> buffer = ReplayBuffer(obs_space, spaces.Box(-1.0, 1.0, (2,)), capacity=100)
        >>> x = [np.full(3, t, np.float32) for t in range(4)]
        >>> for t in range(3):  # one episode of three steps, truncated at the end
        ...     buffer.add(x[t], np.ones(2), 1.0, x[t + 1], False, t == 2)
        >>> len(buffer), buffer.slots_used  # four observations, each stored once
        (3, 4)
        >>> batch = buffer.sample(4)
        >>> bool((batch.next_obs == batch.obs + 1).all())
        True
    """

    def __init__(
        self,
        observation_space: spaces.Space,
        action_space: spaces.Space,
        capacity: int,
        *,
        device: str | torch.device = "cpu",
        seed: int = 0,
        extras: Mapping[str, Any] | None = None,
    ) -> None:
        """Validates the spaces, refuses a capacity that cannot fit, then preallocates.

        Args:
            observation_space: Box/Discrete/MultiDiscrete/MultiBinary, or a flat Dict of those.
            action_space: a Box; actions are stored flattened, as float32 ``(action_dim,)``.
            capacity: transitions held when the stream is unbroken (positive int).
            device: where sampled tensors go.
            seed: seed of the sampling generator (the run derives it from the run seed).
            extras: per-transition columns the producer adds, ``{name: (shape, dtype)}``,
                e.g. ``{"on_time": ((), bool)}``; sampled into ``Batch.extras``.

        Raises:
            ValueError: for a bad capacity, an unsupported space or a bad extra column.
            InsufficientMemoryError: if the storage would exceed ``MEMORY_FRACTION`` of the
                available memory (the message suggests a capacity that fits).
        """
        self._setup(
            SlotLayout.of(observation_space, action_space, extras),
            tuple(action_space.shape or ()),
            isinstance(observation_space, spaces.Dict),
            positive_int(capacity, "capacity"),
            device,
            seed,
        )
        self._bind(*self._allocate())

    def _setup(
        self,
        layout: SlotLayout,
        act_shape: tuple[int, ...],
        is_dict: bool,
        capacity: int,
        device: str | torch.device,
        seed: int | None,
    ) -> None:
        """Everything but the storage (``SharedReplayBuffer.attach`` maps that instead)."""
        self.layout, self._act_shape, self._is_dict = layout, act_shape, is_dict
        self._capacity, self._slots = capacity, capacity + 1
        self.device = torch.device(device)
        self._rng = np.random.default_rng(seed)
        self._obs_columns = dict(zip(layout.obs, layout.obs_columns(), strict=True))

    def _bind(self, columns: dict[str, np.ndarray], counters: np.ndarray) -> None:
        """Uses ``columns`` (by stored name) and ``counters`` as the storage."""
        self._columns, self._counters = columns, counters
        self._obs = {key: columns[name] for key, name in self._obs_columns.items()}

    def _allocate(self) -> tuple[dict[str, np.ndarray], np.ndarray]:
        """Storage columns and counters; np.zeros maps zero pages lazily, touched as it fills."""
        check_fits_in_memory(self.layout, self._capacity)
        columns = {
            name: np.zeros((self._slots, *spec.shape), spec.dtype)
            for name, spec in self.layout.columns().items()
        }
        return columns, np.array([0, -1, 0], np.int64)  # HEAD, BEGIN, SIZE

    @staticmethod
    def estimate_bytes(
        observation_space: spaces.Space,
        action_space: spaces.Space,
        capacity: int,
        extras: Any = None,
    ) -> int:
        """Bytes of storage a buffer with these spaces and capacity allocates (nothing is
        allocated: sweeps size their workers with it)."""
        layout = SlotLayout.of(observation_space, action_space, extras)
        return layout.buffer_bytes(positive_int(capacity, "capacity"))

    @property
    def capacity(self) -> int:
        """Transitions held when every transition continues the previous one."""
        return self._capacity

    @property
    def size(self) -> int:
        """The number of held transitions."""
        return int(self._counters[SIZE])

    @property
    def slots_used(self) -> int:
        """Slots holding an observation (at most ``capacity + 1``)."""
        return min(int(self._counters[HEAD]), self._slots)

    @property
    def added(self) -> int:
        """Slots written since the buffer was created (``head``; it only grows)."""
        return int(self._counters[HEAD])

    def __len__(self) -> int:  # the number of held transitions
        return int(self._counters[SIZE])

    def __repr__(self) -> str:
        layout = {k: (s.shape, str(s.dtype)) for k, s in self.layout.obs.items()}
        extras = f", extras={list(self.layout.extras)}" if self.layout.extras else ""
        return (
            f"{type(self).__name__}(size={self.size}, capacity={self._capacity}, obs={layout}, "
            f"action_dim={self.layout.action_dim}{extras}, device='{self.device}')"
        )

    def add(
        self,
        obs: Any,
        action: Any,
        reward: float,
        next_obs: Any,
        terminated: bool,
        truncated: bool,
        extras: Mapping[str, Any] | None = None,
    ) -> None:
        """Copies one transition into storage (later changes to the caller's arrays do nothing).

        Args:
            obs: ``x_t``, an array of the observation shape (a dict of them for Dict spaces).
            action: ``a_t``, of the action space's shape or flattened ``(action_dim,)``.
            reward: ``r_t``, raw (unscaled).
            next_obs: ``x_{t+1}``. At a truncation (and a termination) this must be the *real*
                final observation that ``step`` returned (or an autoresetting vector env's
                ``info`` final observation), never the observation of the following ``reset``.
            terminated: ``x_{t+1}`` is terminal: the critic does not bootstrap from it.
            truncated: the episode was cut (time limit): the critic still bootstraps.
            extras: a value for every declared extra column.

        Raises:
            ValueError: on a wrong shape, missing/extra Dict keys or extra columns, or a float
                value for an integer field; nothing is written then.
        """
        obs_arrays = observation_arrays(self.layout.obs, self._is_dict, obs, "obs")
        next_arrays = observation_arrays(self.layout.obs, self._is_dict, next_obs, "next_obs")
        action_array = np.asarray(action, dtype=SCALAR_DTYPE)
        if action_array.shape not in (self._act_shape, (self.layout.action_dim,)):
            raise ValueError(
                f"action has shape {action_array.shape}, expected {self._act_shape} "
                f"or ({self.layout.action_dim},)"
            )
        extra_arrays = extra_arrays_of(self.layout.extras, extras)
        counters, slots = self._counters, self._slots
        head = int(counters[HEAD])
        newest = (head - 1) % slots  # compared as stored: a float64 obs shares a slot too
        continues = head > 0 and all(
            np.array_equal(array.astype(self._obs[k].dtype, copy=False), self._obs[k][newest])
            for k, array in obs_arrays.items()
        )
        g = head - 1 if continues else head  # the slot of this transition
        counters[BEGIN] = g + 1  # readers redraw rows of the slots about to be overwritten
        if not continues:
            self._claim(g)
            for key, array in obs_arrays.items():
                self._obs[key][g % slots] = array  # item assignment copies
        self._claim(g + 1)
        row, columns = g % slots, self._columns
        columns["action"][row] = action_array.reshape(self.layout.action_dim)
        columns["reward"][row] = reward
        columns["terminated"][row] = bool(terminated)
        columns["truncated"][row] = bool(truncated)
        for name, array in extra_arrays.items():
            columns[f"extra.{name}"][row] = array
        for key, array in next_arrays.items():
            self._obs[key][(g + 1) % slots] = array
        columns["valid"][row] = True
        counters[SIZE] += 1
        counters[HEAD] = g + 2  # published last: everything below is complete

    def _claim(self, g: int) -> None:  # before slot g is written, g - slots' transition goes
        row = g % self._slots
        if self._columns["valid"][row]:
            self._columns["valid"][row] = False
            self._counters[SIZE] -= 1

    def sample(self, batch_size: int) -> Batch:
        """Draws ``batch_size`` held transitions uniformly, with replacement.

        Returns:
            A :class:`Batch` of fresh tensors on ``device``: ``obs``/``next_obs``
            ``(B, *obs_shape)`` in the stored dtype (dicts for Dict spaces), ``action``
            ``(B, action_dim)``, ``reward``/``terminated``/``truncated`` ``(B,)``, float32,
            ``extras`` ``{name: (B, *shape)}`` in the declared dtypes.

        Raises:
            ValueError: if the buffer is empty or ``batch_size`` is not a positive int.
        """
        batch_size = positive_int(batch_size, "batch_size")
        rows = self._sample_rows(batch_size)
        return Batch(
            obs=self._to_obs(self._split_obs(rows, "")),
            action=self._tensor(rows["action"]),
            reward=self._tensor(rows["reward"]),
            next_obs=self._to_obs(self._split_obs(rows, "next.")),
            terminated=self._tensor(rows["terminated"].astype(SCALAR_DTYPE)),
            truncated=self._tensor(rows["truncated"].astype(SCALAR_DTYPE)),
            extras={name: self._tensor(rows[f"extra.{name}"]) for name in self.layout.extras},
        )

    def _sample_rows(self, n: int) -> dict[str, np.ndarray]:
        """Gathers ``n`` uniformly drawn held transitions; rows that a concurrent writer
        began to overwrite while they were gathered are drawn again."""
        result: dict[str, np.ndarray] | None = None
        todo = np.arange(n)
        for _ in range(_MAX_LAPS):
            if not todo.size:
                break
            g = self._draw(todo.size)
            part = self._gather(g)
            begin = int(self._counters[BEGIN])  # read after the gather
            if result is None and int(g.min()) + self._slots > begin:
                return part  # every row intact: the only case without a concurrent writer
            intact = g + self._slots > begin
            if result is None:
                result = part
            else:
                for name, rows in part.items():
                    result[name][todo[intact]] = rows[intact]
            todo = todo[~intact]
        if todo.size or result is None:
            raise RuntimeError(
                f"the writer overwrote the rows being sampled {_MAX_LAPS} times in a row: the "
                "ring is too small for this batch size and rate of adds; use a larger capacity"
            )
        return result

    def _draw(self, n: int) -> np.ndarray:
        """``n`` global slots of held transitions, uniformly, by rejection of the slots that
        hold none (final observations, the newest slot)."""
        valid = self._columns["valid"]
        while True:
            head = int(self._counters[HEAD])
            low, high = max(0, head - self._slots), head - 1
            if self._counters[SIZE] == 0 or high <= low:
                raise ValueError("cannot sample from an empty ReplayBuffer: add transitions first")
            g = self._rng.integers(low, high, size=n)
            ok = valid.take(g % self._slots)
            for _ in range(_MAX_ROUNDS):
                if ok.all():
                    return g
                redo = np.flatnonzero(~ok)
                g[redo] = self._rng.integers(low, high, size=redo.size)
                ok[redo] = valid.take(g[redo] % self._slots)

    def _gather(self, g: np.ndarray) -> dict[str, np.ndarray]:
        """Rows of slots ``g``: every transition column, the observations and, under
        ``next.<name>``, the observations of the next slots."""
        row = g % self._slots  # ndarray.take: measured faster than fancy indexing or out=
        next_row = row + 1
        next_row[next_row == self._slots] = 0
        rows = {
            name: array.take(row, axis=0)
            for name, array in self._columns.items()
            if name != "valid"  # valid by construction (or redrawn)
        }
        for name in self._obs_columns.values():
            rows["next." + name] = self._columns[name].take(next_row, axis=0)
        return rows

    def contents(self) -> dict[str, Any]:
        """Every held transition as numpy arrays, oldest first (copies). Like :meth:`save`,
        call it from the writer (or while the writer pauses): it does not redraw rows.

        Returns ``{"obs", "action", "reward", "next_obs", "terminated", "truncated",
        "extras"}``; ``obs``/``next_obs`` are dicts for Dict spaces, ``extras`` a dict.
        """
        head = int(self._counters[HEAD])
        g = np.arange(max(0, head - self._slots), max(head - 1, 0))
        g = g[self._columns["valid"].take(g % self._slots)]
        rows = self._gather(g)
        return {
            "obs": self._obs_dict(self._split_obs(rows, "")),
            "action": rows["action"],
            "reward": rows["reward"],
            "next_obs": self._obs_dict(self._split_obs(rows, "next.")),
            "terminated": rows["terminated"],
            "truncated": rows["truncated"],
            "extras": {name: rows[f"extra.{name}"] for name in self.layout.extras},
        }

    def save(self, path: str | os.PathLike[str]) -> None:
        """Writes the held slots, counters and RNG state to one ``.npz`` file at ``path``
        (from the writer, or while the writer pauses).

        No suffix is added to ``path``. Checkpoints use :class:`~rtrl.buffers.BufferStore`
        instead, which writes only what was added since the previous checkpoint.
        """
        persistence.save_snapshot(path, self)

    def load(self, path: str | os.PathLike[str]) -> None:
        """Replaces contents, counters and RNG state with those saved at ``path`` by
        :meth:`save` (or by rtrl 0.1/0.2: their transitions are added again in order), so
        that ``add`` and ``sample`` continue exactly as in the saved buffer.

        Raises:
            FileNotFoundError: if there is no file at ``path``.
            ValueError: naming the mismatch (capacity, observation layout, action size), with
                the buffer unchanged; or naming the path, for a corrupt or truncated file.
        """
        persistence.load_snapshot(path, self)

    def clear(self) -> None:
        """Forgets every transition (the storage and the generator's state are kept)."""
        self._columns["valid"][:] = False
        self._counters[:] = (0, -1, 0)  # HEAD, BEGIN, SIZE

    def _tensor(self, array: np.ndarray) -> torch.Tensor:
        """A fresh gathered array as a tensor on the device (no copy on the CPU)."""
        tensor = torch.from_numpy(array)
        # A pageable CPU source is consumed before .to() returns, so no copy can be in flight
        # when the array is freed; pinned staging would be a further CUDA-only speed-up.
        return tensor if self.device.type == "cpu" else tensor.to(self.device)

    def _split_obs(self, rows: dict[str, np.ndarray], prefix: str) -> dict[str, np.ndarray]:
        # the gathered observations (prefix "") or next observations ("next.") by key
        return {key: rows[prefix + name] for key, name in self._obs_columns.items()}

    def _to_obs(self, arrays: dict[str, np.ndarray]) -> Observation:
        if not self._is_dict:
            return self._tensor(arrays[FLAT_KEY])
        return {key: self._tensor(array) for key, array in arrays.items()}

    def _obs_dict(self, arrays: dict[str, np.ndarray]) -> Any:
        return arrays if self._is_dict else arrays[FLAT_KEY]
