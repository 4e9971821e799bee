"""Durable file writes shared by every layer that persists state (buffers, runs, checkpoints).

``fsync_path`` flushes a file or a folder's entries; ``write_json_atomic`` and
``write_file_atomic`` replace a file with one rename, so that after a crash or a power loss
it holds either the old or the new contents, whole.
"""

from __future__ import annotations

import json
import os
from collections.abc import Callable
from pathlib import Path
from typing import IO, Any


def fsync_path(path: Path) -> None:
    """Flush a file's contents, or a folder's entries, to the disk."""
    fd = os.open(path, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def write_file_atomic(path: Path, write: Callable[[IO[bytes]], None]) -> int:
    """Write ``path`` durably with ``write(handle)``: a temporary file beside it, fsync, one
    rename, fsync the folder. Returns the bytes written; a failed write leaves no temporary
    file behind (and ``path`` as it was)."""
    tmp = path.with_name(path.name + ".tmp")
    try:
        with open(tmp, "wb") as handle:
            write(handle)
            handle.flush()
            os.fsync(handle.fileno())
            size = handle.tell()
        os.replace(tmp, path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
    fsync_path(path.parent)
    return size


def write_json_atomic(path: Path, data: Any) -> int:
    """Write ``data`` as indented JSON to ``path`` durably (see :func:`write_file_atomic`)."""
    text = (json.dumps(data, indent=2, sort_keys=True) + "\n").encode()

    def write(handle: IO[bytes]) -> None:
        handle.write(text)

    return write_file_atomic(path, write)
