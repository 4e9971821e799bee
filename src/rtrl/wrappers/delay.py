"""``ActionDelay``: the k-step action delay; ``RealTimeMDP`` is its ``k = 1`` case.

One implementation holds the queue of pending actions, builds the observation
``s ⊕ a_1 ⊕ … ⊕ a_k`` (flat) or a one-level dict (``{"observation": s, "action": (a_1, …,
a_k)}``, or a ``Dict`` state's own keys followed by ``"action"``) and exposes its
:class:`~rtrl.wrappers.layout.ObservationLayout`. ``RealTimeMDP`` (:mod:`rtrl.wrappers.rtmdp`)
only fixes ``k = 1``.
"""

from __future__ import annotations

from collections import deque
from typing import Any, Final

import gymnasium as gym
import numpy as np
from gymnasium.core import ActType, ObsType

from rtrl.wrappers.layout import ObservationLayout
from rtrl.wrappers.spaces import (
    ActionSpace,
    Form,
    augment,
    augmented_space,
    check_augmentation,
    chosen_action,
    flat_dim,
    stack_actions,
    to_builtin,
)


def check_k(k: object) -> int:
    """Return ``k`` as an ``int`` if it is a non-negative integer; raise otherwise."""
    if isinstance(k, bool) or not isinstance(k, int | np.integer):
        raise TypeError(f"k must be a non-negative int, got {k!r} of type {type(k).__name__}")
    if k < 0:
        raise ValueError(f"k must be a non-negative int, got {k!r}")
    return int(k)


class ActionDelay(gym.Wrapper[Any, ActType, ObsType, ActType], gym.utils.RecordConstructorArgs):
    """Delays every action by ``k`` steps; the pending actions follow ``s`` in the observation.

    The constant-delay MDP of Walsh et al. (2008); Ramstedt & Pal (2019, §3) note that the
    RTMDP (Def. 4) is its ``k = 1`` case, which :class:`~rtrl.wrappers.RealTimeMDP` is.

    * ``reset()`` fills the queue with ``k`` copies of the initial action ``c`` and returns
      ``(s_0, c, …, c)``.
    * ``step(â)`` applies the oldest pending action to the wrapped env, appends a copy of
      ``â`` (Box actions clipped into the action space first) and returns
      ``(s_{t+1}, a_{t+2-k}, …, â)`` with the wrapped env's reward, as a Python ``float``,
      and flags, as Python ``bool``.
    * ``k = 0`` is the identity: the observation (and its space) stay unchanged and actions
      are applied at once, as given.

    Observation forms (``k ≥ 1``):

    * ``"flat"`` (default): a float32 ``Box`` ``s ⊕ a_1 ⊕ … ⊕ a_k`` (oldest action first),
      Discrete parts one-hot encoded (see :mod:`rtrl.wrappers.spaces`).
    * ``"dict"``: ``{"observation": s, "action": pending}`` with native sub-spaces; for
      ``k = 1`` ``pending`` is an element of the action space, for ``k > 1`` the actions are
      stacked on axis 0 (Box: ``(k, *shape)``; Discrete: a ``MultiDiscrete`` of ``k``).
      A ``Dict`` state is merged rather than nested: its own keys, in its order, then
      ``"action"`` (``{**s, "action": pending}``), so the observation stays one level deep
      (as replay buffers and Stable-Baselines3's ``MultiInputPolicy`` need). A ``Dict`` state
      with a key ``"action"`` is refused (``ValueError``): rename that key first, or use the
      flat form.

    ``observation_layout`` (read it with ``env.get_wrapper_attr("observation_layout")``)
    gives the slices of ``s`` and of the pending actions in the flat vector; in the dict form
    they index ``gymnasium.spaces.flatten(env.observation_space, obs)``, which is ``flatten(s)
    ⊕ flatten(pending)`` since the state's keys come first. For ``k = 0`` it describes the
    flattened unchanged observation with ``num_actions = 0``.

    Example:
        >>> import gymnasium as gym
        >>> import numpy as np
        >>> from rtrl.wrappers import ActionDelay
        >>> env = ActionDelay(gym.make("Pendulum-v1"), k=2)
        >>> obs, info = env.reset(seed=0)
        >>> obs[3:]  # the two pending actions, oldest first: both c = 0
        array([0., 0.], dtype=float32)
        >>> obs, *_ = env.step(np.array([1.5], dtype=np.float32))  # applies c, queues 1.5
        >>> obs[3:]
        array([0. , 1.5], dtype=float32)
        >>> env.get_wrapper_attr("observation_layout").next_action(0)
        slice(3, 4, None)
    """

    def __init__(
        self,
        env: gym.Env[ObsType, ActType],
        k: int,
        initial_action: Any = None,
        observation: Form = "flat",
    ) -> None:
        """Wrap ``env`` with a delay of ``k`` steps.

        Args:
            env: The environment to wrap; its action space must be Box or Discrete.
            k: Number of pending actions (a non-negative int).
            initial_action: ``c``, the action pending at reset. Default: the centre of a
                bounded Box action space, ``start`` of a Discrete one. A given value is cast
                to the action dtype and must lie in the action space.
            observation: ``"flat"`` (float32 vector) or ``"dict"`` (native sub-spaces).

        Raises:
            TypeError: if ``k`` is not an int.
            ValueError: for a negative ``k``, an unknown ``observation`` form, an unsupported
                space, a ``Dict`` state with a key ``"action"`` in the dict form (``k ≥ 1``),
                an unbounded Box action space without ``initial_action``, or an
                ``initial_action`` outside the action space.
        """
        k = check_k(k)
        form, action_space, c = check_augmentation(
            env, observation, initial_action, type(self).__name__, k
        )
        gym.utils.RecordConstructorArgs.__init__(
            self, k=k, initial_action=to_builtin(initial_action), observation=form
        )
        gym.Wrapper.__init__(self, env)

        self.k: Final[int] = k
        self.form: Final[Form] = form
        self.initial_action: Final[Any] = c
        self.observation_layout: Final[ObservationLayout] = ObservationLayout.from_dims(
            form, flat_dim(env.observation_space), flat_dim(action_space), k
        )
        self._env_action_space: Final[ActionSpace] = action_space
        if k > 0:
            self.observation_space = augmented_space(form, env.observation_space, action_space, k)
        self._pending: deque[Any] = deque()

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[Any, dict[str, Any]]:
        """Reset the wrapped env; all ``k`` pending actions become the initial action ``c``."""
        obs, info = self.env.reset(seed=seed, options=options)
        if self.k == 0:
            return obs, info
        # k fresh copies of c (``stack_actions`` of one action copies it)
        c = [self.initial_action]
        self._pending = deque(stack_actions(self._env_action_space, c) for _ in range(self.k))
        return self._observe(obs), info

    def step(self, action: ActType) -> tuple[Any, float, bool, bool, dict[str, Any]]:
        """Apply the oldest pending action, queue a (clipped) copy of ``action``."""
        if self.k == 0:
            obs, reward, terminated, truncated, info = self.env.step(action)
            return obs, float(reward), bool(terminated), bool(truncated), info
        if not self._pending:
            raise gym.error.ResetNeeded("call reset() before step()")
        chosen = chosen_action(self._env_action_space, action)
        obs, reward, terminated, truncated, info = self.env.step(self._pending[0])
        self._pending.popleft()
        self._pending.append(chosen)
        return self._observe(obs), float(reward), bool(terminated), bool(truncated), info

    def _observe(self, state: ObsType) -> Any:
        """``s ⊕ pending`` in the chosen form; never aliases the stored actions."""
        pending = list(self._pending)
        return augment(
            self.form, self.env.observation_space, state, self._env_action_space, pending
        )
