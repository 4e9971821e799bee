"""Progress messages and flushing (the bar and the log lines: tests/training/test_metrics.py)."""

from __future__ import annotations

import io

from rtrl.training.progress import Progress


class FlushedStream(io.StringIO):
    """Not a terminal; remembers what had been written at the last flush."""

    flushed = ""

    def flush(self) -> None:
        self.flushed = self.getvalue()


class FakeTty(io.StringIO):
    def isatty(self) -> bool:
        return True


def test_log_lines_are_flushed_at_once() -> None:
    stream, now = FlushedStream(), [100.0]
    progress = Progress(1000, stream=stream, start=200, log_interval=30.0, clock=lambda: now[0])
    now[0] = 130.0
    progress.update(500)  # counted from the resumed step: 300 steps in 30 s
    assert stream.getvalue() == "step 500/1000 (50%), 10 steps/s, last eval return -, ETA 0:00:50\n"
    assert stream.flushed == stream.getvalue()
    progress.message("stopping after this step")
    assert stream.flushed.endswith("stopping after this step\n")


def test_messages_are_printed_when_progress_is_disabled() -> None:
    stream, now = io.StringIO(), [0.0]
    progress = Progress(100, enabled=False, stream=stream, log_interval=0.0, clock=lambda: now[0])
    now[0] = 50.0
    progress.update(50)
    progress.message("resuming from step 50")
    progress.close()
    assert stream.getvalue() == "resuming from step 50\n"


def test_messages_go_above_the_bar_on_a_terminal() -> None:
    stream = FakeTty()
    progress = Progress(100, stream=stream)
    progress.message("resuming from step 7")
    progress.update(100)
    progress.close()
    text = stream.getvalue()
    assert "resuming from step 7" in text
    assert text.index("resuming from step 7") < text.rindex("100/100")
