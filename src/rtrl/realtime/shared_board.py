"""Weight snapshots across processes: a seqlocked shared-memory block and the board on it.

- :class:`SnapshotBlock`: arrays of fixed shapes in one shared-memory block, written under
  a seqlock, so that a reader never keeps a half-written snapshot.
- :class:`SharedSnapshotBoard`: a :class:`~rtrl.realtime.learner.SnapshotBoard` on such a
  block, for a learner in another process (:mod:`rtrl.realtime.process_learner`); the
  acting process reads the newest complete version, built once per version.

Design: docs/realtime.md, "A learner in its own process".
"""

from __future__ import annotations

import contextlib
import math
import os
import time
import weakref
from collections.abc import Sequence
from multiprocessing import shared_memory
from typing import Any, NamedTuple

import numpy as np

from rtrl.buffers.shared import ALIGNMENT, attach_block, unlink_block
from rtrl.envs.seeding import derive_seed
from rtrl.nn.numpy_policy import NumpyPolicy
from rtrl.realtime.learner import Snapshot

#: The block's header, alone on its first cache line: the seqlock's sequence number (odd
#: while a writer writes) and the version of the snapshot the block holds.
SEQ, VERSION, HEADER = 0, 1, 8
READ_TRIES = 3  # reads of a block that a writer changed meanwhile, before keeping the old


class ArraySpec(NamedTuple):
    """Shape, dtype and memory order (``"C"`` or ``"F"``) of one array in a block; the order
    is kept so that a copy runs the same BLAS kernels, hence gives the same actions."""

    shape: tuple[int, ...]
    dtype: str
    order: str

    @classmethod
    def of(cls, array: np.ndarray) -> ArraySpec:
        fortran = array.flags.f_contiguous and not array.flags.c_contiguous
        return cls(tuple(array.shape), array.dtype.str, "F" if fortran else "C")


class SnapshotHandle(NamedTuple):
    """What another process needs to map a snapshot block: its name and its arrays."""

    name: str
    specs: tuple[ArraySpec, ...]


class SnapshotBlock:
    """Arrays of fixed shapes in one shared-memory block, written under a seqlock.

    One writer at a time (:meth:`write`): it makes the sequence number odd, writes the
    arrays and the version, then makes it even. A reader (:meth:`read`) copies the arrays
    between two reads of the sequence number and keeps the copy only if both are the same
    even number. Across processes this relies on x86-64's store order, as the shared replay
    buffer does (rtrl.buffers.shared). The creating process unlinks the block (:meth:`close`,
    collection or exit); an attached copy never does.
    """

    def __init__(self, block: shared_memory.SharedMemory, specs: Sequence[ArraySpec]) -> None:
        self.block, self.specs = block, tuple(specs)
        buf = block.buf
        assert buf is not None  # None only once closed
        self._header = np.frombuffer(buf, np.int64, HEADER)
        self._views = [
            np.frombuffer(buf, spec.dtype, math.prod(spec.shape), offset).reshape(
                spec.shape,
                order=spec.order,  # type: ignore[call-overload]
            )
            for spec, offset in zip(self.specs, _offsets(self.specs)[0], strict=True)
        ]
        self._finalizer: weakref.finalize[..., SnapshotBlock] | None = None

    @classmethod
    def create(cls, specs: Sequence[ArraySpec]) -> SnapshotBlock:
        """A new zeroed block for arrays of ``specs`` (sequence number 0, version 0)."""
        block = cls(shared_memory.SharedMemory(create=True, size=_offsets(specs)[1]), specs)
        block._finalizer = weakref.finalize(block, unlink_block, block.block, os.getpid())
        return block

    @classmethod
    def attach(cls, handle: SnapshotHandle) -> SnapshotBlock:
        """Maps the block of ``handle`` (``FileNotFoundError`` if it is gone)."""
        return cls(attach_block(handle.name), handle.specs)

    @property
    def seq(self) -> int:
        """The sequence number: even between writes, two more after each."""
        return int(self._header[SEQ])

    @property
    def version(self) -> int:
        """The version of the last complete write (of the one under way while ``seq`` is odd)."""
        return int(self._header[VERSION])

    def write(self, arrays: Sequence[np.ndarray], version: int) -> None:
        """Writes ``arrays`` (of the block's shapes, any memory order) as ``version``."""
        if len(arrays) != len(self._views):
            raise ValueError(f"the block holds {len(self._views)} arrays, got {len(arrays)}")
        seq = int(self._header[SEQ])
        self._header[SEQ] = seq + 1  # odd: readers keep their copy
        for view, array in zip(self._views, arrays, strict=True):
            view[...] = array
        self._header[VERSION] = version
        self._header[SEQ] = seq + 2  # even, published last

    def read(self) -> tuple[int, int, list[np.ndarray]] | None:
        """``(seq, version, copies)`` of the arrays, or None if a writer was writing."""
        seq = int(self._header[SEQ])
        if seq % 2:
            return None
        copies = [np.array(view, order="K") for view in self._views]
        version = int(self._header[VERSION])
        if int(self._header[SEQ]) != seq:  # written meanwhile: the copies may be torn
            return None
        return seq, version, copies

    def close(self) -> None:
        """Unmaps the block here (the views go first) and, in its creator, unlinks it."""
        if self._finalizer is not None:
            self._finalizer()
        self._header, self._views = np.zeros(HEADER, np.int64), []
        with contextlib.suppress(BufferError):  # a view still referenced elsewhere
            self.block.close()

    def __del__(self) -> None:
        # The views go first: SharedMemory's own __del__, if it ran first, would fail on them.
        self.close()


def _offsets(specs: Sequence[ArraySpec]) -> tuple[list[int], int]:
    """Each array's byte offset (after the header, on cache-line boundaries), and the size."""
    offsets, end = [], HEADER * 8
    for spec in specs:
        offsets.append(start := -(-end // ALIGNMENT) * ALIGNMENT)
        end = start + math.prod(spec.shape) * np.dtype(spec.dtype).itemsize
    return offsets, end


class ReaderHandle(NamedTuple):
    """What another process needs to read a :class:`SharedSnapshotBoard`'s snapshots
    (:meth:`SharedSnapshotBoard.attach`): staggered worker processes."""

    block: SnapshotHandle
    metadata: Any
    bounds: Any
    seed: int


class SharedSnapshotBoard:
    """A :class:`SnapshotBoard` whose snapshots cross processes through shared memory.

    A learner in another process writes the layers of ``policy``'s shapes into its block
    (:meth:`handle`, :class:`SnapshotBlock`); :attr:`latest` is the newest complete version
    as a ``NumpyPolicy`` copy, built once per version (during a write, the previous one).
    Snapshot ``v`` draws its noise with ``derive_seed(seed, "snapshot", v)``: from the
    version, which a resumed run continues, not from an update count that restarts.

    :meth:`publish` and setting :attr:`latest` write from this process (the thread learner,
    a restored run's snapshot): never while a learner process runs (one writer at a time).

    Args:
        policy: the first snapshot (shapes, metadata and action bounds of all of them).
        version: its version.
        seed: the run seed the snapshots' noise seeds derive from.
    """

    def __init__(self, policy: NumpyPolicy, version: int = 0, seed: int = 0) -> None:
        self.seed = seed
        self._metadata, self._bounds = policy.metadata, policy.action_bounds
        arrays = _arrays(policy)
        self._block: SnapshotBlock | None = SnapshotBlock.create([ArraySpec.of(a) for a in arrays])
        self._block.write(arrays, version)
        self._cache = (self._block.seq, Snapshot(version, policy))

    @property
    def handle(self) -> SnapshotHandle:
        """What a learner process needs to write the snapshots."""
        block = self._open()
        return SnapshotHandle(block.block.name, block.specs)

    @property
    def reader(self) -> ReaderHandle:
        """What another process needs to read the snapshots (:meth:`attach`)."""
        return ReaderHandle(self.handle, self._metadata, self._bounds, self.seed)

    @classmethod
    def attach(cls, reader: ReaderHandle) -> SharedSnapshotBoard:
        """A reading copy of the board of ``reader`` in this process: :attr:`latest` as the
        original's; it never writes, and closing it never unlinks the block."""
        board = cls.__new__(cls)
        board.seed, board._metadata, board._bounds = reader.seed, reader.metadata, reader.bounds
        board._block = SnapshotBlock.attach(reader.block)
        while (read := board._block.read()) is None:  # a writer is busy: a moment
            time.sleep(1e-4)
        seq, version, arrays = read
        board._cache = (seq, Snapshot(version, board._policy(version, arrays)))
        return board

    @property
    def latest(self) -> Snapshot:
        """The newest complete snapshot (after :meth:`close`: the last one read)."""
        seq, snapshot = self._cache
        if self._block is None or self._block.seq == seq:
            return snapshot
        for _ in range(READ_TRIES):
            read = self._block.read()
            if read is not None:
                seq, version, arrays = read
                snapshot = Snapshot(version, self._policy(version, arrays))
                self._cache = (seq, snapshot)  # one assignment: readers in threads agree
                return snapshot
        return snapshot  # a writer is busy: the previous complete snapshot, retried next call

    @latest.setter
    def latest(self, snapshot: Snapshot) -> None:
        self._write(snapshot.policy, snapshot.version)

    def _policy(self, version: int, arrays: list[np.ndarray]) -> NumpyPolicy:
        layers = list(zip(arrays[::2], arrays[1::2], strict=True))
        seed = derive_seed(self.seed, "snapshot", version)
        return NumpyPolicy(layers, seed=seed, metadata=self._metadata, action_bounds=self._bounds)

    def publish(self, policy: NumpyPolicy) -> int:
        """Make ``policy`` the newest snapshot; its version is one more than the last."""
        return self._write(policy, self._open().version + 1)

    def _write(self, policy: NumpyPolicy, version: int) -> int:
        block = self._open()
        block.write(_arrays(policy), version)
        self._cache = (block.seq, Snapshot(version, policy))
        return version

    def _open(self) -> SnapshotBlock:
        if self._block is None:
            raise ValueError("this SharedSnapshotBoard is closed")
        return self._block

    def close(self) -> None:
        """Unlinks the block; :attr:`latest` keeps the last snapshot read."""
        self.latest  # noqa: B018  (the newest one, read before the block goes)
        block, self._block = self._block, None
        if block is not None:
            block.close()


def _arrays(policy: NumpyPolicy) -> list[np.ndarray]:  # weight, bias, weight, bias, ...
    return [array for layer in policy.layers for array in layer]
