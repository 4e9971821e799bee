"""Wall time of one ``update()`` and of one ``act()`` for SAC and RTAC at HalfCheetah sizes.

HalfCheetah-v5 has a 17-dim state and a 6-dim action; its RTMDP observation is
``s ⊕ a`` (23). Batches are synthetic (the cost of an update does not depend on the
values). Prints medians (and the p99 of ``act``) over ``--updates`` updates and ``--acts``
calls after a warm-up, measured in interleaved rounds so that slow phases of a shared
machine hit every case alike.

    python benchmarks/update_time.py [--threads 2] [--updates 200] [--device cpu]
"""

from __future__ import annotations

import argparse
import statistics
from functools import partial
from typing import Any

import numpy as np
import torch
from gymnasium.spaces import Box

from rtrl.agents import RTAC, SAC, RTACConfig, SACConfig
from rtrl.experiments.bench_timing import interleaved, percentiles_us, random_batch
from rtrl.nn.runtime import keep_freed_memory
from rtrl.wrappers.layout import ObservationLayout

STATE_DIM, ACTION_DIM = 17, 6
RT_DIM = STATE_DIM + ACTION_DIM


def make_agents(device: torch.device) -> dict[str, Any]:
    """The measured agents, paper defaults (2×256, batch 256)."""
    layout = ObservationLayout(
        "flat", slice(0, STATE_DIM), slice(STATE_DIM, RT_DIM), ACTION_DIM, 1, RT_DIM
    )
    act = Box(-1.0, 1.0, (ACTION_DIM,), np.float32)

    def obs(dim: int) -> Box:
        return Box(-np.inf, np.inf, (dim,), np.float32)

    return {
        "SAC (obs 17)": SAC(SACConfig(), obs(STATE_DIM), act, device=device),
        "SAC (obs 23, RTMDP)": SAC(SACConfig(), obs(RT_DIM), act, layout, device=device),
        "SAC no Pop-Art (obs 17)": SAC(
            SACConfig(pop_art=False), obs(STATE_DIM), act, device=device
        ),
        "RTAC merged (obs 23)": RTAC(RTACConfig(), obs(RT_DIM), act, layout, device=device),
        "RTAC separate (obs 23)": RTAC(
            RTACConfig(separate=True), obs(RT_DIM), act, layout, device=device
        ),
        "SAC bf16 (obs 23)": SAC(SACConfig(bf16=True), obs(RT_DIM), act, layout, device=device),
        "RTAC bf16 (obs 23)": RTAC(RTACConfig(bf16=True), obs(RT_DIM), act, layout, device=device),
    }


def main() -> None:
    """Measure and print the table."""
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--updates", type=int, default=200)
    parser.add_argument("--acts", type=int, default=2000)
    parser.add_argument("--warmup", type=int, default=20)
    parser.add_argument("--rounds", type=int, default=10)
    parser.add_argument("--batch-size", type=int, default=256)
    parser.add_argument("--device", default="cpu")
    args = parser.parse_args()
    keep_freed_memory()  # as rtrl train and rtrl bench do
    torch.set_num_threads(args.threads)
    device = torch.device(args.device)
    sync = torch.cuda.synchronize if device.type == "cuda" else (lambda: None)

    agents = make_agents(device)
    updates = {
        name: partial(a.update, random_batch(a.obs_dim, a.action_dim, args.batch_size, device))
        for name, a in agents.items()
    }
    rng = np.random.default_rng(0)
    acts = {
        name: partial(a.act, rng.standard_normal(a.obs_dim).astype(np.float32))
        for name, a in agents.items()
    }
    for fn in [*updates.values(), *acts.values()] * args.warmup:
        fn()
    sync()
    update_s = interleaved(updates, args.updates, args.rounds, sync)
    act_s = interleaved(acts, args.acts, args.rounds)

    print(
        f"torch {torch.__version__}, {torch.get_num_threads()} threads, device {device}, "
        f"batch {args.batch_size}; medians of {args.updates} updates / {args.acts} acts"
    )
    print(f"{'agent':26s} {'update ms':>10s} {'act µs':>9s} {'act p99 µs':>11s}")
    # act() is the numpy path on live parameter views (rtrl.agents.common).
    for name in agents:
        median_us, p99_us = percentiles_us(act_s[name])
        print(
            f"{name:26s} {1e3 * statistics.median(update_s[name]):10.2f} "
            f"{median_us:9.1f} {p99_us:11.1f}"
        )


if __name__ == "__main__":
    main()
