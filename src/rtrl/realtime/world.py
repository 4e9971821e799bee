"""The world the real-time loop acts on: a small interface and its two adapters.

A :class:`World` receives actions (``send``) and is read (``read``): the latest
observation, the reward since the previous read, and the episode's flags. ``reset`` blocks
until a new episode starts. Two adapters wrap a Gymnasium env (docs/realtime.md, "Worlds"):

- :class:`SteppedWorld`: the loop moves the world. ``send(a)`` ends the step that the
  previously sent action governed (``env.step`` with it) and holds ``a`` for the next one,
  so a step of the loop is a step of the env; it can wait for a late action (the step
  stretches), since nothing moves between boundaries.
- :class:`SelfMovingWorld`: a simulator with a clock of its own. Every ``dt`` it ticks
  (``env.step``) with the latest action received before the tick; a read returns the
  latest completed tick, its reward is the sum over the ticks since the previous read, and
  ``terminated``/``truncated`` latch. With the wall clock it ticks in a thread of its own;
  with the virtual clock it computes the ticks that are due whenever it is used, so it is
  exact and deterministic. It never waits for the agent.

Real hardware implements the same five members (see docs/realtime.md, "Your own system").
Each ``send`` records ``received_at``, the clock time at which the world got the action:
the boundary error is measured there, not in the loop.
"""

from __future__ import annotations

import math
import threading
from dataclasses import dataclass, field
from typing import Any, Protocol

import gymnasium as gym

from rtrl.realtime.clock import Clock


@dataclass(frozen=True)
class Reading:
    """What one ``read`` returns."""

    obs: Any
    reward: float
    terminated: bool
    truncated: bool
    info: dict[str, Any] = field(default_factory=dict)
    time: float = 0.0
    """Clock time at which ``obs`` was produced (its age is the boundary time minus this)."""
    ticks: int = 1
    """Env steps the reward sums (a self-moving world's ticks since the previous read)."""
    produced_by: int | None = None
    """Which ``send`` since the reset (0: the first) held the action that produced ``obs``
    (None: not known, as at a reset). The measured delays (:mod:`rtrl.realtime.delays`)
    read it; a world that does not count its sends leaves it None."""
    applied_from: int | None = None
    """Which ``send`` holds the action applied from ``obs`` on: the one in force when the
    reading is taken (None: not known)."""


class World(Protocol):
    """What the loop needs from a system that moves while the agent thinks."""

    observation_space: gym.Space[Any]
    action_space: gym.Space[Any]
    can_wait: bool
    """True if nothing moves between boundaries, so a step may stretch (``--late wait``)."""
    received_at: float
    """Clock time at which the last ``send`` reached the world."""

    def reset(self, seed: int | None = None) -> Reading:
        """Start an episode (blocks until it has); the reading holds its first observation."""
        ...

    def send(self, action: Any) -> None:
        """Apply ``action`` from now on."""
        ...

    def read(self) -> Reading:
        """The latest observation, the reward since the previous read, the flags."""
        ...

    def close(self) -> None:
        """Stop the world (its thread, its env)."""
        ...


class SteppedWorld:
    """A Gymnasium env stepped by the loop: one ``env.step`` per ``send`` after the first."""

    can_wait = True

    def __init__(self, env: gym.Env[Any, Any], clock: Clock) -> None:
        self.env, self.clock = env, clock
        self.observation_space, self.action_space = env.observation_space, env.action_space
        self.received_at = 0.0
        self._held: Any = None
        self._reading: Reading | None = None
        self._sends = 0

    def reset(self, seed: int | None = None) -> Reading:
        obs, info = self.env.reset(seed=seed)
        self._held, self._sends = None, 0
        self._reading = Reading(obs, 0.0, False, False, info, self.clock.now(), 0)
        return self._reading

    def send(self, action: Any) -> None:
        self.received_at = self.clock.now()
        if self._reading is None:
            raise gym.error.ResetNeeded("call reset() before send()")
        held, self._held = self._held, action  # held even if the step raises (a safe action)
        sent, self._sends = self._sends, self._sends + 1
        if held is not None:  # the step the held action governed ends now
            obs, reward, terminated, truncated, info = self.env.step(held)
            # Stamped at the boundary: the observation's age includes env.step's time.
            flags = bool(terminated), bool(truncated)
            time = self.received_at
            self._reading = Reading(obs, float(reward), *flags, info, time, 1, sent - 1, sent)

    @property
    def applied(self) -> Any:
        """The action held for the coming step (None right after reset)."""
        return self._held

    def read(self) -> Reading:
        if self._reading is None:
            raise gym.error.ResetNeeded("call reset() before read()")
        return self._reading

    def close(self) -> None:
        self.env.close()


class SelfMovingWorld:
    """A Gymnasium env ticking every ``dt`` on its own (zero-order hold of the action).

    Args:
        env: the simulated system; each tick is one ``env.step``.
        dt: seconds between ticks (Pendulum-v1's physics step is 0.05 s: true real time).
        clock: a :class:`~rtrl.realtime.clock.WallClock` (a thread ticks) or a
            :class:`~rtrl.realtime.clock.VirtualClock` (due ticks computed on use).
        initial_action: applied from reset until the first ``send``.
    """

    can_wait = False

    def __init__(self, env: gym.Env[Any, Any], dt: float, clock: Clock, initial_action: Any):
        if not (isinstance(dt, int | float) and math.isfinite(dt) and dt > 0):
            raise ValueError(f"dt must be a finite number of seconds > 0, got {dt!r}")
        self.env, self.dt, self.clock = env, float(dt), clock
        self.observation_space, self.action_space = env.observation_space, env.action_space
        self.received_at = 0.0
        self.initial_action = initial_action
        self.overruns = 0
        """Ticks that started late because the previous ``env.step`` took longer than dt."""
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._error: BaseException | None = None
        self._action: Any = initial_action
        self._in_force = -1  # which send holds self._action (-1: initial_action, before any)
        self._sends = 0
        self._origin = 0.0
        self._ticks = 0
        self._state: dict[str, Any] = {}

    # The tick itself, shared by both clocks (call with the lock held).
    def _tick(self) -> None:
        obs, reward, terminated, truncated, info = self.env.step(self._action)
        self._ticks += 1
        s = self._state
        s.update(obs=obs, info=info, time=self._origin + self._ticks * self.dt)
        s["produced_by"] = self._in_force
        s["reward"] += float(reward)
        s["pending_ticks"] += 1
        s["terminated"] = s["terminated"] or bool(terminated)
        s["truncated"] = s["truncated"] or bool(truncated)

    def _done(self) -> bool:
        return self._state["terminated"] or self._state["truncated"]

    def _catch_up(self, until: float) -> None:
        """Virtual clock: run the ticks due at or before ``until`` (within 1 ns: the loop's
        boundaries are sums of ``dt``, the ticks products, which round differently)."""
        while not self._done() and self._origin + (self._ticks + 1) * self.dt <= until + 1e-9:
            self._tick()

    def _run(self) -> None:
        """Wall clock: tick ``n`` at origin + (n - 1/2)·dt, the origin being the first send,
        until the episode ends or stop is set. A plain sleep is precise enough half a period
        away from the boundaries, and spins for nothing."""
        try:
            while not self._stop.is_set():
                due = self._origin + (self._ticks + 0.5) * self.dt
                self._stop.wait(max(due - self.clock.now(), 0.0))
                if self.clock.now() - due > self.dt:
                    self.overruns += 1
                with self._lock:
                    if self._stop.is_set() or self._done():
                        return
                    self._tick()
                    self._state["time"] = self.clock.now()  # when the tick completed
        except BaseException as error:  # surfaced by the next read or send
            self._error = error

    def _stop_thread(self) -> None:
        if self._thread is not None:
            self._stop.set()
            self._thread.join()
            self._thread = None

    def reset(self, seed: int | None = None) -> Reading:
        self._stop_thread()
        obs, info = self.env.reset(seed=seed)
        self._action, self._ticks, self._error = self.initial_action, 0, None
        self._in_force, self._sends = -1, 0
        self._origin = self.clock.now()
        self._state = dict(
            obs=obs,
            info=info,
            time=self._origin,
            reward=0.0,
            pending_ticks=0,
            terminated=False,
            truncated=False,
            produced_by=None,
        )
        return self.read()

    def _start_thread(self) -> None:
        """Wall clock, at the first send of an episode: the ticks start."""
        self._origin = self.received_at
        self._stop.clear()
        self._thread = threading.Thread(target=self._run, name="rtrl-world", daemon=True)
        self._thread.start()

    def _raise_error(self) -> None:
        if self._error is not None:
            raise RuntimeError(f"the world's tick failed: {self._error!r}") from self._error

    def send(self, action: Any) -> None:
        with self._lock:
            self.received_at = self.clock.now()
            try:
                if self.clock.virtual:
                    self._catch_up(self.received_at)
                self._raise_error()
            finally:  # held even when the world failed (a safe action)
                self._action, self._in_force = action, self._sends
                self._sends += 1
            if not self.clock.virtual and self._thread is None and not self._done():
                self._start_thread()

    @property
    def applied(self) -> Any:
        """The action the world applies at its next tick."""
        return self._action

    def read(self) -> Reading:
        with self._lock:
            if self.clock.virtual:
                self._catch_up(self.clock.now())
            self._raise_error()
            s = self._state
            reading = Reading(
                s["obs"],
                s["reward"],
                s["terminated"],
                s["truncated"],
                dict(s["info"]),
                s["time"],
                s["pending_ticks"],
                s["produced_by"],
                None if s["produced_by"] is None else self._in_force,
            )
            s["reward"], s["pending_ticks"] = 0.0, 0
            return reading

    @property
    def ticks(self) -> int:
        """Ticks since the last reset."""
        return self._ticks

    def close(self) -> None:
        self._stop_thread()
        self.env.close()
