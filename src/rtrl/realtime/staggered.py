"""Staggered inference: ``N`` copies of a policy slower than a step, so that an action lands
on every step (Riemer et al., ICLR 2025; docs/realtime.md, "Policies slower than a step").

The loop offers each boundary's observation as it does to a single actor; here a free
worker starts on it at once, so the workers start one boundary apart: staggered. At each
boundary the loop collects the **newest finished** decision (by the observation it was
computed from) that is newer than the last one applied: its action is applied although
it was chosen from an observation ``action_age`` steps old. A step with no such decision
is **inaction** and follows the late rule. Older decisions that finish after a newer one
was applied are dropped.

- Each offered observation is computed by one worker at most; a worker that frees up
  takes the newest observation not yet started (older ones are superseded), so with one
  worker the schedule is exactly :class:`~rtrl.realtime.actor.VirtualActor`'s and
  :class:`~rtrl.realtime.actor.ThreadActor`'s; what differs is that an aged decision is
  applied instead of dropped.
- **Ties**: a decision finished exactly at a boundary is ready at it (as for one actor).
- ``workers = "auto"``: :class:`WorkerCount` sizes the pool from the 90th percentile of
  the recent decisions' latency (observation offered → decision finished) over ``dt``,
  capped; until the first decision of a run finishes, every boundary may start a worker
  (up to the cap): the policy is evidently slower than the steps so far.

:class:`StaggeredVirtualActor` models the compute times on a virtual clock (exact and
deterministic); :class:`StaggeredThreadActor` runs the workers as threads on the wall
clock. Threads run in parallel only while the policy waits (a sleep, a GPU, a remote
service): a CPU-bound policy under the GIL does not get faster with more threads.
"""

from __future__ import annotations

import bisect
import math
import threading
from collections import deque
from collections.abc import Callable
from typing import Any, Literal

from rtrl.realtime.actor import Decision, _no_version, decide, modelled, raise_if_failed
from rtrl.realtime.clock import Clock

Workers = int | Literal["auto"]
#: The most workers ``auto`` starts.
AUTO_CAP = 8
#: Decisions whose latency sizes ``auto`` (a single GC pause moves the 90th percentile of
#: 64 by one rank only, and leaves the window after 64 more decisions).
AUTO_WINDOW = 64


def check_workers(workers: Any) -> Workers:
    """``workers`` if it is a positive int or ``"auto"``; ``ValueError`` otherwise."""
    if workers == "auto":
        return "auto"
    if isinstance(workers, int) and not isinstance(workers, bool) and 1 <= workers <= 64:
        return workers
    raise ValueError(f"inference workers must be 1-64 or auto, got {workers!r}")


def parse_workers(text: str) -> Workers:
    """``--inference-workers`` from the command line: ``auto`` or ``N``."""
    if text == "auto":
        return "auto"
    try:
        return check_workers(int(text))
    except ValueError:
        raise ValueError(f"--inference-workers must be 1-64 or auto, got {text!r}") from None


class WorkerCount:
    """How many workers may compute at once: ``workers`` fixed, or sized by ``auto``.

    Example:
        >>> count = WorkerCount("auto", dt=0.02, cap=6)
        >>> count.limit()  # nothing finished yet: up to the cap
        6
        >>> for _ in range(10):
        ...     count.observe(0.07)
        >>> count.limit()  # ceil(70 ms / 20 ms)
        4
    """

    def __init__(self, workers: Workers, dt: float, cap: int = AUTO_CAP) -> None:
        self.workers, self.dt, self.cap = check_workers(workers), dt, cap
        self.latencies: deque[float] = deque(maxlen=AUTO_WINDOW)

    @property
    def most(self) -> int:
        """The most workers that may ever run at once."""
        return self.cap if self.workers == "auto" else self.workers

    def observe(self, latency: float) -> None:
        """A decision finished ``latency`` seconds after its observation was offered."""
        self.latencies.append(latency)

    def limit(self) -> int:
        """Workers that may compute at once now."""
        if self.workers != "auto":
            return self.workers
        if not self.latencies:
            return self.cap
        ranked = sorted(self.latencies)
        high = ranked[min(len(ranked) - 1, math.ceil(0.9 * len(ranked)) - 1)]
        # 1e-9: a latency of exactly k steps (virtual clock) needs k workers, not k + 1
        return max(1, min(self.cap, math.ceil(high / self.dt - 1e-9)))


class _Newest:
    """The newest finished decision, and the index of the last one the loop applied.

    ``collect`` may be called more than once per boundary (the loop rehearses it while it
    waits): a call for a new boundary index commits what the last call for the previous
    index returned as applied, so that only the loop's real call counts.
    """

    def __init__(self) -> None:
        self.reset()

    def reset(self) -> None:
        self.decision: Decision | None = None
        self.applied = -1
        self._call: tuple[int, Decision | None] = (-1, None)

    def finished(self, decision: Decision) -> None:
        if self.decision is None or decision.index > self.decision.index:
            self.decision = decision

    def collect(self, index: int, deadline: float) -> Decision | None:
        called, returned = self._call
        if index != called and returned is not None:
            self.applied = returned.index
        decision = self.decision
        if decision is None or decision.index <= self.applied or decision.finished > deadline:
            decision = None
        self._call = (index, decision)
        return decision


class StaggeredVirtualActor:
    """Staggered workers with modelled compute times on a virtual clock.

    Args:
        policy: observation → action (run at once; its result counts as finished at start +
            compute time).
        compute_s: seconds each computation takes: a number, or a function called once per
            computation.
        dt: the loop's step (sizes ``auto``).
        workers: ``N`` or ``"auto"``.
        version: the snapshot version the policy acts with.
    """

    waits = False

    def __init__(
        self,
        policy: Callable[[Any], Any],
        compute_s: float | Callable[[], float],
        dt: float,
        workers: Workers,
        version: Callable[[], int] = _no_version,
    ) -> None:
        self.policy, self.version = policy, version
        self._compute = modelled(compute_s)
        self.count = WorkerCount(workers, dt)
        self.completed = 0
        self._running: list[tuple[float, int, Decision, int]] = []  # (finished, seq, d, epoch)
        self._seq = self._epoch = 0
        self._now = -math.inf
        self._newest = _Newest()
        self.reset()

    def reset(self) -> None:
        """A new episode: running computations end at their modelled times, results dropped."""
        self._epoch += 1
        self._waiting: tuple[Any, int, float] | None = None
        self._newest.reset()

    def _start(self, at: float) -> None:
        assert self._waiting is not None
        (obs, index, offered), self._waiting = self._waiting, None
        compute = self._compute()
        version = self.version()
        decision = Decision(self.policy(obs), index, at, at + compute, version, offered, obs)
        self._seq += 1
        bisect.insort(self._running, (decision.finished, self._seq, decision, self._epoch))

    def _finish(self) -> None:
        finished, _, decision, epoch = self._running.pop(0)
        self._now = max(self._now, finished)
        if epoch == self._epoch:  # else: from an episode that has ended
            self.completed += 1
            self.count.observe(decision.finished - decision.offered)
            self._newest.finished(decision)

    def _advance(self, until: float) -> None:
        """Run the modelled timeline up to ``until``, its events in time order (a start
        before a finish at the same time)."""
        while True:
            finish = self._running[0][0] if self._running else math.inf
            start = math.inf
            if self._waiting is not None and len(self._running) < self.count.limit():
                start = max(self._waiting[2], self._now)
            if min(start, finish) > until:
                return
            if start <= finish:
                self._now = start
                self._start(start)
            else:
                self._finish()

    def offer(self, obs: Any, index: int, at: float) -> None:
        """The observation of boundary ``index``, available from time ``at``."""
        self._advance(at)
        self._waiting = (obs, index, at)
        self._advance(at)

    def collect(self, index: int, deadline: float) -> Decision | None:
        """The newest decision finished by ``deadline`` and newer than the last applied."""
        self._advance(deadline)
        return self._newest.collect(index, deadline)

    def wait_for(self, index: int) -> Decision:
        raise RuntimeError("staggered workers do not wait: use the late rule repeat or safe")

    def close(self) -> None:
        """Nothing to stop."""


class StaggeredThreadActor:
    """Staggered workers as threads on the wall clock (see the module docstring for when
    threads run in parallel). An exception in the policy is raised again by the loop's
    next ``collect``. ``policy`` may be a
    :class:`~rtrl.realtime.worker_processes.ProcessPolicies` (each thread's computation in
    a process of its own: ``cap`` its size); its ``close`` is called by :meth:`close`."""

    waits = False

    def __init__(
        self,
        policy: Callable[[Any], Any],
        clock: Clock,
        dt: float,
        workers: Workers,
        version: Callable[[], int] = _no_version,
        cap: int = AUTO_CAP,
    ) -> None:
        self.policy, self.clock, self.version = policy, clock, version
        self.count = WorkerCount(workers, dt, cap)
        self.completed = 0
        self._cond = threading.Condition()
        self._epoch = self._busy = 0
        self._waiting: tuple[Any, int, float, int] | None = None  # (obs, index, at, epoch)
        self._newest = _Newest()
        self._error: BaseException | None = None
        self._closed = False
        self._threads = [
            threading.Thread(target=self._run, name=f"rtrl-actor-{i}", daemon=True)
            for i in range(self.count.most)
        ]
        for thread in self._threads:
            thread.start()

    def _take(self) -> tuple[Any, int, float, int] | None:
        with self._cond:
            while not self._closed and (self._waiting is None or self._busy >= self.count.limit()):
                self._cond.wait()
            if self._closed:
                return None
            job, self._waiting = self._waiting, None
            self._busy += 1
            return job

    def _run(self) -> None:
        while (job := self._take()) is not None:
            obs, index, offered, epoch = job
            try:
                action, started, finished, version = decide(
                    self.policy, self.version, self.clock, obs
                )
            except BaseException as error:
                with self._cond:
                    self._error, self._busy = error, self._busy - 1
                    self._cond.notify_all()
                return
            decision = Decision(action, index, started, finished, version, offered, obs)
            with self._cond:
                self._busy -= 1
                if epoch == self._epoch:  # else: from an episode that has ended
                    self.completed += 1
                    self.count.observe(decision.finished - offered)
                    self._newest.finished(decision)
                self._cond.notify_all()

    def _check(self) -> None:
        raise_if_failed(self._error)

    def reset(self) -> None:
        """A new episode: running computations end, their results are dropped."""
        with self._cond:
            self._epoch += 1
            self._waiting = None
            self._newest.reset()

    def offer(self, obs: Any, index: int, at: float) -> None:
        with self._cond:
            self._check()
            self._waiting = (obs, index, at, self._epoch)
            self._cond.notify_all()

    def collect(self, index: int, deadline: float) -> Decision | None:
        with self._cond:
            self._check()
            return self._newest.collect(index, deadline)

    def wait_for(self, index: int) -> Decision:
        raise RuntimeError("staggered workers do not wait: use the late rule repeat or safe")

    def close(self, timeout: float = 5.0) -> None:
        """Stop the threads after their current computations (``timeout`` seconds at most
        in all: a policy that hangs is left behind in its daemon thread)."""
        with self._cond:
            self._closed = True
            self._cond.notify_all()
        for thread in self._threads:
            thread.join(timeout / len(self._threads))
        close = getattr(self.policy, "close", None)
        if close is not None:  # worker processes (rtrl.realtime.worker_processes)
            close()
