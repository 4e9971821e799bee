"""Replay memories (preallocated, any observation dtype) and the typed :class:`Batch`."""

from __future__ import annotations

from rtrl.buffers.batch import Batch

__all__ = ["Batch"]
