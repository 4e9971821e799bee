"""``TurnBasedMDP``: the turn-based augmentation TBMDP(E) (Ramstedt & Pal, 2019, appendix)."""

from __future__ import annotations

import copy
from typing import Any, Final

import gymnasium as gym
import numpy as np
from gymnasium import spaces
from gymnasium.core import ActType, ObsType

from rtrl.wrappers.spaces import (
    Form,
    check_dict_key,
    check_form,
    check_state_space,
    concat_boxes,
    dict_form,
    dict_form_space,
    flat_box,
    flatten,
)


class TurnBasedMDP(gym.Wrapper[Any, ActType, ObsType, ActType], gym.utils.RecordConstructorArgs):
    """The Turn-Based MDP ``TBMDP(E)`` (Ramstedt & Pal, 2019, appendix, Def. of TBMDP).

    An ordinary MDP with state ``(s, b)``, ``b ∈ {0, 1}``, that starts at ``b = 0``:

    * ``b = 0``: the action is ignored, ``s`` is held, the reward is ``0``, ``b → 1``
      (the agent's turn: the world waits).
    * ``b = 1``: the wrapped env steps with the action, the reward is ``r(s, a)``, ``b → 0``;
      terminated/truncated pass through (they are always ``False`` at ``b = 0`` steps).

    Run in real time (``RealTimeMDP(TurnBasedMDP(E))``), the action applied at a ``b = 1``
    step is the one chosen at the ``b = 0`` step from the same ``s``; Theorem 2 says that the
    2-step sub-MRP on the ``b = 0`` states, reduced to ``s``, is turn-based interaction
    with ``E``.

    Forms: ``"flat"`` (default) is the float32 ``Box`` ``s ⊕ b`` (``s`` flattened, Discrete
    parts one-hot, ``b`` one entry in ``[0, 1]``); ``"dict"`` is
    ``{"observation": s, "turn": b}`` with ``b`` in ``Discrete(2)``. A ``Dict`` state is
    merged, not nested: its own keys in its order, then ``"turn"`` (``{**s, "turn": b}``);
    a ``Dict`` state that has a key ``"turn"`` is refused (rename it, or use the flat form).

    Example:
        >>> import gymnasium as gym
        >>> import numpy as np
        >>> from rtrl.wrappers import TurnBasedMDP
        >>> env = TurnBasedMDP(gym.make("Pendulum-v1"))
        >>> obs, info = env.reset(seed=0)
        >>> obs  # s_0 ⊕ b, b = 0
        array([ 0.6520163 ,  0.758205  , -0.46042657,  0.        ], dtype=float32)
        >>> obs, reward, *_ = env.step(np.array([2.0], dtype=np.float32))  # ignored, s held
        >>> obs, reward
        (array([ 0.6520163 ,  0.758205  , -0.46042657,  1.        ], dtype=float32), 0.0)
        >>> obs, reward, *_ = env.step(np.array([2.0], dtype=np.float32))  # E steps
        >>> obs[-1], round(reward, 4)
        (np.float32(0.0), -0.7658)
    """

    def __init__(self, env: gym.Env[ObsType, ActType], observation: Form = "flat") -> None:
        """Wrap ``env`` into its turn-based version.

        Args:
            env: The environment ``E`` (any action space).
            observation: ``"flat"`` (float32 vector ``s ⊕ b``) or ``"dict"``.

        Raises:
            ValueError: for an unknown ``observation`` form or, in the flat form, an
                observation space that is not built from Box/Discrete/MultiBinary/
                MultiDiscrete (use the dict form for those); in the dict form, a ``Dict``
                state with a key ``"turn"``.
        """
        form = check_form(observation)
        if form == "flat":
            check_state_space(env.observation_space, form)
        else:
            check_dict_key(env.observation_space, "turn", type(self).__name__)
        gym.utils.RecordConstructorArgs.__init__(self, observation=form)
        gym.Wrapper.__init__(self, env)

        self.form: Final[Form] = form
        if form == "flat":
            turn = spaces.Box(0.0, 1.0, (1,), dtype=np.float32)
            self.observation_space = concat_boxes([flat_box(env.observation_space), turn])
        else:
            self.observation_space = dict_form_space(
                env.observation_space, "turn", spaces.Discrete(2)
            )
        self._state: Any = None
        self._turn = 0

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[Any, dict[str, Any]]:
        """Reset the wrapped env; the turn starts at ``b = 0``."""
        obs, info = self.env.reset(seed=seed, options=options)
        self._hold(obs, turn=0)
        return self._observe(), info

    def step(self, action: ActType) -> tuple[Any, float, bool, bool, dict[str, Any]]:
        """``b = 0``: hold ``s``, reward 0; ``b = 1``: step the wrapped env with ``action``."""
        if self._state is None:
            raise gym.error.ResetNeeded("call reset() before step()")
        if self._turn == 0:
            self._turn = 1
            return self._observe(), 0.0, False, False, {}
        obs, reward, terminated, truncated, info = self.env.step(action)
        self._hold(obs, turn=0)
        return self._observe(), float(reward), bool(terminated), bool(truncated), info

    def _hold(self, obs: ObsType, turn: int) -> None:
        # Flat: encode s once per env step. Dict: keep s, hand out copies (it is returned twice).
        self._state = flatten(self.env.observation_space, obs) if self.form == "flat" else obs
        self._turn = turn

    def _observe(self) -> Any:
        if self.form == "flat":
            return np.concatenate([self._state, np.array([self._turn], dtype=np.float32)])
        state = copy.deepcopy(self._state)
        return dict_form(self.env.observation_space, state, "turn", np.int64(self._turn))
