"""``rtrl/Driving-v0``: CarRacing as the paper's driving task (rtrl.envs.driving)."""

from __future__ import annotations

from collections.abc import Iterator

import gymnasium as gym
import numpy as np
import pytest

pytest.importorskip("Box2D")

from rtrl.envs import EnvConfig, EnvError, make_env
from rtrl.envs.driving import (
    DRIVING_ID,
    ROAD_ROWS,
    ZOOM_FRAMES,
    Driving,
    grayscale,
    resize,
)


@pytest.fixture
def env() -> Iterator[Driving]:
    made = gym.make(DRIVING_ID, off_road_steps=6)
    wrapper = made
    while not isinstance(wrapper, Driving):  # inside gym.make's TimeLimit and checkers
        wrapper = wrapper.env  # type: ignore[assignment]
    yield wrapper
    made.close()


def test_spaces_and_dtypes(env: Driving) -> None:
    space = env.observation_space
    assert isinstance(space, gym.spaces.Dict)
    assert list(space) == ["image", "velocity"]
    assert space["image"] == gym.spaces.Box(0, 255, (84, 96), np.uint8)  # 12 rows cropped
    assert space["velocity"].shape == (1,)
    assert space["velocity"].dtype == np.float32
    assert env.action_space == gym.spaces.Box(-1.0, 1.0, (2,), np.float32)
    obs, _ = env.reset(seed=0)
    assert obs["image"].dtype == np.uint8
    assert obs["image"].shape == (ROAD_ROWS, 96)
    assert obs["velocity"].dtype == np.float32
    assert space.contains(obs)


def test_image_is_the_cropped_grayscale_frame(env: Driving) -> None:
    env.reset(seed=0)
    frame, *_ = env.env.step(np.zeros(3))  # CarRacing's own RGB frame
    obs = env.observation(frame)
    r, g, b = (frame[:ROAD_ROWS, :, i].astype(np.int64) for i in range(3))
    expected = ((299 * r + 587 * g + 114 * b + 500) // 1000).astype(np.uint8)  # half up
    np.testing.assert_array_equal(obs["image"], expected)
    # the dashboard strip (speed, ABS, steering bars) lies below the crop: it is black
    assert frame[ROAD_ROWS:, :, :].mean() < frame[:ROAD_ROWS].mean()


def test_grayscale_and_resize_helpers() -> None:
    frame = np.zeros((2, 2, 3), np.uint8)
    frame[0, 0] = (255, 0, 0)
    frame[0, 1] = (0, 255, 0)
    frame[1, 0] = (0, 0, 255)
    frame[1, 1] = (255, 255, 255)
    np.testing.assert_array_equal(grayscale(frame), [[76, 150], [29, 255]])
    image = np.arange(16, dtype=np.uint8).reshape(4, 4) * 10
    np.testing.assert_array_equal(resize(image, (4, 4)), image)
    # 2x downsampling with aligned centres averages each 2x2 block
    expected = image.reshape(2, 2, 2, 2).astype(float).mean(axis=(1, 3))
    np.testing.assert_array_equal(resize(image, (2, 2)), np.rint(expected).astype(np.uint8))
    assert resize(image, (3, 5)).shape == (3, 5)


def test_size_kwarg_resizes_the_image() -> None:
    made = gym.make(DRIVING_ID, size=(64, 72))
    obs, _ = made.reset(seed=0)
    assert obs["image"].shape == (64, 72)
    assert made.observation_space["image"].shape == (64, 72)
    made.close()
    with pytest.raises(ValueError, match="size must be two positive ints"):
        gym.make(DRIVING_ID, size=(64,))


def test_controls_map_gas_brake_onto_carracing(env: Driving) -> None:
    np.testing.assert_array_equal(env.controls(np.array([0.5, 0.8])), [0.5, 0.8, 0.0])
    np.testing.assert_array_equal(env.controls(np.array([-1.0, -0.3])), [-1.0, 0.0, 0.3])
    np.testing.assert_array_equal(env.controls(np.array([2.0, -5.0])), [1.0, 0.0, 1.0])


def test_velocity_is_the_forward_speed_of_the_car_body(env: Driving) -> None:
    env.reset(seed=0)
    for _ in range(30):
        obs, *_ = env.step(np.array([0.0, 1.0], np.float32))
    hull = env.unwrapped.car.hull  # type: ignore[attr-defined]
    speed = float(np.hypot(*hull.linearVelocity))
    assert obs["velocity"][0] > 1.0
    assert obs["velocity"][0] == pytest.approx(speed, rel=0.05)  # driving straight ahead
    for _ in range(40):
        obs, *_ = env.step(np.array([0.0, -1.0], np.float32))  # full brake
    assert abs(obs["velocity"][0]) < speed


def test_leaving_the_road_terminates_after_k_steps_off_it(env: Driving) -> None:
    """A scripted drive off the road: full gas, hard left. The episode ends at the k-th
    consecutive step with no wheel on a road tile, not before."""
    env.reset(seed=1)
    off_streak, steps = 0, 0
    while True:
        _, _, terminated, truncated, info = env.step(np.array([-1.0, 1.0], np.float32))
        steps += 1
        off_streak = 0 if env.on_road() else off_streak + 1
        if terminated or truncated:
            break
        assert off_streak < 6
        assert steps < 500
    assert off_streak == 6
    assert info.get("off_road") is True
    assert terminated


def test_off_road_rule_can_be_turned_off() -> None:
    made = gym.make(DRIVING_ID, off_road_steps=None, max_episode_steps=150)
    made.reset(seed=1)
    steps = 0
    for steps in range(1, 151):  # noqa: B007 (counted)
        _, _, terminated, truncated, info = made.step(np.array([-1.0, 1.0], np.float32))
        assert "off_road" not in info
        if terminated or truncated:
            break
    assert steps > 100  # the same drive ran on far past leaving the road
    made.close()
    with pytest.raises(ValueError, match="off_road_steps"):
        gym.make(DRIVING_ID, off_road_steps=0)


def test_skip_zoom_starts_at_the_final_zoom() -> None:
    plain = gym.make(DRIVING_ID)
    skipped = gym.make(DRIVING_ID, skip_zoom=True)
    plain.reset(seed=0)
    skipped.reset(seed=0)
    assert plain.unwrapped.t == pytest.approx(1 / 50)  # type: ignore[attr-defined]
    assert skipped.unwrapped.t == pytest.approx((ZOOM_FRAMES + 1) / 50)  # type: ignore[attr-defined]
    plain.close()
    skipped.close()


def test_make_env_keeps_images_uint8_in_both_settings() -> None:
    kwargs = {"size": [64, 64]}
    real_time = make_env(EnvConfig(DRIVING_ID, env_kwargs=kwargs))
    assert list(real_time.observation_space) == ["image", "velocity", "action"]
    assert real_time.observation_space["image"].dtype == np.uint8
    obs, _ = real_time.reset(seed=0)
    assert obs["image"].dtype == np.uint8
    np.testing.assert_array_equal(obs["action"], [0.0, 0.0])
    layout = real_time.get_wrapper_attr("observation_layout")
    assert layout.form == "dict"
    turn_based = make_env(
        EnvConfig(DRIVING_ID, real_time=False, previous_action=True, env_kwargs=kwargs)
    )
    assert list(turn_based.observation_space) == ["image", "velocity", "action"]
    obs, _ = turn_based.reset(seed=0)
    obs, *_ = turn_based.step(np.array([0.5, -0.25], np.float32))
    np.testing.assert_array_equal(obs["action"], [0.5, -0.25])  # applied now, shown next
    plain = make_env(EnvConfig(DRIVING_ID, real_time=False, env_kwargs=kwargs))
    assert list(plain.observation_space) == ["image", "velocity"]
    for env in (real_time, turn_based, plain):
        env.close()
    flat = make_env(EnvConfig(DRIVING_ID, observation="flat", env_kwargs=kwargs))
    assert flat.observation_space == gym.spaces.Box(
        flat.observation_space.low, flat.observation_space.high, (64 * 64 + 1 + 2,), np.float32
    )
    flat.close()
    with pytest.raises(EnvError, match="observation must be"):
        EnvConfig(DRIVING_ID, observation="image")  # type: ignore[arg-type]
