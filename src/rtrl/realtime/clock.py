"""The two clocks of the real-time loop: virtual (instant, deterministic) and wall (monotonic).

Both measure seconds from their own origin and offer ``wait_until(t)``. The loop
(:mod:`rtrl.realtime.loop`) uses only these two methods, so the same code runs a test in
virtual time and a robot in wall time (docs/realtime.md, "Two clocks").
"""

from __future__ import annotations

import time
from typing import Protocol


class Clock(Protocol):
    """What the loop needs from a clock."""

    virtual: bool
    """True when time is modelled (``wait_until`` returns at once)."""

    def now(self) -> float:
        """Seconds since the clock's origin."""
        ...

    def wait_until(self, t: float) -> float:
        """Block until ``now() ≥ t`` (at once if it already is); return ``now()``."""
        ...


class VirtualClock:
    """Modelled time: ``wait_until(t)`` jumps to ``t``; nothing ever sleeps.

    Example:
        >>> clock = VirtualClock()
        >>> clock.wait_until(0.05), clock.wait_until(0.01), clock.now()
        (0.05, 0.05, 0.05)
    """

    virtual = True

    def __init__(self, start: float = 0.0) -> None:
        self._t = float(start)

    def now(self) -> float:
        """The modelled time."""
        return self._t

    def wait_until(self, t: float) -> float:
        """Move time forward to ``t`` (never backward)."""
        self._t = max(self._t, float(t))
        return self._t


class WallClock:
    """Monotonic wall time: ``wait_until`` sleeps, then spins for the last ``spin_s``.

    ``time.sleep`` overshoots by up to a scheduler tick (tens of µs on an idle Linux, ms
    elsewhere), so the last ``spin_s`` (default 1 ms) is a busy wait on
    ``time.perf_counter`` that yields (``time.sleep(0)``) on every turn, so the actor's and
    the world's threads keep running; it costs one core for ``spin_s`` per step.
    """

    virtual = False

    def __init__(self, spin_s: float = 0.001) -> None:
        if not spin_s >= 0:
            raise ValueError(f"spin_s must be >= 0, got {spin_s!r}")
        self.spin_s = float(spin_s)
        self._origin = time.perf_counter()

    def now(self) -> float:
        """Seconds since this clock was made (``time.perf_counter``: monotonic)."""
        return time.perf_counter() - self._origin

    def wait_until(self, t: float) -> float:
        """Sleep until ``spin_s`` before ``t``, then spin."""
        remaining = t - self.now()
        if remaining > self.spin_s:
            time.sleep(remaining - self.spin_s)
        while (now := self.now()) < t:
            time.sleep(0)  # releases the GIL: the actor and world threads run meanwhile
        return now
