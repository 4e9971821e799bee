"""The actor of the real-time loop: it computes actions back to back, beside the loop.

The loop *offers* each boundary's observation and, at the next boundary, *collects* the
decision computed from it if it finished in time (docs/realtime.md, "A slow policy"). The
actor always starts on the newest observation it was offered: one offered while it was
busy waits, and is replaced if a newer one comes first. A decision finished after its
boundary is never used (the loop has applied its late rule instead).

- :class:`VirtualActor` models the compute time (a constant or a function drawing it) on
  a :class:`~rtrl.realtime.clock.VirtualClock`: the policy runs at once, its result counts
  as finished at start + compute time. Exact and deterministic, for tests and simulation.
- :class:`ThreadActor` runs the policy in a thread of its own on the wall clock.

Both call ``policy(obs)`` and read ``version()`` (the weight snapshot the policy acts
with, 0 without one) as each computation starts. ``reset()`` starts a new episode: a
computation still running from the previous one keeps the actor busy until it ends (a
thread cannot be interrupted, and the virtual actor models the same), but its result is
dropped, so no decision crosses an episode boundary.
"""

from __future__ import annotations

import math
import threading
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, Protocol

from rtrl.realtime.clock import Clock


@dataclass(frozen=True)
class Decision:
    """An action computed from the observation of boundary ``index``."""

    action: Any
    index: int
    started: float
    finished: float
    version: int = 0
    offered: float = math.nan
    """When the observation was offered (its read time): the action's age runs from it."""
    obs: Any = None
    """The observation it was computed from (kept by the staggered workers only)."""

    @property
    def compute_s(self) -> float:
        """Seconds from start to finish."""
        return self.finished - self.started


class Actor(Protocol):
    """What the loop needs of an actor: this module's two, or the staggered workers of
    :mod:`rtrl.realtime.staggered`."""

    completed: int
    waits: bool
    """``wait_for`` gives the decision from a boundary's own observation (``--late wait``)."""

    def reset(self) -> None: ...
    def offer(self, obs: Any, index: int, at: float) -> None: ...
    def collect(self, index: int, deadline: float) -> Decision | None: ...
    def wait_for(self, index: int) -> Decision: ...
    def close(self) -> None: ...


def _no_version() -> int:
    return 0


def modelled(compute_s: float | Callable[[], float]) -> Callable[[], float]:
    """A modelled compute time (a number, or a function called once per computation) as a
    function whose every draw is checked: ``ValueError`` for a negative or NaN one."""
    source = compute_s if callable(compute_s) else (lambda: float(compute_s))

    def draw() -> float:
        compute = float(source())
        if not compute >= 0:
            raise ValueError(f"a modelled compute time must be >= 0 s, got {compute!r}")
        return compute

    return draw


def raise_if_failed(error: BaseException | None) -> None:
    """The policy's exception, raised again in the loop's thread (a thread actor's)."""
    if error is not None:
        raise RuntimeError(f"the policy failed: {error!r}") from error


def decide(
    policy: Callable[[Any], Any], version: Callable[[], int], clock: Clock, obs: Any
) -> tuple[Any, float, float, int]:
    """``policy(obs)`` on the wall clock: the action, its start and finish, and the version
    read as it started (a thread actor's computation; the policy's exception propagates).
    A policy with ``call_versioned`` (worker processes) reports the version itself."""
    started = clock.now()
    versioned = getattr(policy, "call_versioned", None)
    if versioned is not None:
        action, current = versioned(obs)
        return action, started, clock.now(), current
    current = version()
    action = policy(obs)
    return action, started, clock.now(), current


class VirtualActor:
    """Modelled compute time on a virtual clock.

    Args:
        policy: observation → action.
        compute_s: seconds each computation takes: a number, or a function called once per
            computation (e.g. drawing from a distribution with a seeded generator).
        version: the snapshot version the policy acts with.
    """

    waits = True

    def __init__(
        self,
        policy: Callable[[Any], Any],
        compute_s: float | Callable[[], float],
        version: Callable[[], int] = _no_version,
    ) -> None:
        self.policy, self.version = policy, version
        self._compute = modelled(compute_s)
        self.completed = 0
        self._running: Decision | None = None  # finished = its modelled end
        self._epoch = self._running_epoch = 0
        self.reset()

    def reset(self) -> None:
        """A new episode: forget the waiting observation and the decisions; a computation
        still running ends at its modelled time, and its result is dropped."""
        self._epoch += 1
        self._waiting: tuple[Any, int, float, float] | None = None  # + earliest start, offer
        self._decisions: dict[int, Decision] = {}

    def _start(self, obs: Any, index: int, at: float, offered: float) -> None:
        compute = self._compute()
        version = self.version()
        self._running = Decision(self.policy(obs), index, at, at + compute, version, offered)
        self._running_epoch = self._epoch

    def _advance(self, until: float) -> None:
        """Run the modelled timeline up to ``until``: finish and start computations."""
        while True:
            if self._running is None:
                if self._waiting is None or self._waiting[2] > until:
                    return
                obs, index, at, offered = self._waiting
                self._waiting = None
                self._start(obs, index, at, offered)
            running = self._running
            assert running is not None
            if running.finished > until:
                return
            if self._running_epoch == self._epoch:  # else: from an episode that has ended
                self._decisions = {running.index: running}  # only the newest is collected
                self.completed += 1
            self._running = None
            if self._waiting is not None:  # back to back: the newest starts now
                obs, index, at, offered = self._waiting
                self._waiting = (obs, index, max(at, running.finished), offered)

    def offer(self, obs: Any, index: int, at: float) -> None:
        """The observation of boundary ``index``, available from time ``at``."""
        self._advance(at)
        self._waiting = (obs, index, at, at)
        self._advance(at)

    def collect(self, index: int, deadline: float) -> Decision | None:
        """The decision from boundary ``index`` if it finished by ``deadline``."""
        self._advance(deadline)
        decision = self._decisions.get(index)
        return decision if decision is not None and decision.finished <= deadline else None

    def wait_for(self, index: int) -> Decision:
        """The decision from boundary ``index``, however long it takes (``--late wait``)."""
        self._advance(float("inf"))
        decision = self._decisions.get(index)
        if decision is None:
            raise RuntimeError(f"no computation from boundary {index} was started")
        return decision

    def close(self) -> None:
        """Nothing to stop."""


class ThreadActor:
    """The policy in a thread of its own, computing back to back on the wall clock.

    An exception in the policy is raised again by the loop's next ``collect``/``wait_for``.
    """

    waits = True

    def __init__(
        self,
        policy: Callable[[Any], Any],
        clock: Clock,
        version: Callable[[], int] = _no_version,
    ) -> None:
        self.policy, self.clock, self.version = policy, clock, version
        self.completed = 0
        self._cond = threading.Condition()
        self._epoch = 0
        self._waiting: tuple[Any, int, int, float] | None = None  # (obs, index, epoch, at)
        self._decisions: dict[int, Decision] = {}
        self._error: BaseException | None = None
        self._closed = False
        self._thread = threading.Thread(target=self._run, name="rtrl-actor", daemon=True)
        self._thread.start()

    def _run(self) -> None:
        while True:
            with self._cond:
                while self._waiting is None and not self._closed:
                    self._cond.wait()
                if self._closed:
                    return
                assert self._waiting is not None
                (obs, index, epoch, offered), self._waiting = self._waiting, None
            try:
                done = decide(self.policy, self.version, self.clock, obs)
            except BaseException as error:
                with self._cond:
                    self._error = error
                    self._cond.notify_all()
                return
            action, started, finished, version = done
            decision = Decision(action, index, started, finished, version, offered)
            with self._cond:
                if epoch == self._epoch:  # else: from an episode that has ended
                    self._decisions = {index: decision}
                    self.completed += 1
                self._cond.notify_all()

    def _check(self) -> None:
        raise_if_failed(self._error)

    def reset(self) -> None:
        """A new episode: forget the waiting observation and the decisions; a computation
        still running ends, and its result is dropped."""
        with self._cond:
            self._epoch += 1
            self._waiting, self._decisions = None, {}

    def offer(self, obs: Any, index: int, at: float) -> None:
        with self._cond:
            self._check()
            self._waiting = (obs, index, self._epoch, at)
            self._cond.notify_all()

    def collect(self, index: int, deadline: float) -> Decision | None:
        with self._cond:
            self._check()
            decision = self._decisions.get(index)
        return decision if decision is not None and decision.finished <= deadline else None

    def wait_for(self, index: int) -> Decision:
        with self._cond:
            while index not in self._decisions:
                self._check()
                self._cond.wait()
            return self._decisions[index]

    def close(self, timeout: float = 5.0) -> None:
        """Stop the thread after its current computation (waiting ``timeout`` seconds at
        most: a policy that hangs is left behind in its daemon thread)."""
        with self._cond:
            self._closed = True
            self._cond.notify_all()
        self._thread.join(timeout)
