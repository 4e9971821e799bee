"""The real-time loop (Ramstedt & Pal 2019, Def. 3 and Fig. 2), on either clock.

At boundary ``k + 1`` (time ``T_k + dt``) the loop sends the action chosen during step
``k``, reads the world and offers the new observation to the actor, which computes the
next action while the world moves (docs/realtime.md, "One step"):

1. wait until the boundary; collect the decision computed from ``x_k``;
2. if there is none by then, the step is **late** and the late rule picks the action:
   ``repeat`` the action applied during step ``k`` (default), send ``safe_action``, or
   ``wait`` for the decision (stepped worlds only: the step stretches, and the next
   boundary is ``dt`` after the stretched one);
3. send it (clipped into the action space, as ``RealTimeMDP`` does), read the world, build
   ``x_{k+1} = (s_{k+1}, a_{k+1})`` with the action actually applied, offer it: on the wall
   clock right after the read, before the consumer sees the step (its bookkeeping does not
   come out of the policy's budget); on the virtual clock after the consumer is done with
   it, since the modelled actor computes at the offer with the weights it has then (this
   order is what the virtual clock's determinism tests pin);
4. a boundary reached more than ``dt`` late (an overrun: a GC pause, a flush) re-anchors
   the schedule: the next one is ``dt`` after it, not a back-to-back catch-up boundary
   whose step would span no tick of a self-moving world (``reanchors`` counts them);
5. at the episode's end a world that moves on its own gets ``safe_action`` (when one is
   configured) right after the last read, so it rests while the consumer evaluates and
   checkpoints.

With staggered workers (:mod:`rtrl.realtime.staggered`, a policy slower than a step) the
decision collected in 1. is the newest finished one, computed from an observation
``action_age`` steps old; a step with none is late (inaction).

Each step yields a :class:`Step`: the transition ``(x_k, a_{k+1}, r_k, x_{k+1})`` with
``a_{k+1}`` the applied action, ``on_time`` (the actor's decision from ``x_k`` was ready by
the boundary), ``chosen`` (``a_{k+1}`` is that decision: on time, or waited for; RTAC's
target needs it, docs/realtime.md, "Late rows") and its timing. With a
:class:`~rtrl.realtime.world.SteppedWorld`, a virtual clock and a policy faster than ``dt``,
the transitions are those of stepping ``RealTimeMDP(env)`` with the same policy (Theorem 1;
tested).

On any exception (the world, the policy, Ctrl-C) and when the consumer stops the episode
early (closing the generator), the loop sends ``safe_action`` when one is configured
(a stepped world takes that step), then lets the exception propagate.
"""

from __future__ import annotations

import contextlib
import functools
import math
from collections.abc import Iterator
from dataclasses import dataclass
from typing import Any, Literal

import numpy as np
from gymnasium import spaces

from rtrl.realtime.actor import Actor, Decision
from rtrl.realtime.clock import Clock
from rtrl.realtime.delays import MeasuredDelays
from rtrl.realtime.priority import fifo, fifo_problem
from rtrl.realtime.world import Reading, World
from rtrl.wrappers.delay_layout import Delays
from rtrl.wrappers.spaces import (
    check_action_space,
    chosen_action,
    default_initial_action,
    dict_form,
    flatten,
    validate_initial_action,
)

LateRule = Literal["repeat", "safe", "wait"]
LATE_RULES: tuple[LateRule, ...] = ("repeat", "safe", "wait")


@dataclass(frozen=True)
class Timing:
    """When a step happened and how late (seconds of the loop's clock)."""

    boundary: float
    """Scheduled time of the boundary that ended the step (stretched for ``wait``)."""
    boundary_error: float
    """When the world received the action minus ``boundary``."""
    obs_age: float
    """Read time minus the time the observation was produced."""
    compute_s: float
    """Compute time of the applied decision (NaN when a late rule chose the action)."""
    lateness: float
    """0 on time; for ``wait`` the stretch; NaN when the decision was not waited for."""
    version: int
    """Weight snapshot of the applied decision (-1 when a late rule chose the action)."""
    ticks: int
    """Env steps the reward sums (1 in a stepped world)."""
    action_age: int = 1
    """Steps from the observation the applied decision was computed from to this step's
    boundary: 1 for the decision from ``x_k``, more for a staggered worker's older one (0
    when a late rule chose the action)."""
    action_age_s: float = math.nan
    """Seconds from that observation's read to the world's receipt of the action (NaN
    when a late rule chose it)."""


@dataclass(frozen=True)
class Step:
    """One transition of the loop and its timing."""

    index: int
    obs: Any
    action: Any
    """The action applied during the next step (``a_{k+1}``), late or not."""
    reward: float
    next_obs: Any
    terminated: bool
    truncated: bool
    on_time: bool
    """A new decision of the actor was ready by the boundary: the one from ``obs``, or with
    staggered workers the newest finished one (``timing.action_age`` steps old). False: the
    step is late (inaction) and a late rule chose the action."""
    chosen: bool
    """``action`` is the actor's decision from ``obs`` (on time, or waited for): False
    when a late rule (repeat, safe) chose it, or a staggered worker's older decision."""
    timing: Timing
    info: dict[str, Any]
    decision_obs: Any = None
    """The observation the applied decision was computed from, when it is not ``obs``
    (a staggered worker's older one, ``timing.action_age - 1`` steps before it); None
    otherwise."""
    delays: Delays | None = None
    """With measured delays (``LoopConfig.delays``): ``(α, κ, β)`` of ``next_obs``."""


@dataclass(frozen=True)
class LoopConfig:
    """How the loop keeps time and handles late actions."""

    dt: float
    """Seconds per step (> 0)."""
    late: LateRule = "repeat"
    safe_action: Any = None
    """Sent by ``late = "safe"`` and on every exit by exception (None: nothing is sent)."""
    initial_action: Any = None
    """Applied during the first step (default: the action space's centre, as RTMDP)."""
    observation: Literal["flat", "dict"] = "flat"
    """The form of ``x = (s, a)``, as ``RealTimeMDP(observation=...)``."""
    rt_priority: int | None = None
    """Wall clock: the loop's thread runs each episode under Linux's ``SCHED_FIFO`` at this
    priority (:mod:`rtrl.realtime.priority`; None: the normal policy)."""
    delays: tuple[int, int] | None = None
    """``(max α, max κ)``: ``x`` is the random-delay MDP's observation, its delays measured
    from the world's stamps (:mod:`rtrl.realtime.delays`); None: ``x = (s, a)``."""
    delay_observe: Literal["all", "state"] = "all"
    """With ``delays``: ``"state"`` shows the received state alone."""

    def check(self, world: World) -> None:
        """Raise ValueError naming the first bad field for this world."""
        if not (isinstance(self.dt, int | float) and math.isfinite(self.dt) and self.dt > 0):
            raise ValueError(f"dt must be a finite number of seconds > 0, got {self.dt!r}")
        if self.late not in LATE_RULES:
            raise ValueError(f"late must be one of {', '.join(LATE_RULES)}, got {self.late!r}")
        if self.late == "wait" and not world.can_wait:
            raise ValueError(
                f"late='wait' needs a world that waits, and {type(world).__name__} moves on "
                "its own: use late='repeat' or late='safe'"
            )
        if self.late == "safe" and self.safe_action is None:
            raise ValueError("late='safe' needs a safe_action")
        if self.observation not in ("flat", "dict"):
            raise ValueError(f"observation must be 'flat' or 'dict', got {self.observation!r}")
        if self.delays is not None and not (
            len(self.delays) == 2 and all(isinstance(d, int) and d >= 0 for d in self.delays)
        ):
            raise ValueError(f"delays must be (max alpha, max kappa) >= 0, got {self.delays!r}")
        if self.delay_observe not in ("all", "state"):
            raise ValueError(f"delay_observe must be 'all' or 'state', got {self.delay_observe!r}")
        problem = fifo_problem(self.rt_priority)
        if problem is not None:
            raise ValueError(f"rt_priority: {problem}")


class Augment:
    """``x = (s, a)`` in RealTimeMDP's flat or dict form, from a state space and an action space."""

    delays = None
    """No measured delays (those of :class:`~rtrl.realtime.delays.MeasuredDelays`)."""

    def __init__(self, state_space: spaces.Space[Any], action_space: Any, form: str):
        self.state_space, self.action_space, self.form = state_space, action_space, form

    def __call__(self, state: Any, action: Any) -> Any:
        if self.form == "dict":
            return dict_form(self.state_space, state, "action", action)
        return np.concatenate(
            [flatten(self.state_space, state), flatten(self.action_space, action)]
        )

    def start(self, reading: Reading, action: Any) -> Any:
        """``x_0`` at a reset (the interface of :class:`~rtrl.realtime.delays.MeasuredDelays`)."""
        return self(reading.obs, action)

    def next(self, reading: Reading, action: Any, new: bool, read_at: float) -> Any:
        """``x_{k+1}`` from the reading after boundary ``k + 1``'s send of ``action``."""
        return self(reading.obs, action)


class RealTimeLoop:
    """Runs episodes of ``world`` with ``actor`` against ``clock``."""

    def __init__(self, world: World, actor: Actor, clock: Clock, config: LoopConfig) -> None:
        config.check(world)
        if config.late == "wait" and not actor.waits:
            raise ValueError(
                "late='wait' waits for the decision from the step's own observation; "
                "staggered workers apply the newest finished one: use repeat or safe"
            )
        self.world, self.actor, self.clock, self.config = world, actor, clock, config
        self.action_space = check_action_space(world.action_space)
        self.initial_action = self.default_initial_action(self.action_space, config)
        self.safe_action = (
            None
            if config.safe_action is None
            else chosen_action(self.action_space, config.safe_action)
        )
        self.augment: Augment | MeasuredDelays = Augment(
            world.observation_space, self.action_space, config.observation
        )
        if config.delays is not None:
            self.augment = MeasuredDelays(
                world.observation_space,
                self.action_space,
                config.observation,
                *config.delays,
                config.dt,
                config.delay_observe,
            )
        self.late_steps = 0
        self.steps = 0
        self.ended = False
        """The current episode's last step was read (no step may follow it)."""
        self.reanchors = 0
        """Boundaries more than ``dt`` late, after which the schedule restarted from them."""

    @staticmethod
    def default_initial_action(space: Any, config: LoopConfig) -> Any:
        """``config.initial_action`` checked, or RealTimeMDP's default (the space's centre)."""
        space = check_action_space(space)
        c = config.initial_action
        return default_initial_action(space) if c is None else validate_initial_action(space, c)

    def _rehearse(self, index: int, due: float, applied: Any) -> None:
        """The boundary's own work, results dropped: keeps its code and data in the caches
        while the clock spins (after a sleep they are cold: 60x slower)."""
        self.actor.collect(index, due)
        chosen_action(self.action_space, applied)

    def _anchor(self, scheduled: float, received: float) -> float:
        """The next boundary's anchor: ``scheduled``, or ``received`` after an overrun of
        more than a period (re-anchored: no back-to-back boundaries to catch up)."""
        if received - scheduled > self.config.dt:
            self.reanchors += 1
            return received
        return scheduled

    def _decide(
        self, index: int, due: float, applied: Any
    ) -> tuple[Any, Decision | None, bool, float, float]:
        """Boundary ``index``'s action: the actor's decision, else the late rule's (``wait``
        stretches the step); with the decision, whether it was on time, the lateness (NaN
        for a late rule that did not wait) and the boundary as it happened."""
        decision = self.actor.collect(index, due)
        if decision is not None:
            return decision.action, decision, True, 0.0, due
        self.late_steps += 1
        action, decision = self._late_action(index, applied)
        if decision is None:
            return action, None, False, math.nan, due
        boundary = self.clock.wait_until(max(due, decision.finished))  # waited: stretched
        return decision.action, decision, False, boundary - due, boundary

    def _late_action(self, index: int, applied: Any) -> tuple[Any, Decision | None]:
        if self.config.late == "wait":
            return None, self.actor.wait_for(index)
        if self.config.late == "safe":
            return self.safe_action, None
        return applied, None

    def episode(self, seed: int | None = None) -> Iterator[Step]:
        """Yield the steps of one episode (the world's reset blocks first)."""
        self.ended = False
        try:
            with fifo(None if self.clock.virtual else self.config.rt_priority):
                yield from self._episode(seed)
        except BaseException:
            # not after the episode's last step: a stepped world would take one step more
            if self.safe_action is not None and not self.ended:
                with contextlib.suppress(Exception):  # the world itself may have failed
                    self.world.send(self.safe_action)
            raise

    def _episode(self, seed: int | None) -> Iterator[Step]:
        dt = self.config.dt
        self.actor.reset()
        reading = self.world.reset(seed)
        applied = self.initial_action
        self.world.send(applied)
        boundary = self.world.received_at
        x = self.augment.start(reading, applied)
        self.actor.offer(x, 0, self.clock.now())
        index = 0
        while True:
            due = boundary + dt
            self.clock.wait_until(due, functools.partial(self._rehearse, index, due, applied))
            action, decision, on_time, lateness, boundary = self._decide(index, due, applied)
            action = chosen_action(self.action_space, action)
            self.world.send(action)
            received = self.world.received_at
            reading = self.world.read()
            read_at = self.clock.now()
            new = decision is not None or self.config.late == "safe"  # not a repeat
            x_next = self.augment.next(reading, action, new, read_at)
            ended = self.ended = reading.terminated or reading.truncated
            if ended and self.safe_action is not None and not self.world.can_wait:
                self.world.send(self.safe_action)  # at rest through the consumer's episode end
            if not (ended or self.clock.virtual):  # the policy's budget starts at the read
                self.actor.offer(x_next, index + 1, read_at)
            scheduled, boundary = boundary, self._anchor(boundary, received)
            timing = _timing(index, scheduled, received, read_at, reading, decision, lateness)
            self.steps += 1
            chosen = decision is not None and decision.index == index
            yield Step(
                index,
                x,
                action,
                reading.reward,
                x_next,
                terminated=reading.terminated,
                truncated=reading.truncated,
                on_time=on_time,
                chosen=chosen,
                timing=timing,
                info=reading.info,
                decision_obs=None if decision is None or chosen else decision.obs,
                delays=self.augment.delays,
            )
            if ended:
                return
            applied, x, index = action, x_next, index + 1
            if self.clock.virtual:  # its modelled actor computes at the offer: keep the order
                self.actor.offer(x, index, read_at)


def _timing(
    index: int,
    scheduled: float,
    received: float,
    read_at: float,
    reading: Reading,
    decision: Decision | None,
    lateness: float,
) -> Timing:
    """Step ``index``'s timing record (docs/realtime.md, "Telemetry")."""
    return Timing(
        boundary=scheduled,
        boundary_error=received - scheduled,
        obs_age=read_at - reading.time,
        compute_s=decision.compute_s if decision is not None else math.nan,
        lateness=lateness,
        version=decision.version if decision is not None else -1,
        ticks=reading.ticks,
        action_age=0 if decision is None else index + 1 - decision.index,
        action_age_s=math.nan if decision is None else received - decision.offered,
    )
