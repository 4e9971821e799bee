"""The run-folder steps both trainers share (the turn-based ``Trainer`` and the live one):
the stored-config check, the outcome markers before a run, the checkpoint to restore, and
the message of a stop that keeps no checkpoint. One copy of each, so that they cannot drift.
"""

from __future__ import annotations

import contextlib
from pathlib import Path
from typing import Any

from rtrl.training.checkpoint import checkpoint_step, latest_checkpoint, load_state
from rtrl.training.config import NON_ALGORITHMIC
from rtrl.training.run_dir import RunDir, RunDirError, config_differences
from rtrl.training.spec import RunSpec


def check_stored_config(
    run_dir: RunDir, current: dict[str, Any], extra: dict[str, tuple[Any, Any]] | None = None
) -> None:
    """Raise :class:`RunDirError` naming the differences if ``run_dir`` holds a run of
    another algorithmic config than ``current`` (``RunSpec.to_dict()``).

    The stored config is normalised first: fields added to rtrl since the run was made
    compare at their defaults (a config that no longer parses is compared as written).
    ``extra`` adds sections of ``(stored, current)`` (the live run's clock settings).
    """
    stored = run_dir.read_config()
    if stored is None:
        return
    with contextlib.suppress(KeyError, TypeError, ValueError):
        stored = RunSpec.from_dict(stored).to_dict()
    extra = extra or {}
    differences = config_differences(
        {**stored, **{k: old for k, (old, _) in extra.items()}},
        {**current, **{k: new for k, (_, new) in extra.items()}},
        NON_ALGORITHMIC,
    )
    if differences:
        raise RunDirError(
            f"run folder {str(run_dir.root)!r} holds a run with a different config: "
            f"{'; '.join(differences)}; pass --force to continue it anyway or choose "
            "another --out"
        )


def checkpoint_to_restore(run_dir: RunDir, steps: int) -> tuple[Path, dict[str, Any]] | None:
    """The latest checkpoint and its state, or None; :class:`RunDirError` if it is beyond
    ``steps`` (a shorter ``--steps`` than the run has done)."""
    checkpoint = latest_checkpoint(run_dir.checkpoint)
    if checkpoint is None:
        return None
    state = load_state(checkpoint)
    step = state["loop"]["step"]
    if step > steps:
        raise RunDirError(
            f"the checkpoint in {str(run_dir.root)!r} is at step {step}, beyond --steps {steps}"
        )
    return checkpoint, state


def resume_point(run_dir: RunDir) -> str:
    """Where the run resumes from: "the run resumes from step N" (its latest checkpoint) or
    "the run starts from scratch"."""
    latest = latest_checkpoint(run_dir.checkpoint)
    then = f"resumes from step {checkpoint_step(latest)}" if latest else "starts from scratch"
    return f"the run {then}"


def stopped_now_message(run_dir: RunDir, step: int) -> str:
    """What a second stop signal says: the step reached and where the run resumes."""
    return f"stopped at step {step} without a checkpoint; {resume_point(run_dir)}"
