"""metrics.csv and TensorBoard: one row (and one set of scalars) per logging event.

``metrics.csv`` columns, in order:

- ``step``: env steps so far (warm-up included);
- ``phase``: ``train`` (every ``log_every`` steps) or ``eval`` (every ``eval_every`` steps
  and at the end);
- ``return_mean``, ``return_std``, ``episodes``, ``length_mean``: statistics of the
  episodes that ended in the window since the previous train row (train) or of the
  evaluation episodes (eval); empty when no episode ended;
- one column per agent metric (e.g. ``loss_critic``), the mean over the updates in the
  window, empty before training starts and on eval rows;
- ``time_*`` columns (wall-clock seconds, steps/s, the CPU threads the updates used at the
  row, see :mod:`rtrl.training.threads`): the only columns that may differ between a
  resumed and an uninterrupted run.

Resuming truncates both files to the byte sizes recorded in the checkpoint, so rows and
events written after it are dropped, never duplicated.
"""

from __future__ import annotations

import csv
import io
import os
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from rtrl.durable import fsync_path

BASE_COLUMNS = ("step", "phase", "return_mean", "return_std", "episodes", "length_mean")
TIME_COLUMNS = ("time_elapsed_s", "time_steps_per_s", "time_threads")


def metric_column(key: str) -> str:
    """CSV column of an agent metric key: ``train/loss_critic`` -> ``loss_critic``."""
    return key.split("/", 1)[-1]


class MetricsLogger:
    """Appends rows to metrics.csv and scalars to TensorBoard, truncatable for resume."""

    def __init__(self, csv_path: Path, tensorboard_dir: Path, metric_keys: Sequence[str]):
        self.csv_path = csv_path
        self.tensorboard_dir = tensorboard_dir
        self.columns = (
            *BASE_COLUMNS,
            *(metric_column(k) for k in metric_keys),
            *TIME_COLUMNS,
        )
        self._writer: Any = None

    def open(self, sizes: dict[str, int] | None) -> None:
        """Open for appending; ``sizes`` (from a checkpoint) first truncates both files.

        ``None`` starts afresh: existing metrics and events are removed.
        """
        sizes = sizes or {}
        self._truncate(self.csv_path, sizes.get("metrics.csv", 0))
        self.tensorboard_dir.mkdir(parents=True, exist_ok=True)
        for path in self.tensorboard_dir.iterdir():
            self._truncate(path, sizes.get(f"tensorboard/{path.name}", 0))
        if not self.csv_path.exists() or self.csv_path.stat().st_size == 0:
            self._append_csv(self.columns)
        else:
            self._adopt_header(self._read_header())
        from torch.utils.tensorboard import SummaryWriter  # slow import: only when used

        self._writer = SummaryWriter(str(self.tensorboard_dir), flush_secs=30)

    def _adopt_header(self, header: list[str]) -> None:
        """Continue a file with its own header: it may lack time columns added since it was
        written (those are then not logged), nothing else."""
        missing = [c for c in self.columns if c not in header]
        if [c for c in self.columns if c in header] != header or not all(
            c.startswith("time_") for c in missing
        ):
            raise ValueError(f"{self.csv_path} has different columns than this agent logs")
        self.columns = tuple(header)

    def log(self, row: dict[str, Any]) -> None:
        """Append one row (missing columns stay empty) and its scalars to TensorBoard."""
        values = [_format(row.get(column)) for column in self.columns]
        self._append_csv(values)
        step, phase = int(row["step"]), row["phase"]
        for key, value in row.items():
            if key in ("step", "phase") or value is None:
                continue
            tag = f"time/{key[5:]}" if key.startswith("time_") else f"{phase}/{key}"
            self._writer.add_scalar(tag, float(value), step)

    def sizes(self) -> dict[str, int]:
        """Flush and fsync every file; their byte sizes (stored in checkpoints).

        The fsync makes sure that after a power loss the files are at least as long as a
        checkpoint says, so resuming never misses rows it did not write again.
        """
        self._writer.flush()
        files = {"metrics.csv": self.csv_path}
        for path in self.tensorboard_dir.iterdir():
            files[f"tensorboard/{path.name}"] = path
        for path in files.values():
            fsync_path(path)
        return {name: path.stat().st_size for name, path in files.items()}

    def close(self) -> None:
        if self._writer is not None:
            self._writer.close()
            self._writer = None

    def _append_csv(self, values: Sequence[Any]) -> None:
        buffer = io.StringIO()
        csv.writer(buffer, lineterminator="\n").writerow(values)
        with open(self.csv_path, "a") as handle:
            handle.write(buffer.getvalue())

    def _read_header(self) -> list[str]:
        with open(self.csv_path, newline="") as handle:
            return next(csv.reader(handle), [])

    @staticmethod
    def _truncate(path: Path, size: int) -> None:
        if not path.exists():
            return
        if size <= 0:
            path.unlink()
        elif path.stat().st_size > size:
            with open(path, "r+b") as handle:
                handle.truncate(size)
                os.fsync(handle.fileno())


def _format(value: Any) -> str:
    if value is None:
        return ""
    if isinstance(value, (float, np.floating)):
        return repr(float(value))
    return str(value)


def read_metrics(path: Path) -> list[dict[str, str]]:
    """All rows of a metrics.csv as dicts of strings."""
    with open(path, newline="") as handle:
        return list(csv.DictReader(handle))
