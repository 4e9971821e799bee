"""Does an episode replay exactly from its reset seed and actions? (checkpoints at any step)

For each env: a long-lived env runs a few episodes with random actions (as the training env
does), then a fresh env, reset with the last episode's seed and given its actions, must
reproduce the observation and the return bit for bit (``rtrl.training.episode``). Prints
one Markdown row per env and action scale, with the replay time of the last episode.

    .venv/bin/python benchmarks/replay_check.py [ENV_ID ...]
"""

from __future__ import annotations

import sys
import time

import numpy as np

from rtrl.envs import EnvConfig, derive_seed, make_env
from rtrl.training.episode import Episode

MUJOCO = [
    "HalfCheetah-v5", "Hopper-v5", "Walker2d-v5", "Ant-v5", "Humanoid-v5", "HumanoidStandup-v5",
    "InvertedPendulum-v5", "InvertedDoublePendulum-v5", "Reacher-v5", "Swimmer-v5", "Pusher-v5",
]  # fmt: skip


def check(
    env_id: str, scale: float, episodes: int = 3, max_steps: int = 1000
) -> tuple[bool, int, float, str]:
    env = make_env(EnvConfig(id=env_id, real_time=True))
    rng = np.random.default_rng(0)
    shape = env.action_space.shape
    episode = None
    for index in range(episodes):
        episode = Episode.start(env, derive_seed(0, "train", index))
        for _ in range(max_steps):
            action = (scale * rng.uniform(-1, 1, size=shape)).astype(np.float32)
            obs, reward, terminated, truncated, _ = env.step(action)
            episode.record(action, float(reward), obs)
            if terminated or truncated:
                break
    env.close()
    assert episode is not None
    fresh = make_env(EnvConfig(id=env_id, real_time=True))
    start = time.perf_counter()
    result = episode.replay(fresh)
    seconds = time.perf_counter() - start
    fresh.close()
    return result.matches, episode.length, seconds, result.reason


def main(ids: list[str]) -> None:
    print("| env | actions | replays exactly | episode length | replay time (s) |")
    print("|---|---|---|---|---|")
    for env_id in ids or MUJOCO:
        for scale in (1.0, 0.05):  # small actions keep the locomotion tasks alive longer
            matches, length, seconds, reason = check(env_id, scale)
            verdict = "yes" if matches else f"no: {reason}"
            row = f"| {env_id} | U(±{scale:g}) | {verdict} | {length} | {seconds:.3f} |"
            print(row, flush=True)


if __name__ == "__main__":
    main(sys.argv[1:])
