"""``RealTimeMDP``: the real-time augmentation RTMDP(E) of Ramstedt & Pal (2019), Def. 4."""

from __future__ import annotations

from typing import Any

import gymnasium as gym
from gymnasium.core import ActType, ObsType

from rtrl.wrappers.delay import ActionDelay
from rtrl.wrappers.spaces import Form, to_builtin


class RealTimeMDP(ActionDelay[ActType, ObsType]):
    """The Real-Time MDP ``RTMDP(E)`` (Ramstedt & Pal, 2019, Def. 4).

    The observation is the augmented state ``x_t = (s_t, a_t)``: the environment state and
    the action that the wrapped env will apply during the next step. Acting turn-based on
    this wrapper is acting in real time on ``E`` (Theorem 1): the action chosen from
    ``x_t`` is only applied at step ``t + 1``.

    * ``reset()`` returns ``(s_0, c)`` with the initial action ``c``.
    * ``step(â_t)`` applies the stored ``a_t`` (not ``â_t``) to the wrapped env, which gives
      ``s_{t+1}`` and the reward ``r(s_t, a_t)``, then stores a copy ``a_{t+1} = â_t`` and
      returns ``(s_{t+1}, â_t)``. Box actions outside the action space are clipped into it
      before they are stored, so the observation lies in the observation space and shows
      exactly what will be applied. Rewards are Python floats; terminated/truncated pass
      through as Python bools (the action chosen on the last step is never applied).
    * ``c`` defaults to the centre of a bounded Box action space and to ``start`` of a
      Discrete one; an unbounded Box needs an explicit ``initial_action``.

    Forms: ``"flat"`` (default) is a float32 ``Box`` ``s ⊕ a`` with Discrete parts one-hot
    (usable by any Gymnasium learner, Stable-Baselines3 included); ``"dict"`` is
    ``{"observation": s, "action": a}`` with the native sub-spaces. A ``Dict`` state is
    merged, not nested: its own keys in its order, then ``"action"`` (``{**s, "action": a}``),
    one level deep as replay buffers and Stable-Baselines3's ``MultiInputPolicy`` need; a
    ``Dict`` state that has a key ``"action"`` is refused (rename it, or use the flat form).
    ``observation_layout`` (``env.get_wrapper_attr("observation_layout")``) holds the slices
    of ``s`` and ``a``; in the dict form they index
    ``gymnasium.spaces.flatten(env.observation_space, obs)`` (the state's keys come first).

    Vectorised, one line (each sub-env gets its own wrapper)::

        envs = gym.make_vec("Pendulum-v1", num_envs=8, vectorization_mode="sync",
                            wrappers=[RealTimeMDP])

    With Gymnasium's default next-step autoreset, the step after a terminal one ignores its
    action and resets the sub-env through this wrapper, so the observation it returns is
    ``(s_0, c)``: the stored action is reset to ``c``.

    This is ``ActionDelay(env, k=1)``; it records its own constructor arguments, so
    ``gym.make(env.spec)`` rebuilds it (an array ``initial_action`` is recorded as a list).

    Example:
        >>> import gymnasium as gym
        >>> import numpy as np
        >>> from rtrl.wrappers import RealTimeMDP
        >>> env = RealTimeMDP(gym.make("Pendulum-v1"))
        >>> env.observation_space
        Box([-1. -1. -8. -2.], [1. 1. 8. 2.], (4,), float32)
        >>> obs, info = env.reset(seed=0)
        >>> obs  # s_0 ⊕ c, with c = 0 the centre of [-2, 2]
        array([ 0.6520163 ,  0.758205  , -0.46042657,  0.        ], dtype=float32)
        >>> obs, reward, terminated, truncated, info = env.step(np.array([3.0]))
        >>> obs[-1]  # â_0, clipped into [-2, 2]; applied at the next step
        np.float32(2.0)
        >>> layout = env.get_wrapper_attr("observation_layout")
        >>> layout.state, layout.action
        (slice(0, 3, None), slice(3, 4, None))
        >>> envs = gym.make_vec(
        ...     "Pendulum-v1", num_envs=2, vectorization_mode="sync", wrappers=[RealTimeMDP]
        ... )
        >>> envs.observation_space.shape
        (2, 4)
        >>> timed = gym.wrappers.TimeAwareObservation(gym.make("Pendulum-v1"), flatten=False)
        >>> env = RealTimeMDP(timed, observation="dict")  # a Dict state: keys merged
        >>> list(env.observation_space)
        ['obs', 'time', 'action']
        >>> obs, info = env.reset(seed=0)
        >>> list(obs), obs["time"], obs["action"]  # s_0's own parts, then c
        (['obs', 'time', 'action'], array([0], dtype=int32), array([0.], dtype=float32))
    """

    def __init__(
        self,
        env: gym.Env[ObsType, ActType],
        initial_action: Any = None,
        observation: Form = "flat",
    ) -> None:
        """Wrap ``env`` into its real-time version.

        Args:
            env: The environment ``E``; its action space must be Box or Discrete.
            initial_action: ``c``, the action applied during the first step. Default: the
                centre of a bounded Box action space, ``start`` of a Discrete one. A given
                value is cast to the action dtype and must lie in the action space.
            observation: ``"flat"`` (float32 vector ``s ⊕ a``) or ``"dict"``.

        Raises:
            ValueError: for an unknown ``observation`` form, an unsupported space, a
                ``Dict`` state with a key ``"action"`` in the dict form, an unbounded Box
                action space without ``initial_action``, or an ``initial_action`` outside
                the action space.
        """
        # Recorded first, so ActionDelay's own record (with k) is ignored and
        # gym.make(env.spec) calls RealTimeMDP(env, initial_action, observation).
        gym.utils.RecordConstructorArgs.__init__(
            self, initial_action=to_builtin(initial_action), observation=observation
        )
        super().__init__(env, 1, initial_action=initial_action, observation=observation)
