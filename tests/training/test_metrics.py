"""metrics.csv rows, and truncation to checkpointed sizes on resume."""

from __future__ import annotations

import io
from pathlib import Path

import numpy as np

from rtrl.training.metrics import MetricsLogger, read_metrics
from rtrl.training.progress import Progress


def test_rows_follow_the_schema_and_truncate_on_resume(tmp_path: Path) -> None:
    csv_path, tb = tmp_path / "metrics.csv", tmp_path / "tb"
    logger = MetricsLogger(csv_path, tb, ["train/loss_critic"])
    logger.open(None)
    logger.log({"step": 100, "phase": "train", "return_mean": np.float64(-1.5), "episodes": 2})
    sizes = logger.sizes()
    logger.log({"step": 200, "phase": "eval", "return_mean": -1.0, "loss_critic": 0.5})
    logger.close()
    rows = read_metrics(csv_path)
    assert list(rows[0]) == [
        "step", "phase", "return_mean", "return_std", "episodes", "length_mean",
        "loss_critic", "time_elapsed_s", "time_steps_per_s",
    ]  # fmt: skip
    assert rows[0]["return_mean"] == "-1.5"
    assert rows[0]["return_std"] == ""
    assert [r["step"] for r in rows] == ["100", "200"]

    resumed = MetricsLogger(csv_path, tb, ["train/loss_critic"])
    resumed.open(sizes)  # drops the row written after the "checkpoint"
    resumed.log({"step": 200, "phase": "train"})
    resumed.close()
    assert [(r["step"], r["phase"]) for r in read_metrics(csv_path)] == [
        ("100", "train"),
        ("200", "train"),
    ]
    assert all(tb.iterdir())


def test_open_without_sizes_starts_afresh(tmp_path: Path) -> None:
    logger = MetricsLogger(tmp_path / "m.csv", tmp_path / "tb", [])
    logger.open(None)
    logger.log({"step": 1, "phase": "train"})
    logger.close()
    again = MetricsLogger(tmp_path / "m.csv", tmp_path / "tb", [])
    again.open(None)
    again.close()
    assert read_metrics(tmp_path / "m.csv") == []
    assert len(list((tmp_path / "tb").iterdir())) == 1


class FakeTty(io.StringIO):
    def isatty(self) -> bool:
        return True


def test_progress_is_silent_off_a_terminal() -> None:
    stream = io.StringIO()
    progress = Progress(100, stream=stream, interval=0.0)
    progress.update(50)
    progress.close()
    assert stream.getvalue() == ""


def test_progress_draws_on_a_terminal() -> None:
    stream = FakeTty()
    progress = Progress(100, stream=stream, interval=0.0)
    progress.last_eval = -123.4
    progress.update(50)
    progress.close()
    assert "50/100 steps" in stream.getvalue()
    assert "eval return -123.4" in stream.getvalue()
