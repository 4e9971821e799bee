"""Training progress on stderr: a ``rich`` bar on a terminal, a log line every 30 s off one.

On a terminal the bar shows steps done, steps/s, the last eval return, the elapsed time and
the time left. Off a terminal (a log file, a job scheduler) one flushed line every
``log_interval`` seconds says the same: ``step 12000/100000 (12%), 812 steps/s, last eval
return -170.3, ETA 0:01:36``. Messages (``resuming from step N``, the acknowledgement of
Ctrl-C) are printed either way, above the bar on a terminal.
"""

from __future__ import annotations

import math
import sys
import time
from collections.abc import Callable
from typing import TextIO

from rich.console import Console
from rich.progress import (
    BarColumn,
    MofNCompleteColumn,
    ProgressColumn,
    Task,
    TextColumn,
    TimeElapsedColumn,
    TimeRemainingColumn,
)
from rich.progress import Progress as RichProgress
from rich.text import Text

#: Seconds between two plain log lines off a terminal.
LOG_INTERVAL = 30.0
#: Seconds between two updates of the bar (env steps are much more frequent).
BAR_INTERVAL = 0.1


class Progress:
    """Progress of one run from step ``start`` to ``total``, on ``stream`` (stderr).

    Args:
        total: the run's last step (``--steps``).
        enabled: show progress at all (``--progress``); messages are printed regardless.
        stream: where to write; a bar when it is a terminal, log lines otherwise.
        start: the step the run (re)starts from; rates and ETA count from there.
        log_interval: seconds between log lines off a terminal.
        clock: monotonic seconds (injectable for tests).
    """

    def __init__(
        self,
        total: int,
        enabled: bool = True,
        stream: TextIO | None = None,
        *,
        start: int = 0,
        log_interval: float = LOG_INTERVAL,
        clock: Callable[[], float] = time.monotonic,
    ):
        self.stream = stream or sys.stderr
        self.total, self.log_interval, self.clock = total, log_interval, clock
        self.last_eval: float | None = None
        self._mark = (clock(), start)  # (time, step) of the last log line, or the start
        self._drawn = -math.inf  # when the bar was last updated
        self._bar: RichProgress | None = None
        if enabled and self.stream.isatty():
            self._bar = _rich_bar(self.stream)
            self._task = self._bar.add_task("train", total=total, completed=start, eval="-")
            self._bar.start()
        self._enabled = enabled

    def update(self, step: int) -> None:
        """Record that ``step`` env steps are done; redraws or logs when due."""
        if not self._enabled:
            return
        now = self.clock()
        since, since_step = self._mark
        if self._bar is not None:
            if now - self._drawn >= BAR_INTERVAL or step >= self.total:
                last = "-" if self.last_eval is None else f"{self.last_eval:.1f}"
                self._bar.update(self._task, completed=step, eval=last)
                self._drawn = now
        elif now - since >= self.log_interval:
            self._write(self._log_line(step, (step - since_step) / max(now - since, 1e-9)))
            self._mark = (now, step)

    def _log_line(self, step: int, rate: float) -> str:
        last = "-" if self.last_eval is None else f"{self.last_eval:.1f}"
        eta = _clock_time((self.total - step) / rate) if rate > 0 else "-"
        return (
            f"step {step}/{self.total} ({100 * step // max(self.total, 1)}%), "
            f"{rate:.0f} steps/s, last eval return {last}, ETA {eta}"
        )

    def message(self, text: str) -> None:
        """Print one line now (above the bar on a terminal), whether or not enabled."""
        if self._bar is not None:
            self._bar.console.print(text, markup=False, highlight=False)
        else:
            self._write(text)

    def _write(self, line: str) -> None:
        self.stream.write(line + "\n")
        self.stream.flush()

    def close(self) -> None:
        """Draw the bar a last time and leave it on screen."""
        if self._bar is not None:
            self._bar.stop()
            self._bar = None


class _Rate(ProgressColumn):
    """Steps per second, over rich's speed window (the last 30 s)."""

    def render(self, task: Task) -> Text:
        return Text("- steps/s" if task.speed is None else f"{task.speed:,.0f} steps/s")


def _rich_bar(stream: TextIO) -> RichProgress:
    console = Console(file=stream, force_terminal=True)
    return RichProgress(
        BarColumn(),
        MofNCompleteColumn(),
        _Rate(),
        TextColumn("eval return {task.fields[eval]}"),
        TimeElapsedColumn(),
        TextColumn("ETA"),
        TimeRemainingColumn(),
        console=console,
        refresh_per_second=2,
        redirect_stdout=False,  # stdout stays where it goes; stderr lines go above the bar
    )


def _clock_time(seconds: float) -> str:
    """``H:MM:SS``."""
    whole = round(seconds)
    return f"{whole // 3600}:{whole // 60 % 60:02d}:{whole % 60:02d}"
