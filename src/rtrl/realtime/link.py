"""A network link between the loop and a world: random transfers on both channels.

:class:`DelayedLink` is a :class:`~rtrl.realtime.world.World` around a world. It stands in
for a network between an agent and a robot: each action the loop sends reaches the world
after a transfer drawn from ``action_transfer``, each state the world produces reaches the
loop after a delay drawn from ``observation_delay``, both in whole steps of ``dt``
(:class:`~rtrl.wrappers.DelayDistribution`), with the conventions of
:class:`~rtrl.wrappers.RandomDelayMDP` (docs/delays.md):

- the world applies the most recently *sent* action that has arrived; the loop reads the most
  recently *produced* state that has arrived, and the rewards of every state up to it that
  it has not been paid yet (the episode's return is the world's);
- the action sent at a reset (the initial one) arrives at once; after the world's episode
  ends, its last state is resent, with a fresh draw per step, until it arrives, and a
  stepped world is sent nothing more (a self-moving one holds what it gets, without ticks);
- draws come from the link's own generator, seeded from the reset's seed as
  ``RandomDelayMDP`` seeds its own, in its order (each step: the action's transfer, then the
  state's delay), so on the virtual clock a stepped world behind the link gives the loop
  exactly ``RandomDelayMDP``'s transitions (tested).

Transfers end at boundaries: the link moves what has arrived whenever the loop sends (once
per boundary: it then forwards the action in force, so a stepped world still takes one step
per boundary) and reads. Each reading carries its state's capture time and, as send numbers
of the loop, which action produced it and which is applied from it, from which
:class:`~rtrl.realtime.delays.MeasuredDelays` measures ``(α, κ, β)``; its ``info`` holds
``link_age``, the boundaries since the link took the state from the world (the α that
counting gives, to check the measured one against on the wall clock).
"""

from __future__ import annotations

import dataclasses
import heapq
from collections import deque
from typing import Any

import numpy as np

from rtrl.realtime.clock import Clock
from rtrl.realtime.delays import Recent
from rtrl.realtime.world import Reading, World
from rtrl.wrappers.delay_distributions import DelayDistribution
from rtrl.wrappers.random_delay import DELAY_STREAM


@dataclasses.dataclass
class _InFlight:
    reading: Reading
    arrival: int
    """The first boundary at which the loop may read it."""
    capture: int
    """The boundary at which the link took it from the world."""


class DelayedLink:
    """``world`` behind a link that delays actions and states by whole steps.

    Args:
        world: the world (stepped or self-moving, or your own).
        observation_delay: steps from a state's production to its arrival.
        action_transfer: steps from an action's send to its arrival (the action delay is
            one step more, as ``RandomDelayMDP``'s).
        clock: the loop's clock (for ``received_at`` once the world's episode has ended).
    """

    def __init__(
        self,
        world: World,
        observation_delay: DelayDistribution,
        action_transfer: DelayDistribution,
        clock: Clock,
    ) -> None:
        self.world, self.clock = world, clock
        self.observation_delay, self.action_transfer = observation_delay, action_transfer
        self.observation_space, self.action_space = world.observation_space, world.action_space
        self.can_wait = world.can_wait
        self.received_at = 0.0
        self._rng: np.random.Generator | None = None
        self._reset_state()

    def _reset_state(self) -> None:
        self._sends = 0
        self._queue: list[tuple[int, int, Any]] = []  # (arrival, send, action), a heap
        self._in_force: tuple[int, Any] | None = None  # (send, action) the world holds
        self._forwarded = Recent()  # the loop's send behind each of the world's sends
        self._in_flight: deque[_InFlight] = deque()
        self._received: Reading | None = None
        self._capture = 0  # the boundary at which the received state was taken
        self._last: Reading | None = None  # the world's last reading
        self._ended = False

    def reset(self, seed: int | None = None) -> Reading:
        reading = self.world.reset(seed)
        if seed is not None or self._rng is None:  # as RandomDelayMDP's generator
            self._rng = np.random.default_rng(None if seed is None else [int(seed), DELAY_STREAM])
        self._reset_state()
        self._received = self._last = reading
        return reading

    def send(self, action: Any) -> None:
        if self._received is None:
            raise RuntimeError("call reset() before send()")
        assert self._rng is not None
        send, self._sends = self._sends, self._sends + 1
        transfer = 0 if send == 0 else self.action_transfer.sample(self._rng)
        heapq.heappush(self._queue, (send + transfer, send, action))
        while self._queue and self._queue[0][0] <= send:  # arrived by this boundary
            _, number, arrived = heapq.heappop(self._queue)
            if self._in_force is None or number > self._in_force[0]:  # newest sent wins
                self._in_force = (number, arrived)
        if self._ended and self.can_wait:  # a stepped world would take a step past its end
            self.received_at = self.clock.now()
            return
        assert self._in_force is not None
        self._forwarded.append(self._in_force[0])
        self.world.send(self._in_force[1])
        self.received_at = self.world.received_at

    def read(self) -> Reading:
        if self._received is None:
            raise RuntimeError("call reset() before read()")
        assert self._rng is not None
        boundary = self._sends - 1
        delay = self.observation_delay.sample
        if self._ended:  # the last state is resent until it arrives
            last = self._in_flight[-1]
            last.arrival = min(last.arrival, boundary + delay(self._rng))
            ticks = 1  # a step of the delayed MDP, waiting for the world's last state
        else:
            reading = self.world.read()
            ticks = reading.ticks
            if reading is not self._last and reading.ticks > 0:  # a state it produced
                self._last = reading
                arrival = boundary + delay(self._rng)
                item = _InFlight(self._renumbered(reading), arrival, boundary)
                self._in_flight.append(item)
                self._ended = reading.terminated or reading.truncated
        return self._receive(boundary, ticks)

    def _renumbered(self, reading: Reading) -> Reading:
        """``reading`` with its sends counted as the loop's (the world counts its own)."""

        def loop_send(number: int | None) -> int | None:
            if number is None:
                return None
            return self._forwarded[number] if number >= 0 else 0

        return dataclasses.replace(
            reading,
            produced_by=loop_send(reading.produced_by),
            applied_from=loop_send(reading.applied_from),
        )

    def _receive(self, boundary: int, ticks: int) -> Reading:
        """The newest produced state arrived by ``boundary``, paid the rewards of the states
        up to it (overtaken ones too); the last received one, paid 0, if none arrived."""
        arrived = [i for i, item in enumerate(self._in_flight) if item.arrival <= boundary]
        reward = 0.0
        for _ in range(arrived[-1] + 1 if arrived else 0):
            item = self._in_flight.popleft()
            self._received, self._capture = item.reading, item.capture
            reward += item.reading.reward
        received = self._received
        assert received is not None
        info = {**received.info, "link_age": boundary - self._capture}
        return dataclasses.replace(received, reward=reward, ticks=ticks, info=info)

    def close(self) -> None:
        self.world.close()
