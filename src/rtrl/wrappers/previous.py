"""``PreviousAction``: the turn-based env with the last applied action in its observation."""

from __future__ import annotations

from typing import Any, Final

import gymnasium as gym
from gymnasium import spaces
from gymnasium.core import ActType, ObsType

from rtrl.wrappers.spaces import (
    ActionSpace,
    Form,
    augment,
    augmented_space,
    check_augmentation,
    chosen_action,
    stack_actions,
    to_builtin,
)


class PreviousAction(gym.Wrapper[Any, ActType, ObsType, ActType], gym.utils.RecordConstructorArgs):
    """The turn-based env ``E`` whose observation also holds the action applied last.

    ``RealTimeMDP(E)`` observes ``(s_t, a_t)``, the action about to be applied. An agent in
    the turn-based ``E`` applies its action at once, so the closest it can see is
    ``(s_t, a_{t-1})``, the action applied during the previous step (the initial action
    ``c`` at reset). The paper's reference code gave SAC in ``E`` this observation on the
    driving task, so that SAC in ``E`` and in ``RTMDP(E)`` see the same kind of input and
    differ only in when their actions take effect. Actions are applied at once (clipped
    into a Box action space, as ``RealTimeMDP`` stores them).

    Forms as :class:`~rtrl.wrappers.RealTimeMDP`: ``"flat"`` (float32 ``s ⊕ a_{t-1}``) or
    ``"dict"`` (``{**s, "action": a_{t-1}}`` for a ``Dict`` state, else
    ``{"observation": s, "action": a_{t-1}}``).

    Example:
        >>> import gymnasium as gym
        >>> import numpy as np
        >>> env = PreviousAction(gym.make("Pendulum-v1"))
        >>> obs, info = env.reset(seed=0)
        >>> obs[-1]  # c = 0
        np.float32(0.0)
        >>> obs, *_ = env.step(np.array([1.5], dtype=np.float32))  # applied now
        >>> obs[-1]
        np.float32(1.5)
    """

    def __init__(
        self,
        env: gym.Env[ObsType, ActType],
        initial_action: Any = None,
        observation: Form = "flat",
    ) -> None:
        """Wrap ``env``.

        Args:
            env: the environment; its action space must be Box or Discrete.
            initial_action: ``c``, the "previous" action shown at reset (default: the
                centre of a bounded Box, ``start`` of a Discrete space).
            observation: ``"flat"`` or ``"dict"``.

        Raises:
            ValueError: as :class:`~rtrl.wrappers.RealTimeMDP`.
        """
        form, action_space, c = check_augmentation(
            env, observation, initial_action, type(self).__name__
        )
        gym.utils.RecordConstructorArgs.__init__(
            self, initial_action=to_builtin(initial_action), observation=form
        )
        gym.Wrapper.__init__(self, env)
        self.form: Final[Form] = form
        self.initial_action: Final[Any] = c
        self._env_action_space: Final[ActionSpace] = action_space
        self.observation_space: spaces.Space[Any] = augmented_space(
            form, env.observation_space, action_space, 1
        )
        self._previous: Any = None

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[Any, dict[str, Any]]:
        """Reset the wrapped env; the previous action becomes ``c``."""
        obs, info = self.env.reset(seed=seed, options=options)
        self._previous = stack_actions(self._env_action_space, [self.initial_action])
        return self._observe(obs), info

    def step(self, action: ActType) -> tuple[Any, float, bool, bool, dict[str, Any]]:
        """Apply (a clipped copy of) ``action`` now; it shows in the next observation."""
        if self._previous is None:
            raise gym.error.ResetNeeded("call reset() before step()")
        applied = chosen_action(self._env_action_space, action)
        obs, reward, terminated, truncated, info = self.env.step(applied)
        self._previous = applied
        return self._observe(obs), float(reward), bool(terminated), bool(truncated), info

    def _observe(self, state: ObsType) -> Any:
        space = self._env_action_space
        return augment(self.form, self.env.observation_space, state, space, [self._previous])
