"""A one-line progress bar on stderr (steps/s, last eval return), silent off a terminal."""

from __future__ import annotations

import sys
import time
from typing import TextIO


class Progress:
    """Redraws at most every ``interval`` seconds; does nothing when ``stream`` is no tty."""

    def __init__(
        self, total: int, enabled: bool = True, stream: TextIO | None = None, interval: float = 0.5
    ):
        self.stream = stream or sys.stderr
        self.enabled = enabled and self.stream.isatty()
        self.total = total
        self.interval = interval
        self.last_eval: float | None = None
        self._last_draw = 0.0
        self._last_step = 0
        self._last_time = time.perf_counter()
        self._rate = 0.0

    def update(self, step: int) -> None:
        if not self.enabled:
            return
        now = time.perf_counter()
        if now - self._last_draw < self.interval and step < self.total:
            return
        if now > self._last_time:
            self._rate = (step - self._last_step) / (now - self._last_time)
        self._last_step, self._last_time, self._last_draw = step, now, now
        width = 30
        filled = int(width * step / max(self.total, 1))
        bar = "#" * filled + "-" * (width - filled)
        last = "-" if self.last_eval is None else f"{self.last_eval:.1f}"
        self.stream.write(
            f"\r[{bar}] {step}/{self.total} steps  {self._rate:6.0f} steps/s  eval return {last} "
        )
        self.stream.flush()

    def close(self) -> None:
        if self.enabled:
            self.stream.write("\n")
            self.stream.flush()
