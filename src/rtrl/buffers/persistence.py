"""Replay memory contents on disk: one uncompressed ``.npz`` per buffer, for checkpoints.

Layout of the file (``FORMAT_VERSION`` 1): a member ``meta``, a 0-d unicode array holding
JSON ``{"format_version", "capacity", "size", "pos", "rng_state", "fields"}`` where
``fields`` lists ``[name, row_shape, dtype_str]`` in storage order, and one member per field,
named by its index (``"0"``, ``"1"``, ...; Dict keys may hold any character), holding only
the ``size`` stored rows. Everything loads with ``allow_pickle=False``: no code runs on load.
The RNG state is the ``bit_generator.state`` dict, whose 128-bit integers JSON keeps exact.
"""

from __future__ import annotations

import json
import os
import zipfile
from collections.abc import Mapping
from types import TracebackType
from typing import Any, NamedTuple

import numpy as np

FORMAT_VERSION = 1

# What numpy and zipfile raise on a damaged, truncated or foreign file.
_READ_ERRORS = (OSError, EOFError, ValueError, KeyError, TypeError, zipfile.BadZipFile)


class BufferMeta(NamedTuple):
    """The scalars a buffer saves beside its arrays.

    Attributes:
        capacity: rows of each full storage array.
        size: stored transitions (the saved rows of each field).
        pos: the slot the next ``add`` writes.
        rng_state: ``numpy.random.Generator.bit_generator.state`` of the sampling generator.
    """

    capacity: int
    size: int
    pos: int
    rng_state: dict[str, Any]


def _layout(fields: Mapping[str, np.ndarray]) -> list[list[Any]]:
    """``[name, row_shape, dtype_str]`` per field, as stored in (and compared with) the file."""
    return [[name, list(array.shape[1:]), array.dtype.str] for name, array in fields.items()]


def save(path: str | os.PathLike[str], fields: Mapping[str, np.ndarray], meta: BufferMeta) -> None:
    """Writes the first ``meta.size`` rows of every field, and ``meta``, to ``path``.

    Args:
        path: the file, written exactly there (``np.savez`` would append ``.npz`` to a name).
        fields: ``{name: (capacity, *row_shape) array}``, the full storage.
        meta: capacity, size, position and RNG state.
    """
    header = {"format_version": FORMAT_VERSION, **meta._asdict(), "fields": _layout(fields)}
    # Typed Any: savez's own keyword arguments (allow_pickle) would clash with an ndarray dict.
    rows: dict[str, Any] = {str(i): array[: meta.size] for i, array in enumerate(fields.values())}
    with open(path, "wb") as file:
        np.savez(file, meta=np.array(json.dumps(header)), **rows)


class SavedBuffer:
    """A saved buffer, opened and checked against the buffer that is about to load it.

    Opening reads and validates only the metadata, so a mismatched file is refused before
    the loading buffer changes; :meth:`copy_into` then reads the rows. Use as a context manager.
    """

    def __init__(
        self, path: str | os.PathLike[str], fields: Mapping[str, np.ndarray], capacity: int
    ) -> None:
        """Opens ``path`` and checks it was saved by a buffer like ``fields``/``capacity``.

        Raises:
            FileNotFoundError: if there is no file.
            ValueError: naming the path, for a corrupt file or a mismatched layout/capacity.
        """
        self.path = os.fspath(path)
        try:
            self._file = np.load(self.path, allow_pickle=False)
        except FileNotFoundError:
            raise
        except _READ_ERRORS as error:
            raise self._corrupt(f"cannot open it ({error})") from error
        try:
            if not isinstance(self._file, np.lib.npyio.NpzFile):
                raise self._corrupt("it is a single array, not an .npz archive")
            header = self._read_header()
            self._check_compatible(header, fields, capacity)
        except BaseException:
            self.close()
            raise
        self.meta = BufferMeta(capacity, header["size"], header["pos"], header["rng_state"])

    def _corrupt(self, what: str) -> ValueError:
        return ValueError(f"{self.path}: not a valid replay buffer file: {what}")

    def _read_header(self) -> dict[str, Any]:
        """The parsed ``meta`` member, with its entries type-checked."""
        try:
            header = json.loads(str(self._file["meta"][()]))
            ints = [header[key] for key in ("format_version", "capacity", "size", "pos")]
            if not all(type(value) is int for value in ints):
                raise TypeError("format_version, capacity, size and pos must be ints")
            np.random.PCG64().state = header["rng_state"]  # refuses a malformed state
            layout = [
                [str(name), [int(d) for d in shape], np.dtype(dtype).str]
                for name, shape, dtype in header["fields"]
            ]
        except _READ_ERRORS as error:
            raise self._corrupt(f"bad metadata ({type(error).__name__}: {error})") from error
        return {**header, "fields": layout}

    def _check_compatible(
        self, header: dict[str, Any], fields: Mapping[str, np.ndarray], capacity: int
    ) -> None:
        """Refuses another format, capacity or layout, naming what differs."""
        if header["format_version"] != FORMAT_VERSION:
            raise ValueError(
                f"{self.path}: replay buffer format version {header['format_version']} is "
                f"not supported (this version reads {FORMAT_VERSION})"
            )
        if header["capacity"] != capacity:
            raise ValueError(
                f"{self.path}: saved with capacity {header['capacity']:,}, "
                f"this buffer has capacity {capacity:,}"
            )
        saved = {name: (tuple(shape), np.dtype(dtype)) for name, shape, dtype in header["fields"]}
        expected = {name: (tuple(shape), np.dtype(dtype)) for name, shape, dtype in _layout(fields)}
        if saved.keys() != expected.keys():
            raise ValueError(
                f"{self.path}: saved fields {sorted(saved)} differ from this buffer's "
                f"{sorted(expected)} (another observation space?)"
            )
        for name, (shape, dtype) in expected.items():
            if saved[name] != (shape, dtype):
                raise ValueError(
                    f"{self.path}: field {name!r} was saved with shape {saved[name][0]} and "
                    f"dtype {saved[name][1]}, this buffer stores shape {shape}, dtype {dtype}"
                )
        size, pos = header["size"], header["pos"]
        # Until the ring wraps, the next slot is the next free one; afterwards it can be any.
        full = size == capacity
        if not (0 <= size <= capacity and 0 <= pos < capacity and (full or pos == size)):
            raise self._corrupt(f"size {size} and position {pos} are inconsistent")

    def copy_into(self, fields: Mapping[str, np.ndarray]) -> None:
        """Reads each saved field into the first ``size`` rows of the matching storage array.

        Raises:
            ValueError: naming the path and member, if a member is missing, truncated or
                disagrees with the metadata (earlier fields may already be overwritten).
        """
        size = self.meta.size
        for i, (name, storage) in enumerate(fields.items()):
            try:
                rows = self._file[str(i)]
            except _READ_ERRORS as error:
                raise self._corrupt(f"cannot read field {name!r} ({error})") from error
            if rows.shape != (size, *storage.shape[1:]) or rows.dtype != storage.dtype:
                raise self._corrupt(
                    f"field {name!r} holds {rows.shape} {rows.dtype}, the metadata says "
                    f"{(size, *storage.shape[1:])} {storage.dtype}"
                )
            storage[:size] = rows

    def close(self) -> None:
        """Closes the archive (``np.load`` keeps the file open for lazy member reads)."""
        if isinstance(self._file, np.lib.npyio.NpzFile):
            self._file.close()

    def __enter__(self) -> SavedBuffer:
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        traceback: TracebackType | None,
    ) -> None:
        self.close()
