"""Timing primitives of ``rtrl bench``: interleaved rounds, FLOP counts, matmul peak, latency.

Kept apart from :mod:`rtrl.experiments.bench` (which orchestrates training runs) so that each
module reads on a screen or two. Nothing here depends on Stable-Baselines3 being installed:
SB3 models are recognised by their ``train``/``predict`` methods.
"""

from __future__ import annotations

import tempfile
import time
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch.utils.flop_counter import FlopCounterMode

from rtrl.buffers.batch import Batch
from rtrl.nn import NumpyPolicy, fused


def interleaved(
    calls: Mapping[str, Callable[[], Any]],
    n: int,
    rounds: int,
    sync: Callable[[], None] | None = None,
) -> dict[str, list[float]]:
    """Seconds per call of each function: ``rounds`` rounds of ``n // rounds`` calls each.

    Rounds alternate between the functions, so that a slow phase of a shared machine hits
    every function alike. ``sync`` (e.g. ``torch.cuda.synchronize``) runs inside each timing.
    """
    out: dict[str, list[float]] = {name: [] for name in calls}
    for _ in range(rounds):
        for name, fn in calls.items():
            for _ in range(max(1, n // rounds)):
                start = time.perf_counter()
                fn()
                if sync is not None:
                    sync()
                out[name].append(time.perf_counter() - start)
    return out


def percentiles_us(seconds: list[float]) -> tuple[float, float]:
    """``(median, p99)`` in microseconds."""
    ordered = sorted(seconds)
    median = ordered[len(ordered) // 2]
    p99 = ordered[min(len(ordered) - 1, int(0.99 * len(ordered)))]
    return 1e6 * median, 1e6 * p99


def random_batch(
    obs_dim: int, action_dim: int, size: int = 256, device: torch.device | str = "cpu"
) -> Batch:
    """Synthetic transitions (an update's cost does not depend on the values), 5% terminal."""
    g = torch.Generator().manual_seed(0)
    batch = Batch(
        obs=torch.randn(size, obs_dim, generator=g),
        action=torch.rand(size, action_dim, generator=g) * 2 - 1,
        reward=torch.randn(size, generator=g),
        next_obs=torch.randn(size, obs_dim, generator=g),
        terminated=(torch.rand(size, generator=g) < 0.05).float(),
        truncated=torch.zeros(size),
    )
    return batch.map(lambda t: t.to(device))


def update_call(model: Any) -> Callable[[], Any]:
    """One gradient step of an rtrl agent (fixed batch) or an SB3 model (its own sampling)."""
    if hasattr(model, "update"):
        batch = random_batch(model.obs_dim, model.action_dim, model.config.batch_size)
        return lambda: model.update(batch)
    return lambda: model.train(gradient_steps=1, batch_size=model.batch_size)


def count_flops(call: Callable[[], Any]) -> int:
    """Floating-point operations of one call (matrix products; elementwise ops are free).

    Counted on the reference kernels (``torch.mm`` and kin, which the counter knows): the
    fused path's oneDNN products are the same products, but invisible to it.
    """
    with fused.fused_kernels(False), FlopCounterMode(display=False) as counter:
        call()
    return int(counter.get_total_flops())


def matmul_peak_gflops(
    size: int = 2048, repeats: int = 5, sync: Callable[[], None] | None = None, device: str = "cpu"
) -> float:
    """Best fp32 ``a @ b`` throughput of ``size × size`` matrices on ``device``, in GFLOP/s.

    On a CPU the best of ``torch.mm`` (MKL) and the fused path's oneDNN product
    (``rtrl.nn.fused.matmul``, where this build has it): the floor is what the fastest
    kernel the agents use could do. ``sync`` (e.g. ``torch.cuda.synchronize``) waits for an
    accelerator's queued kernels.
    """
    a, b = torch.randn(size, size, device=device), torch.randn(size, size, device=device)
    kernels: list[Callable[[], Any]] = [lambda: torch.mm(a, b)]
    if a.device.type == "cpu" and fused.available():
        kernels.append(lambda: fused.matmul(a, b))
    best = float("inf")
    for kernel in kernels:
        kernel()  # first call: thread pool start-up, page faults, oneDNN's kernel generation
        if sync is not None:
            sync()
        for _ in range(repeats):
            start = time.perf_counter()
            kernel()
            if sync is not None:
                sync()
            best = min(best, time.perf_counter() - start)
    return 2 * size**3 / best / 1e9


def act_latencies(model: Any, n: int) -> dict[str, tuple[float, float]]:
    """``{path: (median µs, p99 µs)}`` of one observation → one action, after warm-up.

    rtrl agents: ``act`` (deterministic, stochastic) and the numpy export loaded from its
    ``.npz`` (deterministic, stochastic), conv agents ``act`` only (torch; they have no
    numpy form); SB3 models: ``predict``.
    """
    rng = np.random.default_rng(0)
    calls: dict[str, Callable[[], Any]]
    if getattr(model, "pixels", None) is not None:  # conv networks: torch acting only
        model.observation_space.seed(0)
        image_obs = model.observation_space.sample()
        calls = {
            "act": lambda: model.act(image_obs, True),
            "act_stochastic": lambda: model.act(image_obs),
        }
    elif hasattr(model, "update"):
        obs = rng.standard_normal(model.obs_dim).astype(np.float32)
        with tempfile.TemporaryDirectory() as folder:
            path = Path(folder) / "policy.npz"
            model.numpy_policy().save(path)
            policy = NumpyPolicy.load(path, seed=0)
        calls = {
            "act": lambda: model.act(obs, True),
            "act_stochastic": lambda: model.act(obs),
            "numpy": lambda: policy.act(obs, True),
            "numpy_stochastic": lambda: policy.act(obs),
        }
    else:
        obs = rng.standard_normal(model.observation_space.shape).astype(np.float32)
        calls = {
            "act": lambda: model.predict(obs, deterministic=True),
            "act_stochastic": lambda: model.predict(obs),
        }
    for call in calls.values():
        for _ in range(max(10, n // 10)):
            call()
    times = interleaved(calls, n, rounds=5)
    return {name: percentiles_us(t) for name, t in times.items()}
