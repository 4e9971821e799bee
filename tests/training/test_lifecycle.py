"""The run-folder pieces both trainers share: the outcome markers before a run, the
restore, the train row, the checkpoint and the two-stage stop (each trainer's own tests
drive them through a whole run)."""

from __future__ import annotations

import os
import signal

import pytest

from rtrl.durable import write_json_atomic
from rtrl.training.checkpoint import CheckpointError, latest_checkpoint, save_checkpoint
from rtrl.training.evaluation import EpisodeStats
from rtrl.training.lifecycle import (
    TwoStageStop,
    open_run,
    restore_run,
    save_run_checkpoint,
    train_row,
)
from rtrl.training.outcomes import StoppedNow, TrainingDiverged
from rtrl.training.run_dir import RunDir, RunDirError


def test_open_run_reads_the_markers_and_clears_what_a_run_replaces(tmp_path):
    run = RunDir(tmp_path / "run")
    run.root.mkdir()
    assert open_run(run, 100, False, TrainingDiverged) is None  # a new run
    write_json_atomic(run.finished, {"steps": 100})
    assert open_run(run, 100, False, TrainingDiverged) == 100  # done: nothing touched
    assert run.finished.exists()
    assert open_run(run, 200, False, TrainingDiverged) is None  # longer: it goes on
    assert not run.finished.exists()
    run.mark_diverged(40, "non-finite loss")
    with pytest.raises(TrainingDiverged, match="non-finite loss"):
        open_run(run, 200, False, TrainingDiverged)
    assert run.diverged.exists()  # an outcome, kept
    assert open_run(run, 200, True, TrainingDiverged) is None  # --force retries
    assert not run.diverged.exists()


def test_the_first_signal_is_noted_and_the_second_stops_at_once_naming_the_resume(tmp_path):
    run = RunDir(tmp_path / "run")
    notes: list[str] = []
    stop = TwoStageStop(run, lambda: 130, notes.append, StoppedNow)
    save_checkpoint(run.checkpoint, 100, {"loop": {"step": 100}}, lambda manifest: None)
    with stop.installed():
        assert signal.getsignal(signal.SIGTERM) is stop
        os.kill(os.getpid(), signal.SIGTERM)
        assert stop.requested
        assert stop.signum == signal.SIGTERM
        assert notes == ["a second signal"]
        with pytest.raises(
            StoppedNow,
            match="stopped at step 130 without a checkpoint; the run resumes from step 100",
        ):
            os.kill(os.getpid(), signal.SIGINT)
    assert signal.getsignal(signal.SIGTERM) is not stop  # the previous handlers are back
    first = TwoStageStop(run, lambda: 5, notes.append, KeyboardInterrupt)
    first(signal.SIGINT, None)
    assert notes[-1] == "Ctrl-C again"
    assert first.signum == signal.SIGINT


class Logger:
    """What restore_run needs of a MetricsLogger: where it opened."""

    def __init__(self) -> None:
        self.opened: list[object] = []

    def open(self, files: object) -> None:
        self.opened.append(files)


class Store:
    def __init__(self) -> None:
        self.pruned = 0

    def prune(self) -> None:
        self.pruned += 1


def test_restore_run_loads_the_latest_checkpoint_then_opens_the_logger_at_its_files(tmp_path):
    run, logger, loaded = RunDir(tmp_path / "run"), Logger(), []
    assert restore_run(run, 100, logger, lambda c, s: loaded.append(c)) is None
    assert logger.opened == [None]  # from scratch
    assert loaded == []
    store = Store()
    for step in (40, 80):
        payload = {"loop": {"step": step}, "files": {"metrics.csv": step}}
        save_run_checkpoint(run, store, step, payload, lambda manifest: None)
    assert store.pruned == 2
    state = restore_run(run, 100, logger, lambda c, s: loaded.append(c))
    assert state is not None
    assert state["loop"]["step"] == 80
    assert loaded == [latest_checkpoint(run.checkpoint)]
    assert logger.opened[-1] == {"metrics.csv": 80}
    with pytest.raises(RunDirError, match="beyond --steps 50"):
        restore_run(run, 50, logger, lambda c, s: None)


def test_an_incompatible_checkpoint_is_one_error_naming_it_and_the_logger_stays_shut(tmp_path):
    run, logger = RunDir(tmp_path / "run"), Logger()
    save_checkpoint(run.checkpoint, 10, {"loop": {"step": 10}, "files": {}}, lambda m: None)

    def load(checkpoint, state):
        raise KeyError("warmup_rng")

    with pytest.raises(CheckpointError, match=r"incompatible checkpoint .*step-0000000010.*warmup"):
        restore_run(run, 100, logger, load)
    assert logger.opened == []


def test_a_train_row_names_metrics_without_their_prefix_and_ends_with_the_time():
    window = EpisodeStats([-10.0, -20.0], [200, 200])
    row = train_row(500, window, {"train/loss_critic": 0.5}, 12.0, 40.0, 1, late_steps=3)
    assert row["step"] == 500
    assert row["phase"] == "train"
    assert row["return_mean"] == -15.0
    assert row["loss_critic"] == 0.5
    assert row["late_steps"] == 3
    assert list(row)[-3:] == ["time_elapsed_s", "time_threads", "time_steps_per_s"]
    assert (row["time_elapsed_s"], row["time_steps_per_s"]) == (12.0, 40.0)
