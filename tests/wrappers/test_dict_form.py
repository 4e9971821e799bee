"""The dict form of a Dict state is one level deep: the state's keys merged, the wrapper's last."""

from __future__ import annotations

import warnings
from typing import Any

import gymnasium as gym
import numpy as np
import pytest
from gymnasium import spaces
from gymnasium.utils.env_checker import check_env

from rtrl.wrappers import ActionDelay, ObservationLayout, RealTimeMDP, TurnBasedMDP

C = np.array([0.5], np.float32)
BOX = spaces.Box(-1.0, 1.0, (1,), np.float32)
STATE_DIM = 1 + 4 * 5  # velocity, then the image


class ImageVelocityEnv(gym.Env[dict[str, np.ndarray], Any]):
    """A Dict state whose keys are not in sorted order (``velocity`` before ``image``).

    ``velocity`` echoes the last applied action (0 at reset); ``image`` is ``arange(20)``
    plus the step count, as uint8. ``info["applied"]`` is the applied action. The env keeps
    the dict it returned last in ``last``, so a test can see whether a wrapper changed it.
    """

    def __init__(self, action_space: spaces.Box | spaces.Discrete = BOX) -> None:
        self.action_space = action_space
        self.observation_space = spaces.Dict(
            [
                ("velocity", spaces.Box(-5.0, 5.0, (1,), np.float32)),
                ("image", spaces.Box(0, 255, (4, 5), np.uint8)),
            ]
        )
        self.steps, self.last = 0, {}

    def _observe(self, velocity: Any) -> dict[str, np.ndarray]:
        image = (np.arange(20).reshape(4, 5) + self.steps).astype(np.uint8)
        self.last = {"velocity": np.array(velocity, np.float32).reshape(1), "image": image}
        return self.last

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[dict[str, np.ndarray], dict[str, Any]]:
        super().reset(seed=seed)
        self.steps = 0
        return self._observe(0.0), {}

    def step(self, action: Any) -> tuple[dict[str, np.ndarray], float, bool, bool, dict[str, Any]]:
        assert self.action_space.contains(action), f"applied an invalid action {action!r}"
        self.steps += 1
        return self._observe(action), 0.0, False, False, {"applied": action}


def image(steps: int) -> np.ndarray:
    return (np.arange(20).reshape(4, 5) + steps).astype(np.uint8)


def test_space_is_the_state_keys_in_their_order_then_action() -> None:
    env = RealTimeMDP(ImageVelocityEnv(), observation="dict")
    assert list(env.observation_space) == ["velocity", "image", "action"]  # not sorted
    assert env.observation_space["image"] == spaces.Box(0, 255, (4, 5), np.uint8)
    assert env.observation_space["action"] == BOX
    assert not any(isinstance(sub, spaces.Dict) for sub in env.observation_space.values())


def test_reset_and_step_give_exact_merged_values() -> None:
    env = RealTimeMDP(ImageVelocityEnv(), initial_action=C, observation="dict")
    obs, _ = env.reset(seed=0)
    assert list(obs) == ["velocity", "image", "action"]
    assert obs["image"].dtype == np.uint8  # native dtypes, not cast to float32
    np.testing.assert_array_equal(obs["image"], image(0))
    np.testing.assert_array_equal(obs["velocity"], [0.0])
    np.testing.assert_array_equal(obs["action"], C)  # (s_0, c)
    chosen = np.array([-0.25], np.float32)
    obs, *_, info = env.step(chosen)
    np.testing.assert_array_equal(info["applied"], C)  # c is applied, not â
    np.testing.assert_array_equal(obs["velocity"], C)
    np.testing.assert_array_equal(obs["image"], image(1))
    np.testing.assert_array_equal(obs["action"], chosen)  # â, applied at the next step
    assert env.observation_space.contains(obs)
    *_, info = env.step(np.zeros(1, np.float32))
    np.testing.assert_array_equal(info["applied"], chosen)


def test_observation_is_a_new_dict_and_never_aliases_the_pending_action() -> None:
    env = RealTimeMDP(ImageVelocityEnv(), observation="dict")
    obs, _ = env.reset(seed=0)
    inner = env.unwrapped.last  # type: ignore[attr-defined]
    assert obs is not inner
    assert list(inner) == ["velocity", "image"]  # the env's own dict is left as it was
    chosen = np.array([0.75], np.float32)
    obs, *_ = env.step(chosen)
    obs["action"][:] = -1.0  # scribbling on the observation ...
    chosen[:] = 0.0  # ... or on the caller's buffer changes nothing pending
    next_obs, *_, info = env.step(np.zeros(1, np.float32))
    np.testing.assert_array_equal(info["applied"], [0.75])
    assert next_obs["action"] is not obs["action"]


def test_a_state_key_named_action_is_refused() -> None:
    clash = spaces.Dict([("action", BOX), ("image", spaces.Box(0, 255, (2,), np.uint8))])
    env = ImageVelocityEnv()
    env.observation_space = clash
    message = r"key 'action'.*dict form of RealTimeMDP.*rename that key.*observation='flat'"
    with pytest.raises(ValueError, match=message):
        RealTimeMDP(env, observation="dict")
    with pytest.raises(ValueError, match=r"key 'action'.*dict form of ActionDelay"):
        ActionDelay(env, k=2, observation="dict")
    RealTimeMDP(env)  # the flat form has no keys to clash
    assert ActionDelay(env, k=0, observation="dict").observation_space is clash  # identity
    TurnBasedMDP(env, observation="dict")  # TBMDP adds "turn", not "action"
    env.observation_space = spaces.Dict([("turn", BOX)])
    with pytest.raises(ValueError, match=r"key 'turn'.*dict form of TurnBasedMDP.*rename"):
        TurnBasedMDP(env, observation="dict")


def history(action_space: spaces.Space[Any], k: int) -> list[Any]:
    """``k`` copies of ``c``, then two chosen actions; entry ``t`` is applied at step ``t + 1``."""
    if isinstance(action_space, spaces.Discrete):
        return [1] * k + [3, 2]  # c = start = 1
    return [0.0] * k + [0.5, -0.75]  # c = 0, the centre of [-1, 1]


def encoded(action_space: spaces.Space[Any], action: Any) -> list[float]:
    if isinstance(action_space, spaces.Discrete):
        return [float(i == action - 1) for i in range(3)]  # one-hot, offset by start = 1
    return [action]


@pytest.mark.parametrize("k", [1, 2])
@pytest.mark.parametrize("action_space", [BOX, spaces.Discrete(3, start=1)], ids=["box", "disc"])
def test_layout_slices_flatten_of_the_merged_dict(k: int, action_space: Any) -> None:
    env = ActionDelay(ImageVelocityEnv(action_space), k=k, observation="dict")
    flat_env = ActionDelay(ImageVelocityEnv(action_space), k=k)
    action_dim = 3 if isinstance(action_space, spaces.Discrete) else 1
    size = STATE_DIM + k * action_dim
    layout = env.observation_layout
    assert layout == ObservationLayout(
        "dict", slice(0, STATE_DIM), slice(STATE_DIM, size), action_dim, k, size
    )
    queue = history(action_space, k)
    env.reset(seed=0)
    flat_env.reset(seed=0)
    for action in queue[k:]:
        chosen = action if action_dim == 3 else np.array([action], np.float32)
        obs, *_ = env.step(chosen)
        flat_obs, *_ = flat_env.step(chosen)
    flat = spaces.flatten(env.observation_space, obs)
    np.testing.assert_array_equal(flat, flat_obs)  # the dict form flattens to the flat form
    velocity = queue[1]  # applied at step 2
    expected_state = [*encoded(BOX, velocity), *image(2).ravel()]  # velocity first: its order
    np.testing.assert_array_equal(flat[layout.state], np.array(expected_state, np.float32))
    for i, action in enumerate(queue[-k:]):  # pending, oldest first
        np.testing.assert_array_equal(flat[layout.next_action(i)], encoded(action_space, action))


def test_k2_stacks_pending_actions_under_action() -> None:
    env = ActionDelay(ImageVelocityEnv(), k=2, initial_action=C, observation="dict")
    assert env.observation_space["action"] == spaces.Box(-1.0, 1.0, (2, 1), np.float32)
    obs, _ = env.reset(seed=0)
    np.testing.assert_array_equal(obs["action"], [C, C])
    obs, *_ = env.step(np.array([-0.5], np.float32))
    assert list(obs) == ["velocity", "image", "action"]
    np.testing.assert_array_equal(obs["action"], [[0.5], [-0.5]])  # oldest first
    discrete = ActionDelay(ImageVelocityEnv(spaces.Discrete(3)), k=2, observation="dict")
    assert discrete.observation_space["action"] == spaces.MultiDiscrete([3, 3])


def test_a_non_dict_state_stays_under_observation() -> None:
    env = RealTimeMDP(gym.make("Pendulum-v1"), observation="dict")
    assert list(env.observation_space) == ["observation", "action"]
    obs, _ = env.reset(seed=0)
    assert list(obs) == ["observation", "action"]
    assert obs["observation"].shape == (3,)


def test_turn_based_dict_form_merges_too() -> None:
    env = TurnBasedMDP(ImageVelocityEnv(), observation="dict")
    assert list(env.observation_space) == ["velocity", "image", "turn"]
    obs, _ = env.reset(seed=0)
    assert (list(obs), obs["turn"]) == (["velocity", "image", "turn"], 0)
    obs["image"][:] = 7  # the held s is handed out as a copy (it is returned twice)
    obs, *_ = env.step(np.zeros(1, np.float32))
    np.testing.assert_array_equal(obs["image"], image(0))
    assert obs["turn"] == 1
    real_time = RealTimeMDP(
        TurnBasedMDP(ImageVelocityEnv(), observation="dict"), observation="dict"
    )
    assert list(real_time.observation_space) == ["velocity", "image", "turn", "action"]
    layout = real_time.observation_layout
    assert (layout.state, layout.action) == (
        slice(0, STATE_DIM + 2),
        slice(STATE_DIM + 2, STATE_DIM + 3),
    )


@pytest.mark.filterwarnings("ignore::UserWarning")  # "wrapped env": checking it is the point
@pytest.mark.parametrize("k", [1, 2])
def test_env_checkers_accept_the_merged_form(k: int) -> None:
    sb3_env_checker = pytest.importorskip("stable_baselines3.common.env_checker")
    check_env(ActionDelay(ImageVelocityEnv(), k=k, observation="dict"), skip_render_check=True)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        sb3_env_checker.check_env(ActionDelay(ImageVelocityEnv(), k=k, observation="dict"))
    assert not [w for w in caught if "Nested" in str(w.message)]  # SB3: one level only


def test_spec_rebuilds_the_merged_form() -> None:
    timed = gym.wrappers.TimeAwareObservation(gym.make("Pendulum-v1"), flatten=False)
    env = RealTimeMDP(timed, initial_action=C, observation="dict")
    assert env.spec is not None
    rebuilt = gym.make(env.spec)
    assert isinstance(rebuilt, RealTimeMDP)
    assert list(rebuilt.observation_space) == ["obs", "time", "action"]
    obs, rebuilt_obs = env.reset(seed=3)[0], rebuilt.reset(seed=3)[0]
    assert list(rebuilt_obs) == ["obs", "time", "action"]
    for key in obs:
        np.testing.assert_array_equal(rebuilt_obs[key], obs[key])
    np.testing.assert_array_equal(rebuilt_obs["action"], C)
