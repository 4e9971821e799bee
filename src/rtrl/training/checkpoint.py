"""Episode-boundary checkpoints: plain state dicts plus the replay buffer, moved into place
with one rename.

``checkpoint/step-<N>/`` holds ``state.pt`` (format version, counters, agent state dict,
RNG states, file sizes of metrics.csv and the TensorBoard events; loaded with
``torch.load(weights_only=True)``) and ``buffer.npz``. A checkpoint is written into
``checkpoint/.tmp-<N>/`` and renamed to ``step-<N>`` only when complete, so a crash never
leaves a half-written checkpoint; older ones are removed afterwards.
"""

from __future__ import annotations

import shutil
from collections.abc import Callable
from pathlib import Path
from typing import Any

import torch

FORMAT_VERSION = 1
STATE_FILE = "state.pt"
BUFFER_FILE = "buffer.npz"


class CheckpointError(RuntimeError):
    """A corrupt, truncated or incompatible checkpoint (one clear line)."""


def save_checkpoint(
    folder: Path, step: int, state: dict[str, Any], save_buffer: Callable[[Path], None]
) -> Path:
    """Write ``state`` and the buffer as ``folder/step-<step>`` and drop older checkpoints."""
    folder.mkdir(parents=True, exist_ok=True)
    tmp = folder / f".tmp-{step}"
    if tmp.exists():
        shutil.rmtree(tmp)
    tmp.mkdir()
    torch.save({"format_version": FORMAT_VERSION, **state}, tmp / STATE_FILE)
    save_buffer(tmp / BUFFER_FILE)
    final = folder / f"step-{step:010d}"
    if final.exists():
        shutil.rmtree(final)
    tmp.rename(final)  # the one rename that makes the checkpoint visible
    for old in folder.iterdir():
        if old != final:
            shutil.rmtree(old, ignore_errors=True)
    return final


def latest_checkpoint(folder: Path) -> Path | None:
    """The newest complete checkpoint under ``folder``, or None."""
    if not folder.is_dir():
        return None
    complete = sorted(p for p in folder.glob("step-*") if (p / STATE_FILE).exists())
    return complete[-1] if complete else None


def load_state(path: Path) -> dict[str, Any]:
    """Load ``state.pt`` of checkpoint ``path`` (weights only), checking its format version."""
    file = path / STATE_FILE
    try:
        state = torch.load(file, map_location="cpu", weights_only=True)
    except Exception as error:  # torch raises many kinds for damaged files
        raise CheckpointError(f"corrupt or truncated checkpoint {str(file)!r}: {error}") from None
    if not isinstance(state, dict) or state.get("format_version") != FORMAT_VERSION:
        version = state.get("format_version") if isinstance(state, dict) else None
        raise CheckpointError(
            f"checkpoint {str(file)!r} has format version {version!r}; this rtrl reads "
            f"version {FORMAT_VERSION}"
        )
    return dict(state)
