"""Delays measured on a clock, as the random-delay MDP's observation (docs/delays.md, "On a
clock").

The real-time loop's default observation is the RTMDP's ``x = (s, a)``: it assumes that a
state is read in the step it was captured and an action applied from the boundary it was
sent at. :class:`MeasuredDelays` drops that assumption: from the stamps of each reading (the
clock time its state was captured, which ``send`` produced it and which one is applied from
it, :class:`~rtrl.realtime.world.Reading`) it builds the observation of
:class:`~rtrl.wrappers.RandomDelayMDP`: the received state, the last ``K`` actions sent and
the delays ``(α, κ, β)``, so that a DCAC policy and the augmented baselines run, and learn,
against a clock. The rule, at boundary ``m`` (the ``m``-th send since the reset):

- ``α = ⌊age / dt + 1/4⌋``, ``age`` = read time − capture time: a state captured up to
  ``dt/4`` before a boundary counts as captured at it (a stepped world stamps its state right
  after the boundary, a self-moving one ticks mid-step), and a late read of up to ``3dt/4``
  counts as on time; the state's capture step is ``n = m − α``;
- ``κ = n − slot(applied_from)`` and ``β = n − slot(produced_by)``: the action sent at
  boundary ``j`` is at index ``n − j`` of the buffer at capture (rlrd's index, newest first).
  ``slot`` is the boundary that *sent* an action: a late step that repeats the previous
  action sends nothing new, so its repeat keeps the slot of the action it repeats, and the
  action's age grows by one per late step (late steps and staggered inaction are action
  delays, in the same columns); a safe action or a decision, however old its observation
  (staggered workers), is a new send;
- each delay is clipped into the layout's range (``0 … max α``, ``0 … max κ``, ``1 … max κ
  + 1``) and counted in ``clipped``: a delay the observation cannot hold still acts;
- a world that does not say which send produced a state (``produced_by`` None, as a custom
  world may) gets ``κ = 0, β = 1``, the RTMDP's assumption; the reset's state has them too.

On the virtual clock with a :class:`~rtrl.realtime.link.DelayedLink` the measured delays are
the drawn ones, and the observations those of ``RandomDelayMDP`` stepped with the same seed
and actions (tested).
"""

from __future__ import annotations

import math
from collections import deque
from typing import Any, Literal

import numpy as np
from gymnasium import spaces

from rtrl.realtime.world import Reading
from rtrl.wrappers.delay_layout import (
    Delays,
    RandomDelayLayout,
    dict_observation,
    flat_observation,
)
from rtrl.wrappers.spaces import ActionSpace, flat_dim, flatten

#: States captured up to this fraction of a step before a boundary count as captured at it.
CAPTURE_SLACK = 0.25

Observe = Literal["all", "state"]

#: Sends whose slots are kept (about 20 s at 50 Hz): an episode may run for hours, and a
#: delay reaching further back than this is clipped anyway.
KEPT_SENDS = 1024


class Recent:
    """The last ``keep`` items of an append-only sequence, indexed by their position in the
    whole sequence; an older position reads the oldest item kept."""

    def __init__(self, keep: int = KEPT_SENDS) -> None:
        self._items: deque[int] = deque(maxlen=keep)
        self._count = 0

    def append(self, item: int) -> None:
        self._items.append(item)
        self._count += 1

    def __len__(self) -> int:
        return self._count

    def __getitem__(self, position: int) -> int:
        first = self._count - len(self._items)
        return self._items[min(max(position - first, 0), len(self._items) - 1)]


def steps_of(age: float, dt: float) -> int:
    """``α`` of a state read ``age`` seconds after its capture: ``⌊age / dt + 1/4⌋ ≥ 0``."""
    return max(math.floor(age / dt + CAPTURE_SLACK), 0)


class MeasuredDelays:
    """The random-delay observation of each step of the loop, from the world's stamps.

    Args:
        state_space: the world's observation space.
        action_space: the world's action space (Box or Discrete).
        form: ``"flat"`` or ``"dict"``, as ``RandomDelayMDP(observation=...)``.
        max_alpha, max_kappa: the largest delays the observation holds (``K = max α + max
            κ + 1`` actions); larger measured ones are clipped.
        dt: seconds per step.
        observe: ``"all"`` (state, actions, delays) or ``"state"`` (the received state
            alone, as ``RandomDelayMDP(observe="state")``).
    """

    def __init__(
        self,
        state_space: spaces.Space[Any],
        action_space: ActionSpace,
        form: Literal["flat", "dict"],
        max_alpha: int,
        max_kappa: int,
        dt: float,
        observe: Observe = "all",
    ) -> None:
        self.state_space, self.action_space, self.form = state_space, action_space, form
        self.max_alpha, self.max_kappa, self.dt, self.observe = max_alpha, max_kappa, dt, observe
        self.num_actions = max_alpha + max_kappa + 1
        self.layout = RandomDelayLayout.from_dims(
            form, flat_dim(state_space), flat_dim(action_space), max_alpha, max_kappa
        )
        self.delays = Delays(0, 0, 1)
        """The delays of the last observation built."""
        self.clipped = 0
        """Delays clipped into the layout's range since the construction."""
        self._slots = Recent()
        self._sent: deque[Any] = deque(maxlen=self.num_actions)
        self._sent_flat: deque[np.ndarray] = deque(maxlen=self.num_actions)

    def start(self, reading: Reading, action: Any) -> Any:
        """``x_0`` at a reset: the first state, ``K`` copies of ``action`` (the initial
        one, sent at boundary 0 and arrived), ``(α, κ, β) = (0, 0, 1)``."""
        self._slots = Recent()
        self._slots.append(0)
        flat = flatten(self.action_space, action)
        for _ in range(self.num_actions):
            self._sent.append(action)
            self._sent_flat.append(flat)
        self.delays = Delays(0, 0, 1)
        return self._observe(reading.obs)

    def next(self, reading: Reading, action: Any, new: bool, read_at: float) -> Any:
        """``x_m`` after boundary ``m``'s send of ``action`` (``new``: a fresh send, not a
        late rule's repeat) and read of ``reading`` at clock time ``read_at``."""
        m = len(self._slots)
        self._slots.append(m if new else self._slots[m - 1])
        self._sent.append(action)
        self._sent_flat.append(flatten(self.action_space, action))
        alpha = steps_of(read_at - reading.time, self.dt)
        if reading.produced_by is None:  # s_0 (as RandomDelayMDP's), or a world that does
            kappa, beta = 0, 1  # not count its sends: each action applied when it is sent
        else:
            n = m - alpha
            kappa = n - self._slot(reading.applied_from)
            beta = n - self._slot(reading.produced_by)
        self.delays = self._clip(alpha, kappa, beta)
        return self._observe(reading.obs)

    def _slot(self, send: int | None) -> int:
        if send is None or send < 0:
            return 0
        return self._slots[send]

    def _clip(self, alpha: int, kappa: int, beta: int) -> Delays:
        clipped = Delays(
            min(max(alpha, 0), self.max_alpha),
            min(max(kappa, 0), self.max_kappa),
            min(max(beta, 1), self.max_kappa + 1),
        )
        if clipped != (alpha, kappa, beta):
            self.clipped += 1
        return clipped

    def _observe(self, state: Any) -> Any:
        if self.observe == "state":
            return np.copy(state)
        if self.form == "dict":
            return dict_observation(
                self.state_space, state, self.action_space, list(self._sent), self.delays
            )
        return flat_observation(
            self.state_space, state, list(self._sent_flat), self.delays, self.layout
        )
