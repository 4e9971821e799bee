"""The shared-memory blocks a test creates in its own process, so that it can check they are
all unlinked without looking at blocks that tests running beside it (pytest-xdist) own."""

from __future__ import annotations

from multiprocessing import shared_memory
from pathlib import Path
from typing import Any

import pytest


def record_blocks(monkeypatch: pytest.MonkeyPatch) -> list[str]:
    """From now on, the names of the blocks this process creates (``/dev/shm/<name>``)."""
    created: list[str] = []
    original = shared_memory.SharedMemory

    class Recording(original):  # type: ignore[misc, valid-type]
        def __init__(self, name: str | None = None, create: bool = False, size: int = 0, **kw: Any):
            super().__init__(name, create, size, **kw)
            if create:
                created.append(self.name)

    monkeypatch.setattr(shared_memory, "SharedMemory", Recording)
    return created


def left_over(created: list[str]) -> list[str]:
    """Those of ``created`` still in /dev/shm (not unlinked)."""
    return [name for name in created if (Path("/dev/shm") / name.lstrip("/")).exists()]
