"""The run-folder pieces both trainers share: the outcome markers before a run and the
two-stage stop (each trainer's own tests drive them through a whole run)."""

from __future__ import annotations

import os
import signal

import pytest

from rtrl.durable import write_json_atomic
from rtrl.training.checkpoint import save_checkpoint
from rtrl.training.lifecycle import TwoStageStop, open_run
from rtrl.training.outcomes import StoppedNow, TrainingDiverged
from rtrl.training.run_dir import RunDir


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
