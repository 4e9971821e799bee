"""Replay memories (preallocated, any observation dtype) and the typed :class:`Batch`.

:class:`ReplayBuffer` stores ``(obs, action, reward, next_obs, terminated, truncated)``
transitions, samples fresh :class:`Batch` es from them and saves/loads itself as ``.npz``.
"""

from __future__ import annotations

from rtrl.buffers.batch import Batch
from rtrl.buffers.replay import ReplayBuffer
from rtrl.buffers.specs import InsufficientMemoryError

__all__ = ["Batch", "InsufficientMemoryError", "ReplayBuffer"]
