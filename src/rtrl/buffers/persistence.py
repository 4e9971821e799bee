"""Replay memory on disk: row files of global slot ranges, one-file snapshots, legacy files.

A *row file* is an uncompressed ``.npz`` holding a range of a buffer's slots: member ``meta``
(a 0-d unicode array of JSON ``{"format_version", "obs_rows": [a, b], "transition_rows":
[c, b], "columns"}``, ``columns`` listing ``[name, row_shape, dtype_str]`` in storage order)
and one member per column, named by its index (Dict keys may hold any character), with the
observations of slots ``[a, b)`` and the transition columns of slots ``[c, b)``. Everything
loads with ``allow_pickle=False``: no code runs on load.

A *snapshot* (:meth:`ReplayBuffer.save`) is a row file of every written slot whose meta also
holds the buffer's state: ``capacity``, ``head``, ``size`` and the sampling generator's
``rng_state`` (``bit_generator.state``, whose 128-bit integers JSON keeps exact). The
incremental checkpoint store (:mod:`rtrl.buffers.store`) writes row files of the new slots
and a manifest with the same state.

``FORMAT_VERSION`` 2 is the slot layout (each observation once). Version 1 files (rtrl 0.1
and 0.2: ``obs`` and ``next_obs`` stored apart, members of the ``size`` stored rows, ring
position ``pos``) are read by adding their transitions again, oldest first.
"""

from __future__ import annotations

import json
import os
import zipfile
from collections.abc import Iterator
from contextlib import contextmanager
from typing import TYPE_CHECKING, Any

import numpy as np

from rtrl.buffers.specs import FLAT_KEY, SCALAR_DTYPE

if TYPE_CHECKING:
    from rtrl.buffers.replay import ReplayBuffer

FORMAT_VERSION = 2
LEGACY_VERSION = 1

# What numpy and zipfile raise on a damaged, truncated or foreign file.
READ_ERRORS = (OSError, EOFError, ValueError, KeyError, TypeError, zipfile.BadZipFile)


def layout_of(buffer: ReplayBuffer) -> list[list[Any]]:
    """``[name, row_shape, dtype_str]`` per stored column, as files store (and compare) it."""
    return [
        [name, list(spec.shape), spec.dtype.str] for name, spec in buffer.layout.columns().items()
    ]


def buffer_state(buffer: ReplayBuffer) -> dict[str, Any]:
    """The scalars saved beside the rows: format, capacity, counters, RNG state, columns."""
    return {
        "format_version": FORMAT_VERSION,
        "capacity": buffer.capacity,
        "head": buffer.added,
        "size": buffer.size,
        "rng_state": dict(buffer._rng.bit_generator.state),
        "columns": layout_of(buffer),
    }


def check_state(state: Any, buffer: ReplayBuffer, where: str) -> dict[str, Any]:
    """``state`` (parsed JSON) type-checked and compared with ``buffer``; the ValueError
    names ``where`` and what differs. Nothing in ``buffer`` changes."""
    try:
        ints = [state[key] for key in ("format_version", "capacity", "head", "size")]
        if not all(type(value) is int for value in ints):
            raise TypeError("format_version, capacity, head and size must be ints")
        if state["format_version"] != FORMAT_VERSION:
            raise _Unsupported(state["format_version"])
        np.random.PCG64().state = state["rng_state"]  # refuses a malformed state
        columns = _parse_columns(state["columns"])
    except _Unsupported as error:
        raise ValueError(
            f"{where}: replay buffer format version {error.args[0]} is not supported "
            f"(this version reads {FORMAT_VERSION})"
        ) from None
    except READ_ERRORS as error:
        raise corrupt(where, f"bad metadata ({type(error).__name__}: {error})") from error
    if state["capacity"] != buffer.capacity:
        raise ValueError(
            f"{where}: saved with capacity {state['capacity']:,}, "
            f"this buffer has capacity {buffer.capacity:,}"
        )
    check_columns(columns, layout_of(buffer), where)
    head, size = state["head"], state["size"]
    empty = head == size == 0
    if not (empty or (head >= 2 and 1 <= size <= min(buffer.capacity, head - 1))):
        raise corrupt(where, f"size {size} and head {head} are inconsistent")
    return {**state, "columns": columns}


class _Unsupported(Exception):
    pass


def _parse_columns(columns: Any) -> list[list[Any]]:
    return [
        [str(name), [int(d) for d in shape], np.dtype(dtype).str] for name, shape, dtype in columns
    ]


def check_columns(saved: list[list[Any]], expected: list[list[Any]], where: str) -> None:
    """Refuses saved columns that differ from the buffer's, naming the first difference."""
    saved_map = {name: (tuple(shape), np.dtype(dtype)) for name, shape, dtype in saved}
    expected_map = {name: (tuple(shape), np.dtype(dtype)) for name, shape, dtype in expected}
    if saved_map.keys() != expected_map.keys():
        raise ValueError(
            f"{where}: saved fields {sorted(saved_map)} differ from this buffer's "
            f"{sorted(expected_map)} (another observation space or other extra columns?)"
        )
    for name, (shape, dtype) in expected_map.items():
        if saved_map[name] != (shape, dtype):
            raise ValueError(
                f"{where}: field {name!r} was saved with shape {saved_map[name][0]} and "
                f"dtype {saved_map[name][1]}, this buffer stores shape {shape}, dtype {dtype}"
            )


def corrupt(where: str, what: str) -> ValueError:
    return ValueError(f"{where}: not a valid replay buffer file: {what}")


def write_rows(
    file: Any, buffer: ReplayBuffer, obs_rows: range, transition_rows: range, **meta: Any
) -> None:
    """Writes the observations of slots ``obs_rows`` and the transition columns of slots
    ``transition_rows`` (global indices, all written and not yet overwritten) to ``file``."""
    header = {
        "format_version": FORMAT_VERSION,
        "obs_rows": [obs_rows.start, obs_rows.stop],
        "transition_rows": [transition_rows.start, transition_rows.stop],
        "columns": layout_of(buffer),
        **meta,
    }
    obs_names = set(buffer.layout.obs_columns())
    slots = buffer.capacity + 1
    members: dict[str, Any] = {}
    for i, (name, column) in enumerate(buffer._columns.items()):
        rows = obs_rows if name in obs_names else transition_rows
        members[str(i)] = column.take(np.arange(rows.start, rows.stop) % slots, axis=0)
    # Typed Any: savez's own keyword arguments (allow_pickle) would clash with a dict of arrays.
    np.savez(file, meta=np.array(json.dumps(header)), **members)


@contextmanager
def open_rows(path: str | os.PathLike[str]) -> Iterator[tuple[dict[str, Any], Any]]:
    """Opens a row file: yields its parsed ``meta`` and the archive (members read lazily).

    Raises:
        FileNotFoundError: if there is no file.
        ValueError: naming the path, for a file that is not a replay buffer file.
    """
    where = os.fspath(path)
    try:
        archive = np.load(where, allow_pickle=False)
    except FileNotFoundError:
        raise
    except READ_ERRORS as error:
        raise corrupt(where, f"cannot open it ({error})") from error
    try:
        if not isinstance(archive, np.lib.npyio.NpzFile):
            raise corrupt(where, "it is a single array, not an .npz archive")
        try:
            meta = json.loads(str(archive["meta"][()]))
            if not isinstance(meta, dict):
                raise TypeError("meta is not an object")
        except READ_ERRORS as error:
            raise corrupt(where, f"bad metadata ({type(error).__name__}: {error})") from error
        yield meta, archive
    finally:
        if isinstance(archive, np.lib.npyio.NpzFile):
            archive.close()


def read_rows(path: str | os.PathLike[str], buffer: ReplayBuffer, live: range) -> None:
    """Copies the rows of the row file at ``path`` that lie in the global slot range ``live``
    into ``buffer``'s storage (the counters are the caller's).

    Raises:
        ValueError: naming the path, for a damaged file or one of another layout.
    """
    where = os.fspath(path)
    with open_rows(path) as (meta, archive):
        try:
            ranges = {key: range(*map(int, meta[key])) for key in ("obs_rows", "transition_rows")}
            columns = _parse_columns(meta["columns"])
        except READ_ERRORS as error:
            raise corrupt(where, f"bad metadata ({type(error).__name__}: {error})") from error
        check_columns(columns, layout_of(buffer), where)
        obs_names = set(buffer.layout.obs_columns())
        slots = buffer.capacity + 1
        for i, (name, column) in enumerate(buffer._columns.items()):
            rows = ranges["obs_rows" if name in obs_names else "transition_rows"]
            try:
                data = archive[str(i)]
            except READ_ERRORS as error:
                raise corrupt(where, f"cannot read field {name!r} ({error})") from error
            if data.shape != (len(rows), *column.shape[1:]) or data.dtype != column.dtype:
                raise corrupt(
                    where,
                    f"field {name!r} holds {data.shape} {data.dtype}, the metadata says "
                    f"{(len(rows), *column.shape[1:])} {column.dtype}",
                )
            keep = np.arange(max(rows.start, live.start), min(rows.stop, live.stop))
            column[keep % slots] = data[keep - rows.start]


def restore(buffer: ReplayBuffer, state: dict[str, Any]) -> None:
    """Sets ``buffer``'s counters and generator from a checked ``state`` (rows already read)."""
    head = state["head"]
    buffer._counters[:] = (head, head - 1, state["size"])
    buffer._rng.bit_generator.state = state["rng_state"]


def live_range(buffer: ReplayBuffer, head: int) -> range:
    """Global slots a buffer with ``head`` written slots still holds."""
    return range(max(0, head - buffer.capacity - 1), head)


def save_snapshot(path: str | os.PathLike[str], buffer: ReplayBuffer) -> None:
    """Writes every written slot and the buffer's state to the one file ``path``."""
    live = live_range(buffer, buffer.added)
    with open(path, "wb") as file:
        write_rows(file, buffer, live, live, **_state_only(buffer))


def _state_only(buffer: ReplayBuffer) -> dict[str, Any]:
    state = buffer_state(buffer)
    del state["format_version"], state["columns"]  # write_rows writes them
    return state


def load_snapshot(path: str | os.PathLike[str], buffer: ReplayBuffer) -> None:
    """Replaces ``buffer``'s contents with the snapshot (or version-1 file) at ``path``.

    A mismatched file is refused before the buffer changes; damage found in the rows leaves
    it empty.
    """
    where = os.fspath(path)
    with open_rows(path) as (meta, archive):
        if meta.get("format_version") == LEGACY_VERSION:
            _load_legacy(where, meta, archive, buffer)
            return
        state = check_state(meta, buffer, where)
        live = live_range(buffer, state["head"])
        if meta.get("obs_rows") != [live.start, live.stop]:
            raise corrupt(
                where,
                f"it holds the slots range{tuple(meta.get('obs_rows', ()))}, its head says {live}",
            )
    buffer.clear()
    read_rows(path, buffer, live_range(buffer, state["head"]))
    restore(buffer, state)


def _load_legacy(where: str, meta: dict[str, Any], archive: Any, buffer: ReplayBuffer) -> None:
    """Adds the transitions of a version-1 file to ``buffer``, oldest first."""
    try:
        capacity, size, pos = (int(meta[key]) for key in ("capacity", "size", "pos"))
        np.random.PCG64().state = meta["rng_state"]
        columns = _parse_columns(meta["fields"])
    except READ_ERRORS as error:
        raise corrupt(where, f"bad metadata ({type(error).__name__}: {error})") from error
    if buffer.layout.extras:
        raise ValueError(
            f"{where}: a version-1 replay buffer file holds no extra columns, this buffer "
            f"declares {sorted(buffer.layout.extras)}"
        )
    obs_layout = [
        [name, list(spec.shape), spec.dtype.str]
        for name, spec in buffer.layout.obs_columns().items()
    ]
    expected = obs_layout + [[f"next_{name}", *rest] for name, *rest in obs_layout]
    expected += [["action", [buffer.layout.action_dim], SCALAR_DTYPE.str]]
    expected += [[name, [], SCALAR_DTYPE.str] for name in ("reward", "terminated", "truncated")]
    check_columns(columns, expected, where)
    try:
        saved = {str(column[0]): archive[str(i)] for i, column in enumerate(columns)}
    except READ_ERRORS as error:
        raise corrupt(where, f"cannot read its fields ({error})") from error
    if any(len(rows) != size for rows in saved.values()):
        raise corrupt(where, f"its fields do not all hold {size} rows")
    order = np.r_[pos:size, 0:pos] if size == capacity else np.arange(size)
    keys = list(buffer.layout.obs)
    buffer.clear()
    for i in order:
        obs = {k: saved[f"obs.{k}" if k else "obs"][i] for k in keys}
        next_obs = {k: saved[f"next_obs.{k}" if k else "next_obs"][i] for k in keys}
        buffer.add(
            obs if keys != [FLAT_KEY] else obs[FLAT_KEY],
            saved["action"][i],
            float(saved["reward"][i]),
            next_obs if keys != [FLAT_KEY] else next_obs[FLAT_KEY],
            bool(saved["terminated"][i]),
            bool(saved["truncated"][i]),
        )
    buffer._rng.bit_generator.state = meta["rng_state"]
