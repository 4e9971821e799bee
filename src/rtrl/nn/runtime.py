"""Process-wide settings that make small-batch training fast on a CPU (docs/design.md, "Speed").

An update allocates and frees dozens of activation tensors of a few hundred KiB each. With
glibc's default policy, blocks of that size are mapped fresh from the kernel (or the heap
top is trimmed and regrown) over and over, and every first touch of such memory is a page
fault: measured here, 20–2 000 faults per SAC/RTAC update, up to ~2.5 ms of a ~10 ms update
on one core, with the count drifting with glibc's adaptive threshold. Keeping freed memory
for reuse removes them. Large blocks (replay storage) are still mapped lazily, so an unfilled
buffer costs no memory.
"""

from __future__ import annotations

import ctypes
import ctypes.util
import sys

M_TRIM_THRESHOLD = -1
M_MMAP_THRESHOLD = -3
MMAP_THRESHOLD = 32 << 20
"""Blocks at least this big are mapped lazily (glibc's own ceiling for its adaptive value)."""
TRIM_THRESHOLD = 1 << 30
"""Free memory kept at the heap top before any is returned to the kernel."""


def keep_freed_memory() -> bool:
    """Ask glibc's allocator to reuse freed memory instead of unmapping it.

    A no-op (returning ``False``) where the C library is not glibc. The setting affects the
    whole process and only its speed and resident size, never a result.

    Returns:
        Whether both settings were applied.
    """
    if not sys.platform.startswith("linux"):
        return False
    try:
        libc = ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6")
        mallopt = libc.mallopt
    except (OSError, AttributeError):  # musl and others: no mallopt
        return False
    mallopt.argtypes, mallopt.restype = [ctypes.c_int, ctypes.c_int], ctypes.c_int
    applied = mallopt(M_MMAP_THRESHOLD, MMAP_THRESHOLD) == 1
    return mallopt(M_TRIM_THRESHOLD, TRIM_THRESHOLD) == 1 and applied
