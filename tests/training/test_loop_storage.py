"""What the loop stores: every transition as the env gave it, raw rewards, true flags."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
import pytest
from gymnasium import spaces

from rtrl.envs import derive_seed, make_env
from rtrl.training.loop import Trainer
from rtrl.training.run_dir import RunDir
from tests.training.runlib import tiny_spec, with_train


class Terminating(gym.Env[np.ndarray, np.ndarray]):
    """Terminates after 7 steps; reward and observation depend on the applied action."""

    observation_space = spaces.Box(-np.inf, np.inf, (2,), np.float32)
    action_space = spaces.Box(-2.0, 2.0, (1,), np.float32)

    def reset(self, *, seed: int | None = None, options: Any = None) -> tuple[np.ndarray, dict]:
        super().reset(seed=seed)
        self.t, self.x = 0, float(self.np_random.uniform(-1, 1))
        return np.array([self.x, self.t], np.float32), {}

    def step(self, action: np.ndarray) -> tuple[np.ndarray, float, bool, bool, dict]:
        self.t += 1
        self.x += float(action[0])
        return np.array([self.x, self.t], np.float32), 3.0 * self.x - 1.0, self.t == 7, False, {}


gym.register("rtrl-test/Terminating-v0", entry_point=Terminating)


def run_and_buffer(spec: Any) -> dict[str, np.ndarray]:
    run_dir = RunDir(spec.run_dir)
    run_dir.create()
    trainer = Trainer(spec, run_dir)
    trainer.run()
    return trainer.buffer.contents()


@pytest.mark.parametrize(
    ("env_id", "limit", "ends"),
    [("Pendulum-v1", 30, "truncated"), ("rtrl-test/Terminating-v0", None, "terminated")],
)
def test_the_buffer_holds_the_env_transitions_with_raw_rewards_and_true_flags(
    tmp_path: Path, env_id: str, limit: int | None, ends: str
) -> None:
    spec = tiny_spec(tmp_path / "run", env=env_id, steps=95, start_training=40)
    spec = with_train(spec, seed=3)
    if limit is not None:
        import dataclasses

        spec = dataclasses.replace(spec, env=dataclasses.replace(spec.env, max_episode_steps=limit))
    stored = run_and_buffer(spec)
    assert len(stored["reward"]) == 95

    # Replay every episode from its seed with the stored actions in a fresh env: the buffer
    # must hold exactly what the env returned (raw rewards: reward_scale is the losses').
    env, row, episode = make_env(spec.env), 0, 0
    ended: list[int] = []
    while row < 95:
        obs, _ = env.reset(seed=derive_seed(spec.train.seed, "train", episode))
        done = False
        while not done and row < 95:
            np.testing.assert_array_equal(stored["obs"][row], obs)
            obs, reward, terminated, truncated, _ = env.step(stored["action"][row])
            assert stored["reward"][row] == np.float32(reward)
            np.testing.assert_array_equal(stored["next_obs"][row], obs)  # the real final one
            assert (stored["terminated"][row], stored["truncated"][row]) == (
                terminated,
                truncated,
            )
            done = terminated or truncated
            if done:
                ended.append(row)
            row += 1
        episode += 1
    length = 30 if limit else 7
    assert ended == list(range(length - 1, 95, length))
    flags = stored[ends]
    other = stored["terminated" if ends == "truncated" else "truncated"]
    assert flags.sum() == len(ended)
    assert other.sum() == 0
    # The reset observation starts the next episode; the final one stays with its transition.
    assert not np.array_equal(stored["next_obs"][ended[0]], stored["obs"][ended[0] + 1])
    # Real time: the stored observation carries the action chosen one step earlier.
    action_part = stored["obs"][1:, -1]
    np.testing.assert_array_equal(
        np.delete(action_part, [e for e in ended]), np.delete(stored["action"][:-1, 0], ended)
    )
