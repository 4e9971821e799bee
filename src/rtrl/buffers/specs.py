"""What a replay memory stores per transition: array layouts derived from spaces, and their size.

A :class:`FieldSpec` is the per-transition shape and numpy dtype of one stored array. The
observation layout is a dict of them (one entry under the key ``""`` for a non-Dict space),
which the buffer turns into preallocated ``(capacity, *shape)`` arrays. The memory estimate
the available-memory probe and the refusal live here too, so that a buffer can be refused *before*
anything is allocated (docs/design.md, "Bad input").
"""

from __future__ import annotations

import math
import os
from typing import NamedTuple

import numpy as np
import torch
from gymnasium import spaces

#: Key of the single observation array of a non-Dict observation space.
FLAT_KEY = ""

#: Largest share of the currently available memory one buffer may claim; the rest is left
#: for torch, the environment and the OS (a buffer that swaps is slower than a smaller one).
MEMORY_FRACTION = 0.9

#: Stored dtype of actions, rewards and the two episode-end flags (``Batch`` contract).
SCALAR_DTYPE = np.dtype(np.float32)


class InsufficientMemoryError(MemoryError, ValueError):
    """A replay buffer would not fit in memory (a user error: it is also a ``ValueError``)."""


class FieldSpec(NamedTuple):
    """Per-transition layout of one stored array.

    Attributes:
        shape: shape of one entry, e.g. ``(84, 84, 3)``; the storage is ``(capacity, *shape)``.
        dtype: numpy dtype kept in storage *and* in sampled tensors (uint8 stays uint8).
    """

    shape: tuple[int, ...]
    dtype: np.dtype

    def nbytes(self) -> int:
        """Bytes of one entry."""
        return math.prod(self.shape) * self.dtype.itemsize


def _leaf_spec(space: spaces.Space, name: str) -> FieldSpec:
    """Layout of a non-Dict observation (sub-)space; ``name`` locates it in error messages."""
    if isinstance(space, spaces.Discrete):
        # Discrete/MultiDiscrete values are indices, kept exact as int64 (torch's index dtype).
        spec = FieldSpec((), np.dtype(np.int64))
    elif isinstance(space, spaces.MultiDiscrete):
        spec = FieldSpec(tuple(space.shape), np.dtype(np.int64))
    elif isinstance(space, (spaces.Box, spaces.MultiBinary)):
        spec = FieldSpec(tuple(space.shape), np.dtype(space.dtype))
    else:
        raise ValueError(
            f"ReplayBuffer cannot store observation space {name}={space!r}: supported are Box, "
            "Discrete, MultiDiscrete, MultiBinary and a flat Dict of those "
            "(Text, Graph, Sequence, Tuple and nested Dict spaces are not)"
        )
    try:
        torch.from_numpy(np.empty(0, dtype=spec.dtype))
    except TypeError as error:
        raise ValueError(
            f"ReplayBuffer cannot store observation space {name}={space!r}: torch has no "
            f"tensor dtype for numpy {spec.dtype}"
        ) from error
    return spec


def observation_specs(space: spaces.Space) -> dict[str, FieldSpec]:
    """Stored layout of an observation space.

    Args:
        space: a Box/Discrete/MultiDiscrete/MultiBinary space, or a Dict of those (one level).

    Returns:
        ``{key: FieldSpec}`` in the Dict's key order, or ``{FLAT_KEY: FieldSpec}``.

    Raises:
        ValueError: for any other space (the message names it).
    """
    if not isinstance(space, spaces.Dict):
        return {FLAT_KEY: _leaf_spec(space, "observation_space")}
    if not space.spaces:
        raise ValueError("ReplayBuffer cannot store an empty Dict observation space")
    return {key: _leaf_spec(sub, f"observation_space[{key!r}]") for key, sub in space.items()}


def action_dim(space: spaces.Space) -> int:
    """Number of float32 entries of one stored (flattened) action.

    Raises:
        ValueError: if ``space`` is not a Box (SAC and RTAC act in continuous spaces).
    """
    if not isinstance(space, spaces.Box):
        raise ValueError(
            f"ReplayBuffer stores Box actions only (as float32 vectors), got action_space={space!r}"
        )
    return math.prod(space.shape)


def transition_bytes(obs_specs: dict[str, FieldSpec], act_dim: int) -> int:
    """Bytes one stored transition takes: ``obs`` and ``next_obs``, action, reward and two flags."""
    obs_bytes = sum(spec.nbytes() for spec in obs_specs.values())
    return 2 * obs_bytes + (act_dim + 3) * SCALAR_DTYPE.itemsize


def available_memory_bytes() -> int | None:
    """Memory the system can still hand out without swapping, or ``None`` if unknown.

    Reads ``MemAvailable`` from ``/proc/meminfo`` (Linux: counts reclaimable page cache, unlike
    ``MemFree``), then falls back to ``sysconf`` free pages (other Unixes), then gives up.
    """
    try:
        with open("/proc/meminfo", encoding="ascii") as meminfo:
            for line in meminfo:
                if line.startswith("MemAvailable:"):
                    return int(line.split()[1]) * 1024  # the file counts kB
    except (OSError, ValueError, IndexError):
        pass
    try:
        return os.sysconf("SC_AVPHYS_PAGES") * os.sysconf("SC_PAGE_SIZE")
    except (AttributeError, OSError, ValueError):
        return None


def check_fits_in_memory(capacity: int, per_transition: int) -> None:
    """Refuses, before allocating, ``capacity`` transitions that exceed the memory budget.

    Raises:
        InsufficientMemoryError: with the needed and available sizes and the largest
            capacity that fits in ``MEMORY_FRACTION`` of the available memory.
    """
    available = available_memory_bytes()
    if available is None:  # unknown platform: allocate and let the OS decide
        return
    needed = capacity * per_transition
    budget = int(available * MEMORY_FRACTION)
    if needed > budget:
        raise InsufficientMemoryError(
            f"a replay buffer of capacity {capacity:,} needs {needed / 2**30:,.2f} GiB "
            f"({per_transition:,} bytes per transition), but only {available / 2**30:,.2f} GiB "
            f"of memory is available (at most {MEMORY_FRACTION:.0%} of it may be used); "
            f"use capacity <= {budget // per_transition:,}"
        )
