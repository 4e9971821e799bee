"""make_env builds the documented wrapper stack; derive_seed is the documented rule."""

from __future__ import annotations

import dataclasses
import sys
import zlib
from collections.abc import Iterator
from typing import Any

import gymnasium as gym
import numpy as np
import pytest
from gymnasium import spaces

from rtrl.envs import EnvConfig, EnvError, check_env_id, derive_seed, env_action_space, make_env
from rtrl.wrappers import RealTimeMDP

ECHO64 = "rtrl-test/Echo64-v0"
UNBOUNDED = "rtrl-test/UnboundedAction-v0"


class Echo64(gym.Env[np.ndarray, np.ndarray]):
    """float64 observations echoing the applied action; asymmetric action bounds."""

    observation_space = spaces.Box(-10.0, 10.0, (2,), np.float64)

    def __init__(self, high: float = 0.0) -> None:
        self.action_space = spaces.Box(
            np.array([0.0, -4.0], np.float32), np.array([4.0, high], np.float32)
        )

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None) -> Any:
        super().reset(seed=seed)
        return np.full(2, 0.1, np.float64), {}

    def step(self, action: np.ndarray) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        applied = np.array(action, np.float64)
        return applied, 0.0, False, False, {"applied": applied}


@pytest.fixture(scope="module", autouse=True)
def registered() -> Iterator[None]:
    gym.register(ECHO64, entry_point=Echo64, max_episode_steps=3)
    gym.register(UNBOUNDED, entry_point=lambda: Echo64(high=np.inf))
    yield
    del gym.registry[ECHO64], gym.registry[UNBOUNDED]


def test_real_time_stack_on_pendulum() -> None:
    env = make_env(EnvConfig(id="Pendulum-v1"))
    assert isinstance(env, RealTimeMDP)
    assert isinstance(env.action_space, spaces.Box)
    np.testing.assert_array_equal(env.action_space.low, [-1.0])
    np.testing.assert_array_equal(env.action_space.high, [1.0])
    assert env.observation_space.dtype == np.float32
    obs, _ = env.reset(seed=0)
    assert obs.dtype == np.float32
    assert obs.shape == (4,)  # cos, sin, angular velocity, pending action
    assert obs[-1] == 0.0  # the initial action is the centre of [-1, 1]
    assert env.spec is not None
    assert env.spec.max_episode_steps == 200


def test_rescaled_action_reaches_the_env_bounds() -> None:
    env = make_env(EnvConfig(id="Pendulum-v1", real_time=False))
    env.reset(seed=0)
    # Pendulum's torque bound is 2: an action of 1 must be applied as torque 2.
    env.step(np.array([1.0], dtype=np.float32))
    assert env.unwrapped.last_u == pytest.approx(2.0)  # type: ignore[attr-defined]


def test_stack_order_cast_then_rescale_then_rtmdp_outermost() -> None:
    env = make_env(EnvConfig(id=ECHO64))
    assert isinstance(env, RealTimeMDP)
    assert env.observation_space.dtype == np.float32  # float64 E is cast
    assert env.env.observation_space.dtype == np.float32  # ... inside RTMDP
    obs, _ = env.reset(seed=0)
    np.testing.assert_array_equal(obs, np.array([0.1, 0.1, 0.0, 0.0], np.float32))
    assert obs.dtype == np.float32
    # RTMDP stores the rescaled action; c = 0 is applied as the centre of E's bounds
    obs, *_, truncated, info = env.step(np.array([1.0, -1.0], np.float32))
    np.testing.assert_array_equal(info["applied"], [2.0, -2.0])
    np.testing.assert_array_equal(obs, [2.0, -2.0, 1.0, -1.0])
    assert obs.dtype == np.float32
    assert not truncated
    *_, truncated, info = env.step(np.array([-0.5, 0.5], np.float32))
    np.testing.assert_array_equal(info["applied"], [4.0, -4.0])  # [1, -1] rescaled
    assert not truncated
    assert env.step(np.zeros(2, np.float32))[3]  # the registered limit of 3 steps
    turn_based = make_env(EnvConfig(id=ECHO64, real_time=False))
    assert turn_based.reset(seed=0)[0].dtype == np.float32
    *_, info = turn_based.step(np.array([1.0, -1.0], np.float32))  # rescaled, applied at once
    np.testing.assert_array_equal(info["applied"], [4.0, -4.0])


def test_unbounded_action_space_is_refused() -> None:
    with pytest.raises(EnvError, match=r"rtrl-test/UnboundedAction-v0.*unbounded"):
        make_env(EnvConfig(id=UNBOUNDED))


def test_turn_based_env_is_not_wrapped_in_rtmdp() -> None:
    env = make_env(EnvConfig(id="Pendulum-v1", real_time=False, max_episode_steps=7))
    assert not isinstance(env, RealTimeMDP)
    obs, _ = env.reset(seed=0)
    assert obs.shape == (3,)
    for _ in range(6):
        assert not env.step(env.action_space.sample())[3]
    assert env.step(env.action_space.sample())[3]  # truncated at the 7th step


def test_unknown_id_suggests_close_matches() -> None:
    with pytest.raises(EnvError, match=r"'Pendulm-v1'.*Pendulum-v1"):
        make_env(EnvConfig(id="Pendulm-v1"))


def test_discrete_actions_are_refused() -> None:
    with pytest.raises(EnvError, match=r"CartPole-v1.*Discrete.*Box"):
        make_env(EnvConfig(id="CartPole-v1"))


def test_bad_time_limit() -> None:
    for bad in (0, -3, 2.5, True):
        with pytest.raises(
            EnvError, match=f"max_episode_steps must be a positive integer or None, got {bad!r}"
        ):
            EnvConfig(max_episode_steps=bad)  # type: ignore[arg-type]


def test_derive_seed_is_pinned() -> None:
    # The rule is part of the run format: changing it changes every run's future.
    assert derive_seed(0, "train", 0) == derive_seed(0, "train", 0)
    assert len({derive_seed(s, name, i) for s in (0, 1) for name in "ab" for i in (0, 1)}) == 8
    assert derive_seed(7, "buffer") == int(
        np.random.SeedSequence([7, 828043506]).generate_state(1)[0]
    )
    with pytest.raises(ValueError, match="-1"):
        derive_seed(-1, "train")


def test_derive_seed_uses_every_index_in_order() -> None:
    # the eval stream has two indices (evaluation, episode): each one, and their order, counts
    seeds = {derive_seed(3, "eval", i, j) for i in range(3) for j in range(3)}
    assert len(seeds) == 9
    eval_entropy = [3, zlib.crc32(b"eval"), 2, 1]
    assert derive_seed(3, "eval", 2, 1) == int(
        np.random.SeedSequence(eval_entropy).generate_state(1)[0]
    )


CUSTOM = "tests.envs.custom_env:CustomBox-v0"


def test_module_id_imports_the_module_that_registers_the_env(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    # as if the module had never been imported (pytest's doctest collection may have)
    monkeypatch.delitem(sys.modules, "tests.envs.custom_env", raising=False)
    monkeypatch.delitem(gym.registry, "CustomBox-v0", raising=False)
    check_env_id(CUSTOM)
    assert "CustomBox-v0" in gym.registry
    env = make_env(EnvConfig(id=CUSTOM, real_time=False))
    assert env.spec is not None
    assert env.spec.max_episode_steps == 50
    assert env_action_space(env) == spaces.Box(
        np.array([0.0, -2.0], np.float32), np.array([4.0, 1.0], np.float32)
    )


def test_module_id_errors_are_one_line() -> None:
    with pytest.raises(EnvError, match=r"cannot import module 'no_such_module' .*PYTHONPATH"):
        check_env_id("no_such_module:Env-v0")
    with pytest.raises(EnvError, match=r"'tests.envs.custom_env:CustomBx-v0'.*"
                       r"did you mean tests.envs.custom_env:CustomBox-v0"):  # fmt: skip
        check_env_id("tests.envs.custom_env:CustomBx-v0")


def test_env_kwargs_reach_the_constructor() -> None:
    config = EnvConfig(id=CUSTOM, real_time=False, env_kwargs={"high": [5.0, 3.0]})
    env = make_env(config)
    original = env_action_space(env)
    assert original is not None
    np.testing.assert_array_equal(original.low, [0.0, -2.0])
    np.testing.assert_array_equal(original.high, [5.0, 3.0])
    env.reset(seed=0)
    obs, *_ = env.step(np.array([1.0, 1.0], np.float32))
    np.testing.assert_array_equal(obs, [5.0, 3.0])  # the upper bound that env_kwargs set
    assert config == EnvConfig(id=CUSTOM, real_time=False, env_kwargs={"high": [5.0, 3.0]})
    assert dataclasses.asdict(config)["env_kwargs"] == {"high": [5.0, 3.0]}


def test_bad_env_kwargs_are_one_line_errors() -> None:
    with pytest.raises(EnvError, match=r"'Pendulum-v1' takes no keyword argument 'colour'"):
        make_env(EnvConfig(env_kwargs={"g": 9.81, "colour": "red"}))
    with pytest.raises(EnvError, match=r"must be a JSON object.*got \[1, 2\]"):
        EnvConfig(env_kwargs=[1, 2])  # type: ignore[arg-type]
    with pytest.raises(EnvError, match=r"set max_episode_steps itself"):
        EnvConfig(env_kwargs={"max_episode_steps": 5})
    with pytest.raises(EnvError, match=r"JSON values only"):
        EnvConfig(env_kwargs={"g": object()})


def test_env_action_space_is_the_box_inside_rescale_action() -> None:
    real_time = make_env(EnvConfig(id=CUSTOM))
    original = env_action_space(real_time)
    assert original == spaces.Box(
        np.array([0.0, -2.0], np.float32), np.array([4.0, 1.0], np.float32)
    )
    assert env_action_space(gym.make("Pendulum-v1")) is None  # no RescaleAction
    # a wrapper outside RescaleAction changed the action space: [-1, 1] is not what it maps
    outer = gym.wrappers.RescaleAction(real_time, np.float32(0.0), np.float32(1.0))
    assert env_action_space(outer) == real_time.action_space
    clipped = gym.wrappers.ClipAction(
        gym.wrappers.RescaleAction(gym.make("Pendulum-v1"), np.float32(-1.0), np.float32(1.0))
    )
    assert env_action_space(clipped) is None


IMAGE = spaces.Box(0, 255, (8, 8), np.uint8)
VECTOR = spaces.Box(-1.0, 1.0, (3,), np.float64)


@pytest.mark.parametrize(
    ("state", "form"),
    [
        (VECTOR, "flat"),
        (IMAGE, "dict"),
        (spaces.Box(0, 255, (8, 8, 3), np.uint8), "dict"),
        (spaces.Box(0, 255, (8,), np.uint8), "flat"),  # a uint8 vector is no image
        (spaces.Box(0.0, 1.0, (8, 8), np.float32), "flat"),  # nor a float matrix
        (spaces.Dict({"a": VECTOR, "b": VECTOR}), "flat"),  # a Dict of vectors stays flat
        (spaces.Dict({"image": IMAGE, "speed": VECTOR}), "dict"),
    ],
)
def test_auto_observation_form_is_dict_for_states_with_an_image(
    state: spaces.Space[Any], form: str
) -> None:
    from rtrl.envs.make import observation_form

    assert observation_form(EnvConfig(), state) == form
    assert observation_form(EnvConfig(observation="flat"), state) == "flat"
    assert observation_form(EnvConfig(observation="dict"), state) == "dict"


class DictEnv(gym.Env[Any, np.ndarray]):
    """A Dict observation: a uint8 image, a float64 vector and an int64 counter."""

    observation_space = spaces.Dict(
        {"image": IMAGE, "speed": VECTOR, "count": spaces.Box(0, 9, (1,), np.int64)}
    )
    action_space = spaces.Box(-1.0, 1.0, (2,), np.float32)

    def reset(self, *, seed: int | None = None, options: Any = None) -> tuple[Any, dict]:
        super().reset(seed=seed)
        return self.observation_space.sample(), {}

    def step(self, action: np.ndarray) -> tuple[Any, float, bool, bool, dict]:
        return self.observation_space.sample(), 0.0, False, False, {}


def test_only_float_parts_are_cast_and_images_keep_their_dtype() -> None:
    from rtrl.envs.make import cast_floats

    env = cast_floats(DictEnv())
    space = env.observation_space
    assert space["image"].dtype == np.uint8
    assert space["speed"].dtype == np.float32
    assert space["count"].dtype == np.int64
    obs, _ = env.reset(seed=0)
    assert obs["image"].dtype == np.uint8
    assert obs["speed"].dtype == np.float32
    assert obs["count"].dtype == np.int64
    assert space.contains(obs)
    echo = cast_floats(gym.make(ECHO64))  # a float64 Box: cast as before
    assert echo.observation_space.dtype == np.float32
    assert echo.reset(seed=0)[0].dtype == np.float32


def test_driving_without_box2d_is_a_one_line_error(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setitem(sys.modules, "gymnasium.envs.box2d.car_racing", None)  # ImportError
    with pytest.raises(EnvError, match=r"needs Box2D: pip install 'rtrl\[driving\]'"):
        make_env(EnvConfig("rtrl/Driving-v0"))


class ImageEnv(gym.Env[np.ndarray, np.ndarray]):
    """A bare uint8 image observation, as raw CarRacing-v3 gives."""

    observation_space = IMAGE
    action_space = spaces.Box(-1.0, 1.0, (2,), np.float32)

    def reset(self, *, seed: int | None = None, options: Any = None) -> tuple[Any, dict]:
        super().reset(seed=seed)
        return np.full((8, 8), 7, np.uint8), {}

    def step(self, action: np.ndarray) -> tuple[Any, float, bool, bool, dict]:
        return np.full((8, 8), 200, np.uint8), 0.0, False, False, {}


def test_make_env_keeps_a_bare_image_uint8() -> None:
    gym.register("rtrl-test/BareImage-v0", entry_point=ImageEnv)
    try:
        real_time = make_env(EnvConfig("rtrl-test/BareImage-v0"))
        assert list(real_time.observation_space) == ["observation", "action"]
        assert real_time.observation_space["observation"] == IMAGE
        obs, _ = real_time.reset(seed=0)
        assert obs["observation"].dtype == np.uint8
        turn_based = make_env(EnvConfig("rtrl-test/BareImage-v0", real_time=False))
        assert turn_based.observation_space == IMAGE
        turn_based.reset(seed=0)
        obs, *_ = turn_based.step(np.zeros(2, np.float32))
        assert obs.dtype == np.uint8
        assert int(obs[0, 0]) == 200
    finally:
        del gym.registry["rtrl-test/BareImage-v0"]
