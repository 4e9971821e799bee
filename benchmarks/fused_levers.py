"""What each lever of the fused update gives, side by side in one process (docs/benchmarks.md).

SAC (RTMDP observation, 23 wide) and RTAC (merged, separate) at HalfCheetah sizes, 2×256,
batch 256, synthetic batches; for each agent three variants measured in interleaved rounds:

- ``reference``: the reference kernels (``torch.baddbmm``/``addmm`` through autograd, MKL)
  and ``torch.optim.Adam(fused=True)``, i.e. the update before the fused path;
- ``+ fused MLPs``: :mod:`rtrl.nn.fused` (one autograd node per MLP, oneDNN products);
- ``+ FastAdam``: and :class:`rtrl.nn.adam.FastAdam` (the default now).

Prints the median ms per update and the speed-up over ``reference``.

    OMP_NUM_THREADS=1 python benchmarks/fused_levers.py [--threads 1] [--rounds 15]
"""

from __future__ import annotations

import argparse
import statistics
import time
from collections.abc import Callable

import numpy as np
import torch
from gymnasium.spaces import Box

from rtrl.agents import RTAC, SAC, RTACConfig, SACConfig
from rtrl.experiments.bench_timing import random_batch
from rtrl.experiments.cpu_info import describe_cpu
from rtrl.nn import fused
from rtrl.nn.adam import FastAdam
from rtrl.nn.runtime import keep_freed_memory
from rtrl.wrappers.layout import ObservationLayout

STATE, ACTION = 17, 6
WIDTH = STATE + ACTION
VARIANTS = ("reference", "+ fused MLPs", "+ FastAdam")


def agents() -> dict[str, SAC | RTAC]:
    """The measured agents, paper defaults."""
    layout = ObservationLayout("flat", slice(0, STATE), slice(STATE, WIDTH), ACTION, 1, WIDTH)
    obs = Box(-np.inf, np.inf, (WIDTH,), np.float32)
    act = Box(-1.0, 1.0, (ACTION,), np.float32)
    return {
        "SAC (RTMDP)": SAC(SACConfig(), obs, act, layout),
        "RTAC merged": RTAC(RTACConfig(), obs, act, layout),
        "RTAC separate": RTAC(RTACConfig(separate=True), obs, act, layout),
    }


def variant_call(agent: SAC | RTAC, variant: str, rounds: int) -> Callable[[], None]:
    """``rounds`` updates of ``agent`` as ``variant`` (its own copy of the optimiser)."""
    params = [p for group in agent.optimizer.param_groups for p in group["params"]]
    lr = agent.config.lr
    if variant == "+ FastAdam":
        optimizer: torch.optim.Optimizer = FastAdam(params, lr=lr)
    else:
        optimizer = torch.optim.Adam(params, lr=lr, fused=True)
    batch = random_batch(agent.obs_dim, agent.action_dim, 256, torch.device("cpu"))
    on = variant != "reference"

    def call() -> None:
        agent.optimizer = optimizer
        with fused.fused_kernels(on):
            for _ in range(rounds):
                agent.update(batch)

    return call


def main() -> None:
    """Measure and print the table."""
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--rounds", type=int, default=15)
    parser.add_argument("--per-round", type=int, default=8)
    args = parser.parse_args()
    keep_freed_memory()
    torch.set_num_threads(args.threads)
    calls = {
        (name, v): variant_call(agent, v, args.per_round)
        for name, agent in agents().items()
        for v in VARIANTS
    }
    for call in calls.values():  # warm-up: optimiser states, oneDNN kernels, allocator
        call()
    times: dict[tuple[str, str], list[float]] = {key: [] for key in calls}
    for _ in range(args.rounds):
        for key, call in calls.items():
            start = time.perf_counter()
            call()
            times[key].append((time.perf_counter() - start) / args.per_round)
    print(
        f"{describe_cpu()}; torch {torch.__version__}, {args.threads} thread(s); medians of "
        f"{args.rounds} rounds × {args.per_round} updates; oneDNN: {fused.available()}"
    )
    print(f"{'agent':15s} {'variant':14s} {'ms/update':>9s} {'speed-up':>8s}")
    for key, samples in times.items():
        ms = 1e3 * statistics.median(samples)
        base = 1e3 * statistics.median(times[(key[0], "reference")])
        print(f"{key[0]:15s} {key[1]:14s} {ms:9.2f} {base / ms:8.2f}")


if __name__ == "__main__":
    main()
