"""Incremental persistence of a replay buffer: append-only chunk files and a manifest.

A :class:`BufferStore` owns a folder of *chunk files* (row files of
:mod:`rtrl.buffers.persistence`, ``chunk-<start>-<stop>.npz``: the observations of global
slots ``[start, stop)`` and the transition columns of ``[start - 1, stop)``, since the
transition leaving slot ``start - 1`` was not yet complete when the previous chunk was
written). :meth:`BufferStore.save` writes one chunk of the slots written since the previous
save, durably, then a small *manifest* (JSON: the buffer's counters, generator state,
columns and the list of chunks still needed) at the path the caller gives, which for a
training checkpoint lies inside the checkpoint folder that one rename makes visible. So a
checkpoint writes only what is new, and a crash before that rename leaves the previous
checkpoint and every chunk it references intact. Chunks whose slots the ring has since
overwritten are left out of the manifest and deleted by :meth:`BufferStore.prune` once no
checkpoint references them. Restoring reads the manifest's chunks, oldest first.

A manifest may instead record that the buffer was *dropped* (a finished run that no longer
needs it, e.g. in a sweep): :meth:`BufferStore.load` then raises :class:`BufferDropped`.
"""

from __future__ import annotations

import itertools
import json
import os
import re
from pathlib import Path
from typing import Any, NamedTuple

from rtrl.buffers import persistence
from rtrl.buffers.replay import ReplayBuffer
from rtrl.durable import fsync_path, write_file_atomic, write_json_atomic

_CHUNK = re.compile(r"chunk-(\d+)-(\d+)\.npz")


class BufferDropped(ValueError):
    """The manifest records that the buffer was dropped (nothing is left to restore)."""


class Chunk(NamedTuple):
    """One chunk file: the slots ``[start, stop)`` it added (file name in the store folder)."""

    name: str
    start: int
    stop: int


class BufferStore:
    """The chunk folder of one buffer (see the module docstring).

    Example:
        >>> import tempfile, numpy as np
        >>> from pathlib import Path
        >>> from gymnasium import spaces
        >>> box = spaces.Box(-1.0, 1.0, (64,), np.float32)
        >>> buffer = ReplayBuffer(box, spaces.Box(-1.0, 1.0, (2,)), capacity=1000)
        >>> folder = Path(tempfile.mkdtemp())
        >>> store = BufferStore(folder / "chunks")
        >>> x = [np.full(64, t / 100, np.float32) for t in range(101)]
        >>> for t in range(100):
        ...     buffer.add(x[t], np.zeros(2), 0.0, x[t + 1], False, False)
        >>> first = store.save(buffer, folder / "a.json")  # 101 slots
        >>> buffer.add(x[100], np.zeros(2), 0.0, x[0], False, False)
        >>> second = store.save(buffer, folder / "b.json")  # 1 slot
        >>> sorted(path.name for path in (folder / "chunks").iterdir())
        ['chunk-000000000000-000000000101.npz', 'chunk-000000000101-000000000102.npz']
        >>> second < first / 3
        True
    """

    def __init__(self, folder: str | os.PathLike[str]) -> None:
        """A store writing its chunks into ``folder`` (created on the first save)."""
        self.folder = Path(folder)
        self._chunks: list[Chunk] = []
        self._saved_head = 0  # slots below this are in self._chunks' files

    def save(self, buffer: ReplayBuffer, manifest: str | os.PathLike[str]) -> int:
        """Writes a chunk of the slots added since the previous save (if any) and the manifest.

        Returns:
            The bytes written: the new chunk and the manifest.

        Raises:
            OSError: the chunk or manifest could not be written (e.g. the disk is full);
                nothing the previous manifest references is touched.
        """
        head = buffer.added
        live = persistence.live_range(buffer, head)
        start = max(self._saved_head, live.start)
        chunks = [chunk for chunk in self._chunks if chunk.stop > live.start]
        written = 0
        if head > start:
            if not self.folder.is_dir():
                self.folder.mkdir(parents=True)
                fsync_path(self.folder.parent)
            chunk = Chunk(f"chunk-{start:012d}-{head:012d}.npz", start, head)
            transitions = range(max(start - 1, live.start), head)
            written += write_file_atomic(
                self.folder / chunk.name,
                lambda file: persistence.write_rows(file, buffer, range(start, head), transitions),
            )
            chunks.append(chunk)
        state = {**persistence.buffer_state(buffer), "chunks": [list(c) for c in chunks]}
        written += write_json_atomic(Path(manifest), state)
        self._chunks, self._saved_head = chunks, head
        return written

    def save_dropped(self, buffer: ReplayBuffer, manifest: str | os.PathLike[str]) -> int:
        """Writes a manifest that records the buffer as dropped; :meth:`prune` then deletes
        every chunk. Returns the bytes written."""
        state = {**persistence.buffer_state(buffer), "dropped": True, "chunks": []}
        del state["rng_state"]
        self._chunks, self._saved_head = [], buffer.added
        return write_json_atomic(Path(manifest), state)

    def load(self, buffer: ReplayBuffer, manifest: str | os.PathLike[str]) -> None:
        """Replaces ``buffer``'s contents with those the manifest describes.

        Raises:
            FileNotFoundError: there is no manifest.
            BufferDropped: the manifest records a dropped buffer (``buffer`` is unchanged).
            ValueError: naming the file, for a damaged manifest or chunk, a missing chunk
                or another buffer layout; the buffer is unchanged unless a chunk's rows
                were damaged (it is then left empty).
        """
        where = os.fspath(manifest)
        try:
            data = json.loads(Path(manifest).read_text())
            if not isinstance(data, dict):
                raise TypeError("the manifest is not a JSON object")
        except FileNotFoundError:
            raise
        except (OSError, UnicodeDecodeError, ValueError, TypeError) as error:
            raise persistence.corrupt(where, f"unreadable manifest ({error})") from None
        if data.get("dropped") is True:
            raise BufferDropped(f"{where}: the replay buffer was dropped when the run finished")
        state = persistence.check_state(data, buffer, where)
        chunks = _parse_chunks(data.get("chunks"), where)
        live = persistence.live_range(buffer, state["head"])
        needed = [chunk for chunk in chunks if chunk.stop > live.start]
        covered = needed[0].start <= live.start if needed else state["head"] == 0
        if not covered or any(a.stop != b.start for a, b in itertools.pairwise(needed)):
            raise persistence.corrupt(where, f"its chunks do not cover the slots {live}")
        for chunk in needed:
            if not (self.folder / chunk.name).is_file():
                raise ValueError(f"{where}: its chunk {str(self.folder / chunk.name)!r} is missing")
        buffer.clear()
        for chunk in needed:
            persistence.read_rows(self.folder / chunk.name, buffer, live)
        persistence.restore(buffer, state)
        self._chunks, self._saved_head = needed, state["head"]

    def prune(self) -> list[str]:
        """Deletes the chunk files (and temporary files) that the last saved or loaded
        manifest does not reference; returns their names. Call it only once every
        manifest that might reference them is gone."""
        if not self.folder.is_dir():
            return []
        keep = {chunk.name for chunk in self._chunks}
        removed = []
        for path in self.folder.iterdir():
            if path.name not in keep and (_CHUNK.fullmatch(path.name) or path.suffix == ".tmp"):
                path.unlink(missing_ok=True)
                removed.append(path.name)
        return sorted(removed)


def _parse_chunks(value: Any, where: str) -> list[Chunk]:
    try:
        chunks = [Chunk(str(name), int(start), int(stop)) for name, start, stop in value]
    except (TypeError, ValueError) as error:
        raise persistence.corrupt(where, f"bad chunk list ({error})") from None
    for chunk in chunks:
        match = _CHUNK.fullmatch(chunk.name)
        if match is None or (int(match[1]), int(match[2])) != (chunk.start, chunk.stop):
            raise persistence.corrupt(where, f"bad chunk entry {list(chunk)}")
    return chunks
