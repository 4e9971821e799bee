"""The space helpers in ``rtrl.wrappers.spaces``: flat encodings and action validation."""

from __future__ import annotations

import numpy as np
import pytest
from gymnasium import spaces

from rtrl.wrappers.spaces import (
    check_state_space,
    chosen_action,
    default_initial_action,
    flat_box,
    flatten,
    is_numeric,
    stacked_space,
    to_builtin,
    validate_initial_action,
)


def test_flat_encoding_is_float32_with_one_hot_discrete_parts() -> None:
    space = spaces.Tuple(
        [spaces.Discrete(3, start=-1), spaces.Box(0, 255, (2, 2), np.uint8), spaces.MultiBinary(2)]
    )
    value = (np.int64(1), np.array([[0, 255], [7, 9]], np.uint8), np.array([1, 0], np.int8))
    np.testing.assert_array_equal(flatten(space, value), [0, 0, 1, 0, 255, 7, 9, 1, 0])
    assert flatten(space, value).dtype == np.float32
    box = flat_box(space)
    assert box.dtype == np.float32
    assert box.shape == (9,)
    np.testing.assert_array_equal(box.high, [1, 1, 1, 255, 255, 255, 255, 1, 1])
    assert box.contains(flatten(space, value))


def test_numeric_spaces_and_form_checks() -> None:
    assert is_numeric(spaces.Dict({"a": spaces.MultiDiscrete([2, 3]), "b": spaces.Discrete(2)}))
    assert not is_numeric(spaces.Tuple([spaces.Discrete(2), spaces.Text(3)]))
    with pytest.raises(ValueError, match=r"Sequence.*cannot be flattened"):
        check_state_space(spaces.Sequence(spaces.Discrete(2)), "dict")
    check_state_space(spaces.Text(3), "dict")


def test_stacked_space() -> None:
    box = spaces.Box(-1.0, 1.0, (2,), np.float32)
    assert stacked_space(box, 1) is box
    assert stacked_space(box, 3) == spaces.Box(-1.0, 1.0, (3, 2), np.float32)
    assert stacked_space(spaces.Discrete(2, start=1), 2) == spaces.MultiDiscrete(
        [2, 2], start=[1, 1]
    )


def test_initial_actions() -> None:
    integer_box = spaces.Box(np.array([0, -4]), np.array([3, 4]), dtype=np.int64)
    np.testing.assert_array_equal(default_initial_action(integer_box), [1, 0])
    assert default_initial_action(spaces.Discrete(4, start=-2)) == -2
    box = spaces.Box(-2.0, 2.0, (1,), np.float32)
    action = validate_initial_action(box, 1.5)  # a scalar for a one-element Box is fine
    assert action.dtype == np.float32
    assert action.shape == (1,)
    with pytest.raises(ValueError, match=r"initial_action \[1, 2\] has shape \(2,\)"):
        validate_initial_action(box, [1, 2])
    with pytest.raises(ValueError, match="initial_action 'left' is not an element"):
        validate_initial_action(spaces.Discrete(2), "left")


def test_chosen_actions_are_fresh_valid_copies() -> None:
    box = spaces.Box(-1.0, 1.0, (2,), np.float32)
    value = np.array([0.5, 3.0], np.float32)
    action = chosen_action(box, value)
    np.testing.assert_array_equal(action, [0.5, 1.0])
    assert action is not value
    assert action.dtype == np.float32
    value = np.array([0.5, -0.5], np.float32)
    assert not np.shares_memory(chosen_action(box, value), value)
    discrete = spaces.Discrete(3)
    assert chosen_action(discrete, np.array(2)) == 2
    assert chosen_action(discrete, 2.0) == 2
    with pytest.raises(ValueError, match=r"action 1\.5 is not an element"):
        chosen_action(discrete, 1.5)
    with pytest.raises(ValueError, match=r"action -1 is outside"):
        chosen_action(discrete, -1)


def test_to_builtin() -> None:
    assert to_builtin(np.array([0.5, 1.0], np.float32)) == [0.5, 1.0]
    assert type(to_builtin(np.int64(3))) is int
    assert to_builtin(None) is None
