"""The run-folder steps both trainers share (the turn-based ``Trainer`` and the live one):
the stored-config check, the outcome markers before a run (:func:`open_run`), the restore
of the latest checkpoint (:func:`restore_run`), the train rows (:func:`train_row`), an
evaluation with its row and plot (:func:`evaluate_and_log`), the checkpoints
(:func:`save_run_checkpoint`), the two-stage stop (:class:`TwoStageStop`) and the message
of a stop that keeps no checkpoint. One copy of each, so that they cannot drift; what each
trainer keeps in a checkpoint (its counters, its learner's state) stays its own.
"""

from __future__ import annotations

import contextlib
import signal
from collections.abc import Callable, Iterator
from pathlib import Path
from types import FrameType
from typing import Any

from rtrl.training.checkpoint import (
    CheckpointError,
    checkpoint_step,
    latest_checkpoint,
    load_state,
    save_checkpoint,
)
from rtrl.training.config import NON_ALGORITHMIC
from rtrl.training.evaluation import evaluate
from rtrl.training.plot import plot_run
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


def restore_run(
    run_dir: RunDir,
    steps: int,
    logger: Any,
    load: Callable[[Path, dict[str, Any]], None],
) -> dict[str, Any] | None:
    """Open ``logger`` for a run from scratch (None) or from the latest checkpoint, whose
    state ``load(checkpoint, state)`` puts back (the agent, the buffer, the trainer's
    counters) before the logger resumes at the checkpoint's file sizes; returns the state.

    Raises:
        RunDirError: the checkpoint is beyond ``steps``.
        CheckpointError: ``load`` found it incompatible (a ``ValueError``, ``KeyError`` or
            ``FileNotFoundError``), naming the checkpoint.
    """
    found = checkpoint_to_restore(run_dir, steps)
    if found is None:
        logger.open(None)
        return None
    checkpoint, state = found
    try:
        load(checkpoint, state)
    except (ValueError, KeyError, FileNotFoundError) as error:
        raise CheckpointError(f"incompatible checkpoint {str(checkpoint)!r}: {error}") from None
    logger.open(state["files"])
    return state


def save_run_checkpoint(
    run_dir: RunDir,
    store: Any,
    step: int,
    payload: dict[str, Any],
    save_buffer: Callable[[Path], None],
) -> None:
    """Checkpoint ``step`` with ``payload`` (the caller has checked its losses first) and
    the buffer through ``save_buffer``, then drop the chunks of ``store`` that only the
    removed checkpoints referenced."""
    save_checkpoint(run_dir.checkpoint, step, payload, save_buffer)
    store.prune()


def train_row(
    step: int,
    window: Any,
    metrics: dict[str, float],
    elapsed: float,
    steps_per_s: float,
    threads: Any,
    **extra: Any,
) -> dict[str, Any]:
    """A train row of ``metrics.csv``: the episodes of the window (``EpisodeStats``), the
    mean of each metric since the last row (named without its ``train/`` prefix), a
    trainer's own columns (``extra``), then the time columns."""
    row: dict[str, Any] = {"step": step, "phase": "train", **window.summary()}
    row.update({key.split("/", 1)[-1]: value for key, value in metrics.items()})
    row.update(extra)
    row.update(time_elapsed_s=elapsed, time_threads=threads, time_steps_per_s=steps_per_s)
    return row


def resume_point(run_dir: RunDir) -> str:
    """Where the run resumes from: "the run resumes from step N" (its latest checkpoint) or
    "the run starts from scratch"."""
    latest = latest_checkpoint(run_dir.checkpoint)
    then = f"resumes from step {checkpoint_step(latest)}" if latest else "starts from scratch"
    return f"the run {then}"


def stopped_now_message(run_dir: RunDir, step: int) -> str:
    """What a second stop signal says: the step reached and where the run resumes."""
    return f"stopped at step {step} without a checkpoint; {resume_point(run_dir)}"


def open_run(run_dir: RunDir, steps: int, force: bool, diverged: type[Exception]) -> int | None:
    """The outcome markers before a run: the steps of a run already finished at ``steps``
    or more (nothing is touched then), else None once ``finished.json`` is gone. A diverged
    run raises ``diverged(its message)`` (an outcome, not a run to retry) unless ``force``,
    which removes the marker."""
    finished = run_dir.finished_steps()
    if finished is not None and finished >= steps:
        return finished
    run_dir.finished.unlink(missing_ok=True)
    message = run_dir.diverged_message()
    if message and not force:
        raise diverged(message)
    run_dir.diverged.unlink(missing_ok=True)
    return None


class TwoStageStop:
    """The two-stage stop of both trainers, as a SIGINT/SIGTERM handler.

    The first signal is recorded (:attr:`signum`) and acknowledged with ``notify("Ctrl-C
    again")`` (or ``"a second signal"``): the trainer ends after the current step and
    checkpoints. A second one raises ``error`` at once, saying where the run resumes
    (:func:`stopped_now_message` at ``step()``).
    """

    def __init__(
        self,
        run_dir: RunDir,
        step: Callable[[], int],
        notify: Callable[[str], None],
        error: type[KeyboardInterrupt],
    ) -> None:
        self.run_dir, self.step, self.notify, self.error = run_dir, step, notify, error
        self.signum: int | None = None

    @property
    def requested(self) -> bool:
        """A first signal came."""
        return self.signum is not None

    def __call__(self, signum: int, frame: FrameType | None) -> None:
        if self.signum is not None:
            raise self.error(stopped_now_message(self.run_dir, self.step()))
        self.signum = signum
        self.notify("Ctrl-C again" if signum == signal.SIGINT else "a second signal")

    @contextlib.contextmanager
    def installed(self) -> Iterator[None]:
        """This handler for SIGINT and SIGTERM in the main thread (elsewhere signals stay
        as they are), the previous handlers back afterwards."""
        try:
            previous = {s: signal.signal(s, self) for s in (signal.SIGINT, signal.SIGTERM)}
        except ValueError:  # not the main thread
            yield
            return
        try:
            yield
        finally:
            for sig, old in previous.items():
                signal.signal(sig, old)


def evaluate_and_log(
    actor: Any,
    eval_env: Any,
    config: Any,
    evaluation: int,
    step: int,
    logger: Any,
    progress: Any,
    run_dir: RunDir,
    title: str,
) -> dict[str, Any]:
    """One evaluation of both trainers: ``config.eval_episodes`` episodes of ``actor`` (an
    agent or a snapshot policy) on ``eval_env`` seeded by ``evaluation``'s index, its row
    in the metrics, the progress line's last return and ``curve.png``; returns the row."""
    stats = evaluate(
        actor, eval_env, config.eval_episodes, config.seed, evaluation, steps=config.eval_steps
    )
    row = {"step": step, **stats.summary()}
    logger.log({"phase": "eval", **row})
    progress.last_eval = row["return_mean"]
    plot_run(run_dir.metrics, run_dir.curve, title)
    return row
