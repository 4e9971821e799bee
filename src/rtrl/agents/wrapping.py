"""Reading an agent's observation layout from a Gymnasium wrapper stack.

The layout belongs to the wrapper that augments the observation (``RealTimeMDP``,
``ActionDelay``); ``env.get_wrapper_attr("observation_layout")`` finds it through any
wrappers outside. Those wrappers may pass observations through (``TimeLimit``,
``RecordEpisodeStatistics``, ...) or change them (``NormalizeObservation``, ...), and an
agent that writes into the observation at the layout's slices (RTAC) must tell them apart.
"""

from __future__ import annotations

from typing import Any, NamedTuple

import gymnasium as gym

from rtrl.wrappers.layout import ObservationLayout


class LayoutSearch(NamedTuple):
    """What :func:`find_layout` found in a wrapper stack."""

    layout: ObservationLayout | None
    owner: str | None
    """Class name of the env or wrapper that holds ``layout``."""
    changing: list[str]
    """Class names of the observation-changing wrappers outside ``owner``, outermost first."""


def find_layout(env: gym.Env[Any, Any]) -> LayoutSearch:
    """The ``observation_layout`` that ``env.get_wrapper_attr`` returns, and what lies outside it.

    Walks the stack from the outside in to the first env with the attribute (Gymnasium 1.x
    wrappers do not forward attributes, so that is the wrapper that set it).
    """
    changing: list[str] = []
    current = env
    while not hasattr(current, "observation_layout"):
        if not isinstance(current, gym.Wrapper):
            return LayoutSearch(None, None, [])
        if changes_observations(current):
            changing.append(type(current).__name__)
        current = current.env
    return LayoutSearch(current.observation_layout, type(current).__name__, changing)


def changes_observations(wrapper: gym.Wrapper[Any, Any, Any, Any]) -> bool:
    """Whether ``wrapper`` may change observations.

    True for a ``gym.ObservationWrapper`` and for any wrapper with an observation space of
    its own (Gymnasium 1.x keeps it in ``_observation_space``; ``None`` means that the inner
    env's space passes through).
    """
    return (
        isinstance(wrapper, gym.ObservationWrapper)
        or vars(wrapper).get("_observation_space") is not None
    )
