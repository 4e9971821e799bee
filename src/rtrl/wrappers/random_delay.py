"""``RandomDelayMDP``: random observation and action delays (Bouteiller et al., ICLR 2021).

The remote side (the env) and the agent exchange states and actions through channels that
take a random number of steps; the conventions are rlrd's (``rlrd/wrappers_rd.py``), so that
results compare with the paper's. The full model, its timeline and where rtrl departs from
rlrd are in ``docs/delays.md``.
"""

from __future__ import annotations

import copy
from collections import deque
from dataclasses import dataclass
from typing import Any, Final, Literal, NamedTuple

import gymnasium as gym
import numpy as np
from gymnasium.core import ActType, ObsType

from rtrl.wrappers.delay_distributions import DelayDistribution, as_delay_distribution
from rtrl.wrappers.delay_layout import (
    Delays,
    RandomDelayLayout,
    delayed_space,
    delays_space,
    dict_observation,
    flat_observation,
)
from rtrl.wrappers.spaces import (
    ActionSpace,
    Form,
    check_action_space,
    check_dict_key,
    check_form,
    check_state_space,
    chosen_action,
    default_initial_action,
    flat_dim,
    flatten,
    stack_actions,
    to_builtin,
    validate_initial_action,
)

Observe = Literal["all", "state"]

#: Mixed with the reset seed for the delay draws: a stream of its own, so that the delays
#: neither consume nor mirror the wrapped env's random numbers.
DELAY_STREAM: Final[int] = 0x52444D50  # "RDMP"


@dataclass
class _Produced:
    """A state the env produced, on its way to the agent."""

    index: int
    """``n`` of ``s_n``: the number of env steps before it (its capture time)."""
    state: Any
    reward: float
    """``r_{n-1}``, the reward of the step that produced it (0 for ``s_0``)."""
    terminated: bool
    truncated: bool
    info: dict[str, Any]
    kappa: int
    beta: int
    arrival: int
    """The first agent time at which the agent may see it."""


class _Arguments(NamedTuple):
    observation_delay: DelayDistribution
    action_transfer: DelayDistribution
    form: Form
    action_space: ActionSpace
    initial_action: Any


def check_arguments(
    env: gym.Env[Any, Any],
    observation_delay: object,
    action_transfer: object,
    initial_action: Any,
    observation: object,
    observe: object,
) -> _Arguments:
    """:class:`RandomDelayMDP`'s checks, in order; ``ValueError`` quoting the first bad value.

    Refused: a delay that is not a non-negative int, a :class:`DelayDistribution` or its
    ``to_spec()`` (the distribution's own checks: negative or non-integer delays,
    probabilities that do not sum to 1, an empty range); an unknown ``observe`` or form;
    ``observe="state"`` with the dict form; an unsupported space; a Dict state with a key
    ``"actions"`` or ``"delays"`` in the dict form; a bad ``initial_action``.
    """
    alpha = as_delay_distribution(observation_delay, "observation_delay")
    kappa = as_delay_distribution(action_transfer, "action_transfer")
    if observe not in ("all", "state"):
        raise ValueError(f"observe must be 'all' or 'state', got {observe!r}")
    form = check_form(observation)
    if observe == "state" and form == "dict":
        raise ValueError(
            "observe='state' returns the env's own observation, so the observation form "
            f"must stay 'flat', got {observation!r}"
        )
    action_space = check_action_space(env.action_space)
    check_state_space(env.observation_space, form)
    if form == "dict":
        for key in ("actions", "delays"):
            check_dict_key(env.observation_space, key, "RandomDelayMDP")
    if initial_action is None:
        c = default_initial_action(action_space)
    else:
        c = validate_initial_action(action_space, initial_action)
    return _Arguments(alpha, kappa, form, action_space, c)


class RandomDelayMDP(gym.Wrapper[Any, ActType, ObsType, ActType], gym.utils.RecordConstructorArgs):
    """The random-delay MDP of Bouteiller, Ramstedt, Beltrame, Pal & Binas (ICLR 2021, Def. 1).

    Each state ``s_n`` the env produces reaches the agent after an observation delay drawn
    from ``observation_delay`` (0: in the same step); each action the agent sends reaches
    the env after a transfer drawn from ``action_transfer``, and is applied from the next
    step on, so the action delay is ``1 + κ`` (``0, 0`` is the RTMDP, Ramstedt & Pal 2019).

    * The agent sees the most recently *produced* state that has arrived, the last ``K``
      actions it sent (oldest first; ``K = max α + max κ + 1``, as rlrd sizes it) and the
      delays ``(α, κ, β)`` of that state (:class:`~rtrl.wrappers.delay_layout.Delays`):
      the action applied from that state is at index ``α + κ`` counted from the newest
      (:meth:`RandomDelayLayout.sent_action`), the one that produced it at ``α + β``.
    * The env applies the most recently *sent* action that has arrived.
    * ``reset()`` fills the buffer with ``K`` copies of ``c`` (arrived when sent) and
      returns ``s_0`` with ``(α, κ, β) = (0, 0, 1)``; ``s_0`` then ages until ``s_1`` arrives.
    * Rewards: each step returns the rewards of all env steps up to the received state not
      handed out before (0 when nothing newer arrived), so the episode return is the env's.
    * Ends: once the env's episode ends its last state is resent (a fresh draw each step)
      until it arrives; the agent's episode then ends with the env's flags (terminated and
      truncated kept apart), up to ``max α`` steps after the env's.
    * Draws come from the wrapper's own generator, seeded by ``reset(seed=...)``, so an
      episode is a function of its reset seed and actions.

    Forms (see :mod:`rtrl.wrappers.delay_layout`): ``"flat"`` (float32 ``s ⊕ a_1 ⊕ … ⊕
    a_K ⊕ onehot(α) ⊕ onehot(κ) ⊕ onehot(β − 1)``) or ``"dict"`` (``{"observation",
    "actions", "delays"}``); ``observation_layout`` holds the slices. ``observe="state"``
    shows the received state alone, unchanged (rlrd's ``UnseenRandomDelayWrapper``: the
    baseline of plain SAC). ``conservative=True`` holds every state and action until the
    largest delay (Lee, Kim, Jeong & Han, arXiv 2507.18992, 2025): the delays become the
    constants ``max α`` and ``max κ``. ``delays`` holds the current ``(α, κ, β)``.

    Example:
        >>> import gymnasium as gym
        >>> import numpy as np
        >>> from rtrl.wrappers import DelayDistribution, RandomDelayMDP
        >>> env = RandomDelayMDP(
        ...     gym.make("Pendulum-v1"),
        ...     observation_delay=DelayDistribution.uniform(0, 2),
        ...     action_transfer=1,
        ... )
        >>> layout = env.get_wrapper_attr("observation_layout")
        >>> layout.num_actions, layout.size  # K = 2 + 1 + 1; 3 + 4 + (3 + 2 + 2)
        (4, 14)
        >>> obs, info = env.reset(seed=0)
        >>> env.delays  # s_0 at reset
        Delays(alpha=0, kappa=0, beta=1)
        >>> for t in range(4):
        ...     obs, reward, terminated, truncated, info = env.step(np.array([t / 2], np.float32))
        >>> obs[layout.action]  # the last K actions sent, oldest first
        array([0. , 0.5, 1. , 1.5], dtype=float32)
        >>> alpha, kappa, beta = env.delays  # s_3, one step old
        >>> alpha, kappa, beta
        (1, 1, 2)
        >>> obs[layout.sent_action(alpha + kappa)]  # applied from s_3: sent at step 1
        array([0.5], dtype=float32)
        >>> obs[layout.alpha].argmax(), obs[layout.beta].argmax() + 1  # the one-hot codes
        (np.int64(1), np.int64(2))
    """

    def __init__(
        self,
        env: gym.Env[ObsType, ActType],
        observation_delay: DelayDistribution | int = 0,
        action_transfer: DelayDistribution | int = 0,
        initial_action: Any = None,
        observation: Form = "flat",
        observe: Observe = "all",
        conservative: bool = False,
    ) -> None:
        """Wrap ``env`` with random delays.

        Args:
            env: the environment; its action space must be Box or Discrete.
            observation_delay: α's transfer distribution, or an int for a constant delay.
            action_transfer: κ's transfer distribution, or an int; the action delay is
                one step (inference) more.
            initial_action: ``c`` (default: the centre of a bounded Box action space,
                ``start`` of a Discrete one).
            observation: ``"flat"`` (float32 vector) or ``"dict"`` (native sub-spaces).
            observe: ``"all"`` (state, actions, delays) or ``"state"`` (the received state
                alone, in the env's own space; ``observation`` must then be ``"flat"``).
            conservative: hold states and actions until the largest delays.

        Raises:
            ValueError: quoting the first bad argument (:func:`check_arguments`).
        """
        alpha, kappa, form, action_space, c = check_arguments(
            env, observation_delay, action_transfer, initial_action, observation, observe
        )
        if not isinstance(conservative, bool):
            raise ValueError(f"conservative must be a bool, got {conservative!r}")
        gym.utils.RecordConstructorArgs.__init__(
            self,
            observation_delay=alpha.to_spec(),
            action_transfer=kappa.to_spec(),
            initial_action=to_builtin(initial_action),
            observation=form,
            observe=observe,
            conservative=conservative,
        )
        gym.Wrapper.__init__(self, env)
        if conservative:  # every transfer padded to the largest: constant delays
            constant = DelayDistribution.constant
            alpha, kappa = constant(alpha.max), constant(kappa.max)
        self.observation_delay: Final[DelayDistribution] = alpha
        self.action_transfer: Final[DelayDistribution] = kappa
        self.form: Final[Form] = form
        self.observe: Final[Observe] = observe
        self.initial_action: Final[Any] = c
        self.num_actions: Final[int] = alpha.max + kappa.max + 1
        self._env_action_space: Final[ActionSpace] = action_space
        state_space = env.observation_space
        layout = RandomDelayLayout.from_dims(
            form, flat_dim(state_space), flat_dim(action_space), alpha.max, kappa.max
        )
        self.observation_layout: Final[RandomDelayLayout | None] = (
            layout if observe == "all" else None
        )
        if observe == "all":  # else the env's own space
            codes = delays_space(alpha.max, kappa.max)
            self.observation_space = delayed_space(
                form, state_space, action_space, self.num_actions, codes
            )
        self.delays = Delays(0, 0, 1)
        self._rng: np.random.Generator | None = None
        self._reset_state()

    def _reset_state(self) -> None:
        """Empty channels: call :meth:`reset` before :meth:`step`."""
        self._time = 0
        self._sent: deque[Any] = deque(maxlen=self.num_actions)  # oldest first
        self._sent_flat: deque[np.ndarray] = deque(maxlen=self.num_actions)  # their encodings
        self._arrivals: deque[int] = deque(maxlen=self.action_transfer.max + 1)
        self._next_sent, self._next_action = -1, self.initial_action
        self._in_flight: deque[_Produced] = deque()
        self._received: _Produced | None = None
        self._env_done = False

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[Any, dict[str, Any]]:
        """Reset the env and the channels; ``seed`` also seeds the delay draws."""
        obs, info = self.env.reset(seed=seed, options=options)
        if seed is not None or self._rng is None:  # as Gymnasium: None continues the stream
            entropy = None if seed is None else [int(seed), DELAY_STREAM]
            self._rng = np.random.default_rng(entropy)
        self._reset_state()
        c = [self.initial_action]
        for sent in range(-self.num_actions, 0):  # K copies of c, each arrived when sent
            self._send(stack_actions(self._env_action_space, c), sent)
        self._received = _Produced(0, obs, 0.0, False, False, info, 0, 1, 0)
        self.delays = Delays(0, 0, 1)
        return self._observe(), info

    def step(self, action: ActType) -> tuple[Any, float, bool, bool, dict[str, Any]]:
        """Send ``action``; let the env apply the newest arrived action; receive a state.

        Draw order (one generator): the action's transfer, then the produced (or resent)
        state's delay.
        """
        received = self._received
        if received is None:
            raise gym.error.ResetNeeded("call reset() before step()")
        if received.terminated or received.truncated:
            raise gym.error.ResetNeeded("the episode has ended: call reset() before step()")
        assert self._rng is not None
        t = self._time
        self._send(
            chosen_action(self._env_action_space, action),
            t + self.action_transfer.sample(self._rng),
        )
        if self._env_done:  # the last state is resent until it arrives
            last = self._in_flight[-1]
            last.arrival = min(last.arrival, t + 1 + self.observation_delay.sample(self._rng))
        else:
            self._step_env(t)
        self._time = t + 1
        reward = self._receive(t + 1)
        now = self._received
        assert now is not None
        return self._observe(), reward, now.terminated, now.truncated, dict(now.info)

    def _step_env(self, t: int) -> None:
        """Env step ``t``: apply the action chosen at step ``t - 1``, then pick the newest
        arrived action for step ``t + 1`` and send the produced state ``s_{t+1}``."""
        obs, reward, terminated, truncated, info = self.env.step(self._next_action)
        beta = t - self._next_sent  # the index (newest first) of the action just applied
        # the newest arrived: the oldest in the window (sent max κ ago) has surely arrived
        age = next(i for i, arrival in enumerate(reversed(self._arrivals)) if arrival <= t)
        self._next_sent, self._next_action = t - age, self._sent[-1 - age]
        assert self._rng is not None
        arrival = t + 1 + self.observation_delay.sample(self._rng)
        flags = bool(terminated), bool(truncated)
        produced = _Produced(t + 1, obs, float(reward), *flags, info, age, beta, arrival)
        self._in_flight.append(produced)
        self._env_done = terminated or truncated

    def _receive(self, now: int) -> float:
        """Take the newest produced state that has arrived by ``now``; the rewards of the
        steps up to it not handed out yet (overtaken states included), else 0."""
        arrived = [i for i, produced in enumerate(self._in_flight) if produced.arrival <= now]
        reward = 0.0
        if arrived:
            for _ in range(arrived[-1] + 1):
                self._received = self._in_flight.popleft()
                reward += self._received.reward
        received = self._received
        assert received is not None
        self.delays = Delays(now - received.index, received.kappa, received.beta)
        return reward

    def _send(self, action: Any, arrival: int) -> None:
        self._sent.append(action)
        self._sent_flat.append(flatten(self._env_action_space, action))
        self._arrivals.append(arrival)

    def _observe(self) -> Any:
        received = self._received
        assert received is not None
        state_space = self.env.observation_space
        if self.observe == "state":
            return copy.deepcopy(received.state)
        if self.form == "dict":
            sent = list(self._sent)
            return dict_observation(
                state_space, received.state, self._env_action_space, sent, self.delays
            )
        assert self.observation_layout is not None
        flat_actions = list(self._sent_flat)
        return flat_observation(
            state_space, received.state, flat_actions, self.delays, self.observation_layout
        )
