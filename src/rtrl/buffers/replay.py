"""Preallocated ring-buffer replay memory, sampled uniformly into typed :class:`Batch` es.

Storage is numpy, one ``(capacity, *shape)`` array per field, in the observation space's own
dtype (uint8 images stay uint8, in storage and in sampled tensors; agents normalise). Actions,
rewards and the two episode-end flags are float32. ``next_obs`` is stored explicitly, so the
real final observation of a truncated episode is kept (docs/design.md, "Truncation").
The ``.npz`` file format of ``save``/``load`` is in :mod:`rtrl.buffers.persistence`.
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
    FieldSpec,
    action_dim,
    check_fits_in_memory,
    observation_specs,
    transition_bytes,
)


class ReplayBuffer:
    """Fixed-capacity replay memory of ``(x_t, a_t, r_t, x_{t+1}, terminated, truncated)``.

    When full, each ``add`` overwrites the oldest transition. ``sample`` draws uniformly with
    replacement using the buffer's own seeded ``numpy.random.Generator``, whose state is saved
    with the contents, so a loaded buffer continues with exactly the samples the original
    would have drawn.

    Sampled batches are *fresh* tensors: they never alias the storage nor each other, so a
    batch stays valid after later ``add``/``sample`` calls (prefetching, keeping a batch for
    logging, comparing two batches are all safe). Measured against gathering into reused
    preallocated outputs, that costs about 10 µs per ``sample(256)``; each field is gathered
    by one ``ndarray.take``.

    Example:
        >>> import numpy as np
        >>> from gymnasium import spaces
        >>> obs_space = spaces.Box(-1.0, 1.0, (3,), np.float32)
        >>> buffer = ReplayBuffer(obs_space, spaces.Box(-1.0, 1.0, (2,)), capacity=100)
        >>> buffer.add(np.zeros(3), np.ones(2), 1.0, np.ones(3), False, True)
        >>> batch = buffer.sample(4)
        >>> tuple(batch.obs.shape), tuple(batch.action.shape), batch.truncated.tolist()
        ((4, 3), (4, 2), [1.0, 1.0, 1.0, 1.0])
    """

    def __init__(
        self,
        observation_space: spaces.Space,
        action_space: spaces.Space,
        capacity: int,
        *,
        device: str | torch.device = "cpu",
        seed: int = 0,
    ) -> None:
        """Validates the spaces, refuses a capacity that cannot fit, then preallocates.

        Args:
            observation_space: Box/Discrete/MultiDiscrete/MultiBinary, or a flat Dict of those.
            action_space: a Box; actions are stored flattened, as float32 ``(action_dim,)``.
            capacity: the number of transitions kept (positive int).
            device: where sampled tensors go.
            seed: seed of the sampling generator (the run derives it from the run seed).

        Raises:
            ValueError: for a bad capacity or an unsupported space.
            InsufficientMemoryError: if the storage would exceed ``MEMORY_FRACTION`` of the
                available memory (the message suggests a capacity that fits).
        """
        capacity = _positive_int(capacity, "capacity")
        self._obs_specs = observation_specs(observation_space)
        self._act_dim = action_dim(action_space)
        self._act_shape = tuple(action_space.shape or ())
        self._is_dict = isinstance(observation_space, spaces.Dict)
        check_fits_in_memory(capacity, transition_bytes(self._obs_specs, self._act_dim))
        self._capacity = capacity
        self.device = torch.device(device)
        self._rng = np.random.default_rng(seed)
        # np.zeros maps fresh zero pages lazily: memory is only touched as the buffer fills.
        self._obs = {k: np.zeros((capacity, *s.shape), s.dtype) for k, s in self._obs_specs.items()}
        self._next_obs = {k: np.zeros_like(a) for k, a in self._obs.items()}
        self._action = np.zeros((capacity, self._act_dim), SCALAR_DTYPE)
        self._reward = np.zeros(capacity, SCALAR_DTYPE)
        self._terminated = np.zeros(capacity, SCALAR_DTYPE)
        self._truncated = np.zeros(capacity, SCALAR_DTYPE)
        self._pos = 0  # the slot the next transition goes to (the oldest one when full)
        self._size = 0

    @staticmethod
    def estimate_bytes(
        observation_space: spaces.Space, action_space: spaces.Space, capacity: int
    ) -> int:
        """Bytes of storage a buffer with these spaces and capacity allocates."""
        specs = observation_specs(observation_space)
        per_transition = transition_bytes(specs, action_dim(action_space))
        return _positive_int(capacity, "capacity") * per_transition

    @property
    def capacity(self) -> int:
        """The maximum number of stored transitions."""
        return self._capacity

    @property
    def size(self) -> int:
        """The number of stored transitions (``min(#added, capacity)``)."""
        return self._size

    def __len__(self) -> int:
        return self._size

    def __repr__(self) -> str:
        layout = {k: (s.shape, str(s.dtype)) for k, s in self._obs_specs.items()}
        return (
            f"ReplayBuffer(size={self._size}, capacity={self._capacity}, obs={layout}, "
            f"action_dim={self._act_dim}, device='{self.device}')"
        )

    def add(
        self,
        obs: Any,
        action: Any,
        reward: float,
        next_obs: Any,
        terminated: bool,
        truncated: bool,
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

        Raises:
            ValueError: on a wrong shape, missing/extra Dict keys, or a float observation for
                an integer field. Nothing is written then.
        """
        obs_arrays = self._as_arrays(obs, "obs")
        next_arrays = self._as_arrays(next_obs, "next_obs")
        action_array = np.asarray(action, dtype=SCALAR_DTYPE)
        if action_array.shape not in (self._act_shape, (self._act_dim,)):
            raise ValueError(
                f"action has shape {action_array.shape}, expected {self._act_shape} "
                f"or ({self._act_dim},)"
            )
        i = self._pos
        for key, array in obs_arrays.items():
            self._obs[key][i] = array  # item assignment copies: no aliasing of caller arrays
            self._next_obs[key][i] = next_arrays[key]
        self._action[i] = action_array.reshape(self._act_dim)
        self._reward[i] = reward
        self._terminated[i] = bool(terminated)
        self._truncated[i] = bool(truncated)
        self._pos = (i + 1) % self._capacity
        self._size = min(self._size + 1, self._capacity)

    def sample(self, batch_size: int) -> Batch:
        """Draws ``batch_size`` stored transitions uniformly, with replacement.

        Returns:
            A :class:`Batch` of fresh tensors on ``device``: ``obs``/``next_obs``
            ``(B, *obs_shape)`` in the stored dtype (dicts for Dict spaces), ``action``
            ``(B, action_dim)``, ``reward``/``terminated``/``truncated`` ``(B,)``, float32.

        Raises:
            ValueError: if the buffer is empty or ``batch_size`` is not a positive int.
        """
        batch_size = _positive_int(batch_size, "batch_size")
        if self._size == 0:
            raise ValueError("cannot sample from an empty ReplayBuffer: add transitions first")
        # Slots [0, size) are exactly the stored transitions, before and after wrap-around.
        idx = self._rng.integers(0, self._size, size=batch_size)
        return Batch(
            obs=self._gather_obs(self._obs, idx),
            action=self._gather(self._action, idx),
            reward=self._gather(self._reward, idx),
            next_obs=self._gather_obs(self._next_obs, idx),
            terminated=self._gather(self._terminated, idx),
            truncated=self._gather(self._truncated, idx),
        )

    def save(self, path: str | os.PathLike[str]) -> None:
        """Writes the stored transitions, position, capacity, layout and RNG state to ``path``.

        The file is an uncompressed ``.npz`` written exactly at ``path`` (no suffix added);
        only the filled part is saved. The layout is described in :mod:`rtrl.buffers.persistence`.
        """
        meta = persistence.BufferMeta(
            self._capacity, self._size, self._pos, dict(self._rng.bit_generator.state)
        )
        persistence.save(path, self._fields(), meta)

    def load(self, path: str | os.PathLike[str]) -> None:
        """Replaces contents, position and RNG state with those saved at ``path``.

        After loading, ``add`` and ``sample`` continue exactly as in the buffer that was saved.

        Raises:
            FileNotFoundError: if there is no file at ``path``.
            ValueError: naming the mismatch (capacity, observation layout, action size), with
                the buffer unchanged; or naming the path, for a corrupt or truncated file, with
                the buffer unchanged if the metadata is unreadable and left empty if the
                damage is in the transition data.
        """
        with persistence.SavedBuffer(path, self._fields(), self._capacity) as saved:
            self._pos = self._size = 0  # empty until every field has been read back
            saved.copy_into(self._fields())
            self._pos, self._size = saved.meta.pos, saved.meta.size
            self._rng.bit_generator.state = saved.meta.rng_state

    def _fields(self) -> dict[str, np.ndarray]:
        """All storage arrays by a stable name (``obs``, or ``obs.<key>`` for Dict spaces)."""
        fields = {f"obs.{k}" if k else "obs": a for k, a in self._obs.items()}
        fields |= {f"next_obs.{k}" if k else "next_obs": a for k, a in self._next_obs.items()}
        fields |= {
            "action": self._action,
            "reward": self._reward,
            "terminated": self._terminated,
            "truncated": self._truncated,
        }
        return fields

    def _as_arrays(self, obs: Any, name: str) -> dict[str, np.ndarray]:
        """Views ``obs`` as ``{key: array}`` and checks it against the layout (no copy yet)."""
        if not self._is_dict:
            items: Mapping[str, Any] = {FLAT_KEY: obs}
        elif not isinstance(obs, Mapping) or obs.keys() != self._obs_specs.keys():
            got = sorted(obs) if isinstance(obs, Mapping) else type(obs).__name__
            raise ValueError(f"{name} must be a dict with keys {list(self._obs_specs)}, got {got}")
        else:
            items = obs
        arrays = {key: np.asarray(items[key]) for key in self._obs_specs}
        for key, array in arrays.items():
            _check_entry(array, self._obs_specs[key], f"{name}[{key!r}]" if key else name)
        return arrays

    def _gather(self, storage: np.ndarray, idx: np.ndarray) -> torch.Tensor:
        """Rows ``idx`` of ``storage`` as a fresh ``(B, *row_shape)`` tensor on the device."""
        # ndarray.take allocates the result and gathers into it in one C call: measured faster
        # here than np.take(..., out=preallocated) (wrapper and out/mode handling) and than
        # fancy indexing; torch.from_numpy then shares that memory without copying.
        tensor = torch.from_numpy(storage.take(idx, axis=0))
        # A pageable CPU source is consumed before .to() returns, so no copy can be in flight
        # when the array is freed; pinned staging would be a further CUDA-only speed-up.
        return tensor if self.device.type == "cpu" else tensor.to(self.device)

    def _gather_obs(self, storage: dict[str, np.ndarray], idx: np.ndarray) -> Observation:
        if not self._is_dict:
            return self._gather(storage[FLAT_KEY], idx)
        return {key: self._gather(array, idx) for key, array in storage.items()}


def _positive_int(value: object, name: str) -> int:
    """``value`` as an int, or a ValueError that quotes it (bools and floats are refused)."""
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value <= 0:
        raise ValueError(f"{name} must be a positive int, got {value!r}")
    return int(value)


def _check_entry(array: np.ndarray, spec: FieldSpec, name: str) -> None:
    """Refuses an entry whose shape differs, or a float entry for an integer field (which
    would silently truncate, e.g. a [0, 1]-normalised image into uint8 zeros)."""
    if array.shape != spec.shape:
        raise ValueError(f"{name} has shape {array.shape}, expected {spec.shape}")
    if array.dtype.kind in "fc" and spec.dtype.kind in "iub":
        raise ValueError(f"{name} has dtype {array.dtype}, cannot store it as {spec.dtype}")
