"""Driving from pixels on this machine: what one env step, one action and one update cost.

For SAC (in RTMDP(E); SAC in E costs the same) and RTAC on ``rtrl/Driving-v0``, at the
preset size (84 × 96 frames, batch 256, two 512-unit layers, one update per step) and at
a small CPU size (64 × 64, batch 32, one update every 4 steps), it measures in one run:

- ``env_ms``: one env step (CarRacing's physics and its 96 × 96 render, the crop,
  grayscale and resize), median over the collected steps;
- ``act``: torch acting latency (one observation → one stochastic action; conv policies
  have no numpy form), median and p99;
- ``update_ms``: one gradient step, median over ``--updates`` (after one warm-up);
- ``steps_per_s``: ``1000 / (env_ms + act_ms + update_ms / update_every)``, the training
  speed these give (warm-up excluded);
- ``bytes_per_transition``: one replay slot (each frame stored once).

With ``--bf16`` every configuration is measured again with the agents' ``bf16`` opt-in
(matrix products and convolutions in bfloat16 under autocast: fast on CPUs with AMX).

    python benchmarks/driving.py [--threads 1] [--updates 5] [--bf16] [--json out.json]

Nothing else should run on the machine meanwhile; the torch thread count is fixed.
"""

from __future__ import annotations

import argparse
import json
import statistics
import time
from typing import Any

import numpy as np
import torch

from rtrl.agents import RTAC, SAC, RTACConfig, SACConfig
from rtrl.buffers import ReplayBuffer
from rtrl.envs import EnvConfig, make_env

SIZES = {  # name: (image size, batch, update_every)
    "preset": (None, 256, 1),
    "small": ([64, 64], 32, 4),
}


def measure(
    agent_name: str, size: str, updates: int, collect: int, bf16: bool = False
) -> dict[str, Any]:
    image, batch, every = SIZES[size]
    kwargs = {} if image is None else {"size": image}
    env = make_env(EnvConfig("rtrl/Driving-v0", env_kwargs=kwargs))
    agent_class, config_class = (SAC, SACConfig) if agent_name == "sac" else (RTAC, RTACConfig)
    config = config_class(
        batch_size=batch, hidden_sizes=(512, 512), entropy_scale=0.05, lr=2e-4, bf16=bf16
    )
    agent = agent_class.from_env(config, env)
    buffer = ReplayBuffer(env.observation_space, env.action_space, collect + 1)
    obs, _ = env.reset(seed=0)
    env_ms, act_ms = [], []
    for _ in range(collect):
        start = time.perf_counter()
        action = agent.act(obs)
        acted = time.perf_counter()
        next_obs, reward, terminated, truncated, _ = env.step(action)
        done = time.perf_counter()
        act_ms.append((acted - start) * 1e3)
        env_ms.append((done - acted) * 1e3)
        buffer.add(obs, action, float(reward), next_obs, terminated, truncated)
        obs = next_obs if not (terminated or truncated) else env.reset(seed=1)[0]
    agent.update(buffer.sample(batch))  # warm-up: allocations, kernel choice
    update_ms = []
    for _ in range(updates):
        start = time.perf_counter()
        agent.update(buffer.sample(batch))
        update_ms.append((time.perf_counter() - start) * 1e3)
    env.close()
    env_median, act_median = statistics.median(env_ms), statistics.median(act_ms)
    update_median = statistics.median(update_ms)
    return {
        "agent": agent_name,
        "size": size,
        "precision": "bf16" if bf16 else "fp32",
        "image": list(env.observation_space["image"].shape),
        "batch": batch,
        "update_every": every,
        "env_ms": round(env_median, 2),
        "act_ms_median": round(act_median, 2),
        "act_ms_p99": round(float(np.percentile(act_ms, 99)), 2),
        "update_ms": round(update_median, 1),
        "steps_per_s": round(1000 / (env_median + act_median + update_median / every), 2),
        "bytes_per_transition": buffer.layout.slot_bytes(),
    }


def table(rows: list[dict[str, Any]]) -> str:
    header = (
        "| agent | size | precision | image | batch | update every | env step ms "
        "| act ms (median / p99) | update ms | steps/s | bytes/transition |"
    )
    lines = [header, "|" + "---|" * 11]
    for r in rows:
        lines.append(
            f"| {r['agent']} | {r['size']} | {r['precision']} | {r['image'][0]}×{r['image'][1]} "
            f"| {r['batch']} "
            f"| {r['update_every']} | {r['env_ms']} | {r['act_ms_median']} / {r['act_ms_p99']} "
            f"| {r['update_ms']} | {r['steps_per_s']} | {r['bytes_per_transition']:,} |"
        )
    return "\n".join(lines)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--threads", type=int, default=1, help="torch threads [default: 1]")
    parser.add_argument("--updates", type=int, default=5, help="timed updates [default: 5]")
    parser.add_argument("--collect", type=int, default=300, help="env steps [default: 300]")
    parser.add_argument(
        "--bf16", action="store_true", help="also measure the updates in bfloat16 (--bf16)"
    )
    parser.add_argument("--json", default=None, help="also write the rows to this file")
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    precisions = (False, True) if args.bf16 else (False,)
    rows = [
        measure(agent, size, args.updates, args.collect, bf16)
        for size in SIZES
        for bf16 in precisions
        for agent in ("sac", "rtac")
    ]
    print(f"torch {torch.__version__}, {args.threads} thread(s)")
    print(table(rows))
    if args.json:
        with open(args.json, "w") as handle:
            json.dump(rows, handle, indent=1)


if __name__ == "__main__":
    main()
