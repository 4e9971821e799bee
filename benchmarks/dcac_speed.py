"""DCAC update cost against RTAC's, interleaved in one process (docs/delays.md, "DCAC").

One update each of RTAC (on one-step batches) and DCAC at K = 1, 3, 5, 13 (random-delay
observations of a Pendulum-sized env: 3 state and 1 action dims, delay codes drawn uniformly)
and on windows of a real WiFi-delayed Pendulum buffer (K = 13), 2×256 networks, batch 256,
one thread; rounds interleave the agents so that a noisy shared machine slows them alike.
Prints the median time per update and its ratio to RTAC's. ``dcac K=5 apart`` is the update
with its target resampling apart from its losses (as before ``DCAC.chain``): what sharing the
chain saves.

    OMP_NUM_THREADS=1 python benchmarks/dcac_speed.py [--rounds 40]
"""

from __future__ import annotations

import argparse
import itertools
import statistics
import time
from collections.abc import Callable

import numpy as np
import torch
from gymnasium.spaces import Box

from rtrl.agents import DCAC, RTAC, DCACConfig
from rtrl.agents.rtac import optimise
from rtrl.agents.weights import one_tick
from rtrl.buffers import Batch, ReplayBuffer, Window
from rtrl.envs import EnvConfig, make_env
from rtrl.wrappers import DelayDistribution, RandomDelayLayout, RandomDelayMDP

STATE, ACTION, BATCH = 3, 1, 256
#: K -> (max α, max κ); K = max α + max κ + 1.
DELAYS = {1: (0, 0), 3: (1, 1), 5: (2, 2), 13: (6, 6)}


def random_window(layout: RandomDelayLayout, g: torch.Generator) -> Window:
    steps = layout.num_actions
    obs = torch.randn(BATCH, steps + 1, layout.size, generator=g)
    obs[..., layout.delays] = 0.0
    for part, low in ((layout.alpha, 0), (layout.kappa, 0), (layout.beta, 0)):
        width = part.stop - part.start
        code = torch.randint(low, width, (BATCH, steps + 1), generator=g)
        obs.scatter_(-1, (part.start + code).unsqueeze(-1), 1.0)
    reward = torch.randn(BATCH, steps, generator=g)
    zeros = torch.zeros(BATCH, steps)
    length = torch.full((BATCH,), steps, dtype=torch.int64)
    return Window(obs, reward, zeros, zeros.clone(), length)


def apart_update(agent: DCAC, window: Window) -> object:
    """One DCAC update whose target resamples its own actions (through the acting path)."""
    shape = torch.Size((window.reward.shape[0], agent.action_dim))
    noise = torch.stack(agent.draw_noise(agent.steps, shape))
    y = agent.value_target(window, noise)
    agent.popart.update_(one_tick(y, window.weight), agent.model.value_layers())
    return optimise(agent, agent.losses(window, y, noise))


def wifi_update(config: DCACConfig, g: torch.Generator) -> Callable[[], object]:
    """One DCAC update on windows of a real WiFi-delayed Pendulum buffer (K = 13): random
    actions for 5 000 steps; the backups are cut where the delays say, so the resampling
    stops at each batch's longest backup."""
    env = RandomDelayMDP(
        make_env(EnvConfig(id="Pendulum-v1", real_time=False)),
        DelayDistribution.wifi(),
        DelayDistribution.wifi(),
    )
    agent = DCAC.from_env(config, env)
    buffer = ReplayBuffer(env.observation_space, env.action_space, capacity=5_000, seed=0)
    rng = np.random.default_rng(0)
    obs, _ = env.reset(seed=0)
    for _ in range(5_000):
        action = rng.uniform(-1, 1, 1).astype(np.float32)
        next_obs, reward, terminated, truncated, _ = env.step(action)
        buffer.add(obs, action, reward, next_obs, terminated, truncated)
        obs = env.reset()[0] if terminated or truncated else next_obs
    windows = [agent.sample_from(buffer, BATCH) for _ in range(8)]
    lengths = [float((agent.backup_steps(w) + 1).float().mean()) for w in windows]
    print(f"wifi windows: mean backup {statistics.mean(lengths):.2f} of 13 steps")
    cycle = itertools.cycle(windows)
    return lambda: agent.update(next(cycle))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--rounds", type=int, default=40)
    args = parser.parse_args()
    torch.set_num_threads(1)
    g = torch.Generator().manual_seed(0)
    config = DCACConfig()
    action_space = Box(-1.0, 1.0, (ACTION,), np.float32)
    runs = {}
    rtac_layout = RandomDelayLayout.from_dims("flat", STATE, ACTION, 0, 0)
    rtac_space = Box(-np.inf, np.inf, (rtac_layout.size,), np.float32)
    rtac = RTAC(config, rtac_space, action_space, rtac_layout)  # type: ignore[arg-type]
    one = random_window(rtac_layout, g)
    batch = Batch(
        one.obs[:, 0],
        torch.zeros(BATCH, ACTION),
        one.reward[:, 0],
        one.obs[:, 1],
        one.terminated[:, 0],
        one.truncated[:, 0],
    )
    runs["rtac"] = lambda: rtac.update(batch)
    for steps, (alpha, kappa) in DELAYS.items():
        layout = RandomDelayLayout.from_dims("flat", STATE, ACTION, alpha, kappa)
        space = Box(-np.inf, np.inf, (layout.size,), np.float32)
        agent = DCAC(config, space, action_space, layout)
        window = random_window(layout, g)
        runs[f"dcac K={steps}"] = lambda agent=agent, window=window: agent.update(window)
        if steps == 5:
            apart = DCAC(config, space, action_space, layout)
            runs["dcac K=5 apart"] = lambda agent=apart, window=window: apart_update(agent, window)
    runs["dcac wifi K=13"] = wifi_update(config, g)
    times: dict[str, list[float]] = {name: [] for name in runs}
    for round_ in range(args.rounds + 3):
        for name, run in runs.items():
            start = time.perf_counter()
            run()
            if round_ >= 3:  # warm-up rounds
                times[name].append(time.perf_counter() - start)
    base = statistics.median(times["rtac"])
    for name, values in times.items():
        median = statistics.median(values)
        print(f"{name:10s} {1e3 * median:7.2f} ms/update  x{median / base:.2f} of RTAC")


if __name__ == "__main__":
    main()
