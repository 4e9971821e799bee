"""Space helpers shared by the wrappers: flat float32 encodings and action validation.

The *flat* encoding of a value is :func:`gymnasium.spaces.flatten` cast to ``float32``:
``Box`` parts are raveled, ``Discrete`` and ``MultiDiscrete`` parts one-hot encoded (offset by
their ``start``), ``MultiBinary`` parts raveled, ``Tuple``/``Dict`` parts concatenated in the
space's order. Wrappers build their flat observation by concatenating such encodings, so
``flatten(wrapper.observation_space, obs)`` of the dict form equals the flat form.

The *dict* form of a wrapper is a one-level ``Dict`` (:func:`dict_form_space`): a ``Dict``
state's own keys followed by the wrapper's key (``"action"``, ``"turn"``), any other state
under ``"observation"``; a state key that clashes with the wrapper's is refused.

Actions: the wrappers support ``Box`` and ``Discrete`` action spaces. Chosen actions are cast
to the action dtype and validated here; ``Box`` actions are clipped into the space.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any, Literal, NamedTuple

import numpy as np
from gymnasium import spaces
from gymnasium.vector.utils import batch_space

Form = Literal["flat", "dict"]
ActionSpace = spaces.Box | spaces.Discrete

_NUMERIC_LEAVES = (spaces.Box, spaces.Discrete, spaces.MultiBinary, spaces.MultiDiscrete)


def check_form(form: object) -> Form:
    """Return ``form`` if it is ``"flat"`` or ``"dict"``; raise ``ValueError`` otherwise."""
    if form == "flat" or form == "dict":
        return form
    raise ValueError(f"observation must be 'flat' or 'dict', got {form!r}")


def is_numeric(space: spaces.Space[Any]) -> bool:
    """Whether ``space`` is built only from Box, Discrete, MultiBinary, MultiDiscrete."""
    if isinstance(space, _NUMERIC_LEAVES):
        return True
    if isinstance(space, spaces.Dict):
        return all(is_numeric(sub) for sub in space.spaces.values())
    if isinstance(space, spaces.Tuple):
        return all(is_numeric(sub) for sub in space.spaces)
    return False


def check_state_space(space: spaces.Space[Any], form: Form) -> None:
    """Raise ``ValueError`` if ``space`` cannot be the state part of an observation ``form``.

    The flat form needs a numeric space (Box, Discrete, MultiBinary, MultiDiscrete, and
    Tuple/Dict of them). The dict form keeps the space as it is but, for the observation
    layout, needs one that Gymnasium can flatten (not Graph, not Sequence).
    """
    if form == "flat" and not is_numeric(space):
        raise ValueError(
            f"observation='flat' supports Box, Discrete, MultiBinary, MultiDiscrete and "
            f"Tuple/Dict of them, got observation space {space!r}"
            + ("; use observation='dict'" if space.is_np_flattenable else "")
        )
    if not space.is_np_flattenable:
        raise ValueError(
            f"observation space {space!r} cannot be flattened, so no observation layout "
            "exists for it; wrap it into a flattenable space first"
        )


def check_dict_key(space: spaces.Space[Any], key: str, wrapper: str) -> None:
    """Raise ``ValueError`` if ``space`` is a ``Dict`` that already has the key ``key``.

    The dict form merges a Dict state's keys with the one key ``key`` that ``wrapper`` adds
    (see :func:`dict_form_space`), so the two must not clash.
    """
    if isinstance(space, spaces.Dict) and key in space.spaces:
        raise ValueError(
            f"observation space {space!r} has a key {key!r}, which the dict form of {wrapper} "
            "adds next to the state's keys; rename that key (e.g. with a Gymnasium observation "
            "wrapper such as gymnasium.wrappers.TransformObservation) or use observation='flat'"
        )


def dict_form_space(
    state_space: spaces.Space[Any], key: str, extra: spaces.Space[Any]
) -> spaces.Dict:
    """The one-level ``Dict`` of a dict-form observation: the state's parts, then ``key``.

    A ``Dict`` state contributes its own keys, in its own order; any other state is one part,
    ``"observation"``. Built from pairs, since Gymnasium sorts the keys of a plain ``dict``;
    with the state first, ``flatten`` of the result is ``flatten(state) ⊕ flatten(extra)``.
    """
    if isinstance(state_space, spaces.Dict):
        parts = list(state_space.spaces.items())
    else:
        parts = [("observation", state_space)]
    return spaces.Dict([*parts, (key, extra)])


def dict_form(state_space: spaces.Space[Any], state: Any, key: str, extra: Any) -> dict[str, Any]:
    """A new element of ``dict_form_space(state_space, key, …)``: ``state``'s parts and ``extra``.

    The dict is new (the env's own dict is never changed); its values are those of ``state``.
    """
    if isinstance(state_space, spaces.Dict):
        observation = {name: state[name] for name in state_space.spaces}
    else:
        observation = {"observation": state}
    observation[key] = extra
    return observation


def flat_box(space: spaces.Space[Any]) -> spaces.Box:
    """The float32 ``Box`` of the flat encodings of ``space``'s elements, shape ``(flatdim,)``."""
    box = spaces.flatten_space(space)
    assert isinstance(box, spaces.Box)  # guaranteed for numeric / np-flattenable spaces
    return spaces.Box(box.low.astype(np.float32), box.high.astype(np.float32), dtype=np.float32)


def concat_boxes(boxes: Sequence[spaces.Box]) -> spaces.Box:
    """One float32 ``Box`` whose bounds concatenate those of 1-d ``boxes``."""
    low = np.concatenate([box.low for box in boxes]).astype(np.float32)
    high = np.concatenate([box.high for box in boxes]).astype(np.float32)
    return spaces.Box(low, high, dtype=np.float32)


def flatten(space: spaces.Space[Any], value: Any) -> np.ndarray:
    """The flat float32 encoding of ``value`` (an element of ``space``), shape ``(flatdim,)``."""
    if type(space) is spaces.Box:  # the common case, without Gymnasium's dispatch
        return np.array(value, dtype=np.float32).reshape(-1)
    return np.asarray(spaces.flatten(space, value), dtype=np.float32)


def flat_dim(space: spaces.Space[Any]) -> int:
    """Width of the flat encoding of ``space``'s elements."""
    return int(spaces.flatdim(space))


def check_action_space(space: spaces.Space[Any]) -> ActionSpace:
    """Return ``space`` if it is a Box or Discrete action space; raise ``ValueError`` otherwise."""
    if isinstance(space, spaces.Box | spaces.Discrete):
        return space
    raise ValueError(f"only Box and Discrete action spaces are supported, got {space!r}")


def stacked_space(space: ActionSpace, k: int) -> spaces.Space[Any]:
    """Space of ``k`` pending actions: ``space`` itself for ``k = 1``, else stacked on axis 0.

    ``Box(shape)`` stacks to ``Box((k, *shape))`` and ``Discrete(n, start)`` to
    ``MultiDiscrete([n] * k, start=[start] * k)``; the oldest action comes first.
    """
    return space if k == 1 else batch_space(space, k)


def stack_actions(space: ActionSpace, actions: Sequence[Any]) -> Any:
    """A fresh element of ``stacked_space(space, len(actions))`` holding ``actions``."""
    if len(actions) == 1:
        if isinstance(space, spaces.Discrete):
            return space.dtype.type(actions[0])
        return np.array(actions[0], dtype=space.dtype, copy=True)
    return np.stack([np.asarray(action, dtype=space.dtype) for action in actions])


def default_initial_action(space: ActionSpace) -> Any:
    """``c`` by default: the centre of a bounded Box, ``start`` of a Discrete space."""
    if isinstance(space, spaces.Discrete):
        return space.dtype.type(space.start)
    if not space.is_bounded("both"):
        raise ValueError(
            f"action space {space!r} is unbounded, so it has no centre to use as the initial "
            "action; pass an explicit initial_action"
        )
    centre = (space.low.astype(np.float64) + space.high.astype(np.float64)) / 2
    return centre.astype(space.dtype)


def validate_initial_action(space: ActionSpace, value: Any) -> Any:
    """``value`` cast to the action dtype; ``ValueError`` quoting it unless it lies in ``space``."""
    action = _cast(space, value, "initial_action")
    if not space.contains(action):
        raise ValueError(f"initial_action {value!r} is outside the action space {space!r}")
    return action


def chosen_action(space: ActionSpace, value: Any) -> Any:
    """A fresh, valid copy of an action chosen by the agent; Box actions clipped into ``space``.

    Raises:
        ValueError: for a wrong shape, NaN entries, or a Discrete action outside ``space``.
    """
    action = _cast(space, value, "action")
    if isinstance(space, spaces.Discrete):
        if not space.contains(action):
            raise ValueError(f"action {value!r} is outside the action space {space!r}")
        return action
    # maximum/minimum instead of np.clip: same result (NaN propagates), a third of the cost
    action = np.minimum(np.maximum(action, space.low), space.high).astype(space.dtype, copy=False)
    if np.isnan(action).any():
        raise ValueError(f"action {value!r} contains NaN")
    return action


def _cast(space: ActionSpace, value: Any, name: str) -> Any:
    """``value`` as an action of ``space``'s dtype and shape (a Discrete action as a scalar)."""
    try:
        array = np.asarray(value)
        if isinstance(space, spaces.Discrete):
            if array.size != 1 or array.dtype.kind not in "iuf" or not np.isfinite(array).all():
                raise ValueError
            scalar = array.reshape(())
            action = space.dtype.type(scalar)
            if action != scalar:
                raise ValueError
            return action
        action = np.array(array, dtype=space.dtype, copy=True)
    except (TypeError, ValueError, OverflowError):
        raise ValueError(f"{name} {value!r} is not an element of {space!r}") from None
    if action.shape != space.shape:
        if action.size != 1 or int(np.prod(space.shape)) != 1:
            raise ValueError(
                f"{name} {value!r} has shape {action.shape}, the action space {space!r} "
                f"needs {space.shape}"
            )
        action = action.reshape(space.shape)
    return action


def to_builtin(value: Any) -> Any:
    """``value`` with numpy arrays/scalars turned into lists/Python numbers (for ``env.spec``)."""
    if isinstance(value, np.ndarray | np.generic):
        return value.tolist()
    return value


class Augmentation(NamedTuple):
    """What a wrapper that adds actions to the observation checked in its constructor."""

    form: Form
    action_space: ActionSpace
    initial_action: Any
    """``c`` (``None`` when no action is shown: ``ActionDelay(k=0)``)."""


def check_augmentation(
    env: Any, observation: object, initial_action: Any, wrapper: str, k: int = 1
) -> Augmentation:
    """The checks of a wrapper that shows ``k`` actions next to the state, in their order.

    Raises:
        ValueError: an unknown form, an unsupported space, a ``Dict`` state with a key
            ``"action"`` in the dict form (``k ≥ 1``), an unbounded Box action space
            without ``initial_action``, or an ``initial_action`` outside the action space.
    """
    form = check_form(observation)
    action_space = check_action_space(env.action_space)
    check_state_space(env.observation_space, form)
    if form == "dict" and k > 0:
        check_dict_key(env.observation_space, "action", wrapper)
    if initial_action is not None:
        c = validate_initial_action(action_space, initial_action)
    else:  # k = 0 never uses c, so an unbounded Box needs none there
        c = default_initial_action(action_space) if k > 0 else None
    return Augmentation(form, action_space, c)


def augmented_space(
    form: Form, state_space: spaces.Space[Any], action_space: ActionSpace, k: int
) -> spaces.Space[Any]:
    """The space of ``s ⊕ a_1 ⊕ … ⊕ a_k`` (flat) or ``{**s, "action": pending}`` (dict)."""
    if form == "dict":
        return dict_form_space(state_space, "action", stacked_space(action_space, k))
    return concat_boxes([flat_box(state_space)] + [flat_box(action_space)] * k)


def augment(
    form: Form,
    state_space: spaces.Space[Any],
    state: Any,
    action_space: ActionSpace,
    actions: Sequence[Any],
) -> Any:
    """An element of :func:`augmented_space`: ``state`` with ``actions`` (oldest first),
    never aliasing the actions passed."""
    if form == "dict":
        return dict_form(state_space, state, "action", stack_actions(action_space, actions))
    parts = [flatten(state_space, state)]
    parts += [flatten(action_space, action) for action in actions]
    return np.concatenate(parts)
