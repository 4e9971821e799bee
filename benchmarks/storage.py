"""Replay memory and checkpoint bytes, before (rtrl 0.2) and after (each observation once,
incremental checkpoints), for HalfCheetah-v5 in real time and for an 84 × 96 frame.

For each layout it fills a buffer with 1 000-step episodes (the real env with random
actions for HalfCheetah; synthetic frames for the pixel layout) and checkpoints it every
``--every`` steps with :class:`rtrl.buffers.BufferStore`, measuring the bytes each
checkpoint writes. rtrl 0.2 rewrote the whole filled buffer, obs and next_obs apart, at
each checkpoint: its bytes are that layout's size (2 × obs + 4 × (action + 3) per
transition, measured with rtrl 0.2's own code once, see docs/storage.md).

    .venv/bin/python benchmarks/storage.py [--steps 40000] [--every 10000] [--capacity 1000000]
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np
from gymnasium import spaces

from rtrl.buffers import BufferStore, ReplayBuffer, SlotLayout
from rtrl.envs import EnvConfig, make_env


def old_transition_bytes(layout: SlotLayout) -> int:
    """rtrl 0.2: obs and next_obs stored apart, action, reward and two float32 flags."""
    obs = sum(spec.nbytes() for spec in layout.obs.values())
    return 2 * obs + 4 * (layout.action_dim + 3)


def halfcheetah() -> tuple[str, spaces.Space[Any], spaces.Space[Any], Any]:
    env = make_env(EnvConfig(id="HalfCheetah-v5", real_time=True))
    rng = np.random.default_rng(0)

    def episodes() -> Any:
        seed = 0
        while True:
            obs, _ = env.reset(seed=seed)
            for _ in range(1000):
                action = rng.uniform(-1, 1, size=6).astype(np.float32)
                next_obs, reward, terminated, truncated, _ = env.step(action)
                yield obs, action, float(reward), next_obs, terminated, truncated
                obs = next_obs
                if terminated or truncated:
                    break
            seed += 1

    return (
        "HalfCheetah-v5, real time (23 floats)",
        env.observation_space,
        env.action_space,
        episodes,
    )


def frames() -> tuple[str, spaces.Space[Any], spaces.Space[Any], Any]:
    obs_space = spaces.Dict(
        [
            ("image", spaces.Box(0, 255, (84, 96), np.uint8)),
            ("velocity", spaces.Box(-np.inf, np.inf, (1,), np.float32)),
            ("action", spaces.Box(-1.0, 1.0, (3,), np.float32)),
        ]
    )
    action_space = spaces.Box(-1.0, 1.0, (3,), np.float32)
    rng = np.random.default_rng(0)

    def observation(t: int) -> dict[str, np.ndarray]:
        image = np.full((84, 96), t % 251, np.uint8)
        return {
            "image": image,
            "velocity": np.array([t], np.float32),
            "action": np.zeros(3, np.float32),
        }

    def episodes() -> Any:
        t = 0
        while True:
            obs = observation(t)
            for step in range(1000):
                t += 1
                next_obs = observation(t)
                action = rng.uniform(-1, 1, size=3).astype(np.float32)
                yield obs, action, 0.0, next_obs, False, step == 999
                obs = next_obs
            t += 1  # the next episode starts elsewhere

    return (
        "84 x 96 uint8 frame + speed + pending action (dict form)",
        obs_space,
        action_space,
        episodes,
    )


def measure(case: Any, steps: int, every: int, capacity: int) -> None:
    name, obs_space, action_space, episodes = case()
    layout = SlotLayout.of(obs_space, action_space)
    buffer = ReplayBuffer(obs_space, action_space, capacity)
    old = old_transition_bytes(layout)
    print(f"\n### {name}\n")
    print("| | rtrl 0.2 | now |\n|---|---:|---:|")
    print(f"| bytes per transition | {old:,} | {layout.slot_bytes():,} (+1 slot per episode) |")
    per_1000_episodes = 1000 * layout.slot_bytes() / 2**20
    print(
        f"| memory of 1M transitions | {1e6 * old / 2**30:.2f} GiB | "
        f"{layout.buffer_bytes(1_000_000) / 2**30:.2f} GiB "
        f"(+ {per_1000_episodes:.1f} MiB per 1 000 episodes) |"
    )
    rows = []
    with tempfile.TemporaryDirectory() as folder:
        store = BufferStore(Path(folder) / "chunks")
        stream = episodes()
        for k in range(1, steps // every + 1):
            for _ in range(every):
                buffer.add(*next(stream))
            start = time.perf_counter()
            written = store.save(buffer, Path(folder) / f"m{k}.json")
            seconds = time.perf_counter() - start
            rows.append((k * every, old * len(buffer), written, seconds))
            store.prune()
    for step, before, after, seconds in rows:
        print(
            f"| checkpoint at {step:,} steps: bytes written | {before / 2**20:,.1f} MiB | "
            f"{after / 2**20:,.2f} MiB ({seconds:.2f} s) |"
        )
    rewrites = sum(old * min(k * every, capacity) for k in range(1, 1_000_000 // every + 1))
    print(
        f"| a 1M-step run checkpointed every {every:,} steps writes | "
        f"{rewrites / 2**30:,.1f} GiB | {1_000_000 * layout.slot_bytes() / 2**30:,.2f} GiB |"
    )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=40_000)
    parser.add_argument("--every", type=int, default=10_000)
    parser.add_argument("--capacity", type=int, default=1_000_000)
    args = parser.parse_args()
    for case in (halfcheetah, frames):
        measure(case, args.steps, args.every, args.capacity)


if __name__ == "__main__":
    main()
