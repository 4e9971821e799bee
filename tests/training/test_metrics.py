"""metrics.csv rows, and truncation to checkpointed sizes on resume."""

from __future__ import annotations

import io
from pathlib import Path

import numpy as np

from rtrl.training.metrics import MetricsLogger, read_metrics
from rtrl.training.progress import Progress


def tensorboard_points(folder: Path) -> list[tuple[str, int, float]]:
    """Every scalar (tag, step, value) in the event files of ``folder``, in file order."""
    from tensorboard.backend.event_processing.event_file_loader import EventFileLoader

    points = []
    for path in sorted(folder.iterdir()):  # file names start with the creation time
        for event in EventFileLoader(str(path)).Load():
            for value in event.summary.value:
                points.append((value.tag, event.step, value.tensor.float_val[0]))
    return points


def test_rows_follow_the_schema_and_truncate_on_resume(tmp_path: Path) -> None:
    csv_path, tb = tmp_path / "metrics.csv", tmp_path / "tb"
    logger = MetricsLogger(csv_path, tb, ["train/loss_critic"])
    logger.open(None)
    row = {
        "return_mean": np.float64(-1.5),
        "episodes": 2,
        "length_mean": 200.0,
        "loss_critic": 0.25,
    }
    logger.log({"step": 100, "phase": "train", **row})
    sizes = logger.sizes()  # as a checkpoint records them
    logger.log({"step": 200, "phase": "eval", "return_mean": -1.0, "loss_critic": 0.5})
    logger.log({"step": 300, "phase": "train", "time_elapsed_s": 2.5})
    logger.close()
    rows = read_metrics(csv_path)
    assert list(rows[0]) == [
        "step", "phase", "return_mean", "return_std", "episodes", "length_mean",
        "loss_critic", "time_elapsed_s", "time_steps_per_s", "time_threads",
    ]  # fmt: skip
    assert rows[0]["return_mean"] == "-1.5"
    assert rows[0]["return_std"] == ""
    assert [r["step"] for r in rows] == ["100", "200", "300"]
    written_before = csv_path.read_bytes()[: sizes["metrics.csv"]]
    before = [
        ("train/return_mean", 100, -1.5),
        ("train/episodes", 100, 2.0),
        ("train/length_mean", 100, 200.0),
        ("train/loss_critic", 100, 0.25),
    ]
    assert tensorboard_points(tb) == [
        *before,
        ("eval/return_mean", 200, -1.0),
        ("eval/loss_critic", 200, 0.5),
        ("time/elapsed_s", 300, 2.5),
    ]

    resumed = MetricsLogger(csv_path, tb, ["train/loss_critic"])
    resumed.open(sizes)  # drops the rows and events written after the "checkpoint"
    value = float(np.float32(-0.123456789))  # float32-exact (TensorBoard), printed in full
    resumed.log({"step": 200, "phase": "train", "return_mean": value})
    resumed.close()
    assert csv_path.read_bytes() == written_before + f"200,train,{value!r},,,,,,,\n".encode()
    assert [(r["step"], r["phase"]) for r in read_metrics(csv_path)] == [
        ("100", "train"),
        ("200", "train"),
    ]
    assert tensorboard_points(tb) == [*before, ("train/return_mean", 200, value)]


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


def test_progress_logs_one_line_per_interval_off_a_terminal() -> None:
    stream, now = io.StringIO(), [0.0]
    progress = Progress(100_000, stream=stream, log_interval=30.0, clock=lambda: now[0])
    progress.last_eval = -170.3
    now[0] = 29.0
    progress.update(8_000)  # not yet due
    assert stream.getvalue() == ""
    now[0] = 30.0
    progress.update(12_000)  # 12 000 steps in 30 s; 88 000 left at 400 steps/s
    line = "step 12000/100000 (12%), 400 steps/s, last eval return -170.3, ETA 0:03:40\n"
    assert stream.getvalue() == line
    progress.message("resuming from step 12000")
    progress.close()
    assert stream.getvalue() == line + "resuming from step 12000\n"
    silent = io.StringIO()
    Progress(100, enabled=False, stream=silent, clock=lambda: 1e9).update(50)
    assert silent.getvalue() == ""


def test_progress_draws_on_a_terminal() -> None:
    stream, now = FakeTty(), [0.0]
    progress = Progress(100, stream=stream, clock=lambda: now[0])
    progress.last_eval = -123.4
    now[0] = 1.0
    progress.update(50)
    progress.close()
    assert "50/100" in stream.getvalue()
    assert "eval return -123.4" in stream.getvalue()
