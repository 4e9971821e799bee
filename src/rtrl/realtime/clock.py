"""The two clocks of the real-time loop: virtual (instant, deterministic) and wall (monotonic).

Both measure seconds from their own origin and offer ``wait_until(t)``. The loop
(:mod:`rtrl.realtime.loop`) uses only these two methods, so the same code runs a test in
virtual time and a robot in wall time (docs/realtime.md, "Two clocks").
"""

from __future__ import annotations

import time
from collections.abc import Callable
from typing import Protocol


class Clock(Protocol):
    """What the loop needs from a clock."""

    virtual: bool
    """True when time is modelled (``wait_until`` returns at once)."""

    def now(self) -> float:
        """Seconds since the clock's origin."""
        ...

    def wait_until(self, t: float, warm: Callable[[], object] | None = None) -> float:
        """Block until ``now() ≥ t`` (at once if it already is); return ``now()``.
        ``warm``, if given, may be called while waiting (its result is ignored)."""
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

    def wait_until(self, t: float, warm: Callable[[], object] | None = None) -> float:
        """Move time forward to ``t`` (never backward); ``warm`` is not called."""
        self._t = max(self._t, float(t))
        return self._t


class WallClock:
    """Monotonic wall time: ``wait_until`` sleeps, then spins for the last ``spin_s``.

    ``time.sleep`` overshoots by up to a scheduler tick (tens of µs on an idle Linux, ms
    elsewhere), so the last ``spin_s`` (default 1 ms) is a busy wait on
    ``time.perf_counter``; it costs one core for ``spin_s`` per step. Each turn calls
    ``warm`` (the loop rehearses its boundary work there: after a sleep its code and data
    are out of the caches, and on the development VM that made it 60x slower, 0.3 ms).
    The spin does not yield: ``time.sleep(0)`` is a system call after which the host may
    run something else, which on the VM made the spin's p99 error 0.2 ms (max 3.8 ms)
    instead of 2.5 µs. Another thread waiting for the GIL gets it after the interpreter's
    switch interval (``sys.getswitchinterval()``, 5 ms), so a policy thread still computing
    in the spin's last millisecond is held back until the boundary.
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

    def wait_until(self, t: float, warm: Callable[[], object] | None = None) -> float:
        """Sleep until ``spin_s`` before ``t``, then spin, calling ``warm`` on each turn."""
        remaining = t - self.now()
        if remaining > self.spin_s:
            time.sleep(remaining - self.spin_s)
        while (now := self.now()) < t:
            if warm is not None:
                warm()
        return now
