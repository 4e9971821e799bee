"""Property tests over random bounded Box/Discrete spaces: observations lie in their space,
and the flat and dict forms carry the same information."""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces
from hypothesis import given, settings
from hypothesis import strategies as st

from rtrl.wrappers import ActionDelay, RealTimeMDP, TurnBasedMDP
from rtrl.wrappers.spaces import flatten

STEPS = 6


@st.composite
def boxes(draw: st.DrawFn, dtypes: tuple[type, ...] = (np.float32, np.float64, np.int64)) -> Any:
    shape = tuple(draw(st.lists(st.integers(1, 3), min_size=1, max_size=2)))
    dtype = draw(st.sampled_from(dtypes))
    n = int(np.prod(shape))
    low = np.array(draw(st.lists(st.integers(-5, 5), min_size=n, max_size=n)), np.float64)
    width = np.array(draw(st.lists(st.integers(0, 4), min_size=n, max_size=n)), np.float64)
    if np.issubdtype(dtype, np.floating):
        low, width = low + 0.25, width + 0.5
    high = (low + width).reshape(shape).astype(dtype)
    return spaces.Box(low.reshape(shape).astype(dtype), high, dtype=dtype)


discretes = st.builds(spaces.Discrete, st.integers(1, 4), start=st.integers(-3, 3))
leaves = st.one_of(boxes(), discretes)
state_spaces = st.one_of(
    leaves,
    st.lists(leaves, min_size=1, max_size=2).map(lambda subs: spaces.Tuple(subs)),
    st.lists(leaves, min_size=1, max_size=2).map(  # keys not in sorted order
        lambda subs: spaces.Dict(list(zip(("zeta", "alpha"), subs, strict=False)))
    ),
)
action_spaces = st.one_of(boxes(), discretes)
wrappers = st.sampled_from(["rtmdp", "delay2", "tbmdp"])


def wrap(env: gym.Env[Any, Any], kind: str, form: str) -> gym.Env[Any, Any]:
    if kind == "rtmdp":
        return RealTimeMDP(env, observation=form)  # type: ignore[arg-type]
    if kind == "delay2":
        return ActionDelay(env, k=2, observation=form)  # type: ignore[arg-type]
    return TurnBasedMDP(env, observation=form)  # type: ignore[arg-type]


def actions(action_space: spaces.Space[Any], seed: int, kind: str) -> list[Any]:
    """Random actions; for the real-time wrappers Box ones partly outside the space (clipped)."""
    if isinstance(action_space, spaces.Discrete) or kind == "tbmdp":
        action_space.seed(seed)
        return [action_space.sample() for _ in range(STEPS)]
    low, high = action_space.low.astype(np.float64), action_space.high.astype(np.float64)
    wider = spaces.Box(low - 3, high + 3, dtype=np.float64, seed=seed)
    return [wider.sample().astype(action_space.dtype) for _ in range(STEPS)]


def state_part(state: spaces.Space[Any], obs: dict[str, Any], key: str) -> Any:
    """``s`` out of a dict-form observation: a Dict state's keys are merged, next to ``key``."""
    if isinstance(state, spaces.Dict):
        assert list(obs) == [*state.keys(), key]  # one level, the state's order, ``key`` last
        return {name: obs[name] for name in state}
    assert list(obs) == ["observation", key]
    return obs["observation"]


def rollout(env: gym.Env[Any, Any], seed: int, chosen: list[Any]) -> list[Any]:
    observations = [env.reset(seed=seed)[0]]
    observations += [env.step(action)[0] for action in chosen]
    return observations


@settings(deadline=None, max_examples=100)
@given(state_spaces, action_spaces, wrappers, st.sampled_from(["flat", "dict"]), st.integers(0, 99))
def test_every_observation_lies_in_the_observation_space(
    make_sample_env: Any, state: Any, action: Any, kind: str, form: str, seed: int
) -> None:
    env = wrap(make_sample_env(state, action), kind, form)
    for obs in rollout(env, seed, actions(action, seed, kind)):
        assert env.observation_space.contains(obs), (obs, env.observation_space)
        if form == "flat":
            assert obs.dtype == np.float32
            assert obs.shape == env.observation_space.shape


@settings(deadline=None, max_examples=100)
@given(state_spaces, action_spaces, wrappers, st.integers(0, 99))
def test_flat_and_dict_forms_carry_the_same_information(
    make_sample_env: Any, state: Any, action: Any, kind: str, seed: int
) -> None:
    flat_env = wrap(make_sample_env(state, action), kind, "flat")
    dict_env = wrap(make_sample_env(state, action), kind, "dict")
    chosen = actions(action, seed, kind)
    flat_obs, dict_obs = rollout(flat_env, seed, chosen), rollout(dict_env, seed, chosen)
    if kind == "tbmdp":  # flat s ⊕ b: b is one entry; dict "turn" is a Discrete(2)
        for flat, nested in zip(flat_obs, dict_obs, strict=True):
            np.testing.assert_array_equal(
                flat[:-1], flatten(state, state_part(state, nested, "turn"))
            )
            assert flat[-1] == nested["turn"]
        return
    for flat, nested in zip(flat_obs, dict_obs, strict=True):  # the same vector, exactly
        np.testing.assert_array_equal(flatten(dict_env.observation_space, nested), flat)
    layout = flat_env.get_wrapper_attr("observation_layout")
    assert dict_env.get_wrapper_attr("observation_layout") == layout.__class__(
        "dict", layout.state, layout.action, layout.action_dim, layout.num_actions, layout.size
    )
    for flat, nested in zip(flat_obs, dict_obs, strict=True):
        s = state_part(state, nested, "action")
        np.testing.assert_array_equal(flat[layout.state], flatten(state, s))
        pending = np.reshape(nested["action"], (layout.num_actions, -1))
        for i in range(layout.num_actions):  # decode each pending action back from flat
            part = flat[layout.next_action(i)]
            if isinstance(action, spaces.Discrete):
                assert np.argmax(part) + action.start == pending[i][0]
            else:
                np.testing.assert_array_equal(part, pending[i].astype(np.float32))
