"""rtrl: real-time reinforcement learning (Ramstedt & Pal, NeurIPS 2019).

Layers, top to bottom (each may import only those above it): ``rtrl.wrappers``,
``rtrl.envs``, ``rtrl.nn``, ``rtrl.buffers``, ``rtrl.agents``, ``rtrl.training``,
``rtrl.experiments``, ``rtrl.cli``. See ``docs/design.md`` in the repository for the
architecture and the exact semantics.
"""

from __future__ import annotations

__version__ = "0.3.0.dev0"

__all__ = ["__version__"]
