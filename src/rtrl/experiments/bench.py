"""``rtrl bench``: training speed of rtrl SAC/RTAC against Stable-Baselines3 SAC, side by side.

One call measures, on this machine and in this process (docs/design.md, "Speed"):

- env steps per second of the default ``rtrl train`` path (:func:`rtrl.training.loop.train`,
  one update per env step) and of SB3 ``SAC.learn`` pinned to the same settings (α = 0.2,
  learning starts 10 000, 2×256, batch 256, one gradient step per env step, CPU), timed
  after the warm-up, in alternating repetitions (SB3, SAC, RTAC, SB3, ...) so that a slow
  phase of a shared machine hits every contestant alike; medians are reported;
- ms per update (rtrl ``agent.update``, SB3 ``model.train``) in interleaved rounds, the
  update's FLOPs (``torch.utils.flop_counter``) and the fraction of the fp32 FLOP floor,
  from the matmul throughput measured here (large square ``a @ b``);
- acting latency (one observation → one action), median and p99, for ``agent.act``, the
  numpy export (:meth:`~rtrl.agents.common.OffPolicyAgent.numpy_policy`, loaded back from
  its ``.npz``) and SB3 ``predict``.

The rtrl contestants run on ``BenchConfig.device`` (``--device cuda``: their updates are timed
with ``torch.cuda.synchronize`` and the FLOP floor is the GPU's fp32 matmul peak); SB3 stays
on the CPU. Stable-Baselines3 is a bench dependency (``pip install rtrl[bench]``), not a
runtime one.
"""

from __future__ import annotations

import csv
import dataclasses
import os
import statistics
import tempfile
import time
from collections.abc import Callable, Iterable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch
from gymnasium import spaces

from rtrl.envs import EnvConfig, make_env
from rtrl.experiments.bench_timing import (
    act_latencies,
    count_flops,
    interleaved,
    matmul_peak_gflops,
    random_batch,
    update_call,
)
from rtrl.experiments.cpu_info import describe_cpu
from rtrl.nn.runtime import keep_freed_memory
from rtrl.training import TrainConfig
from rtrl.training.config import check_device, check_device_name
from rtrl.training.loop import train
from rtrl.training.run_dir import RunDir
from rtrl.training.spec import AGENTS, RunSpec

CONTESTANTS = ("sb3", "sac", "rtac")
OPT_IN = ("sac-bf16", "rtac-bf16")
"""Further contestants: rtrl with the bf16 autocast opt-in (not in the default run)."""
WARMUP_UPDATES = 100
"""Updates run before the clock starts (first-call and allocator warm-up)."""


@dataclass(frozen=True)
class BenchConfig:
    """What ``rtrl bench`` measures (defaults: the paper's settings on HalfCheetah-v5)."""

    env: str = "HalfCheetah-v5"
    """Gymnasium id (rtrl runs it through make_env; SB3 through gymnasium.make)."""
    agents: tuple[str, ...] = CONTESTANTS
    """Contestants: sb3 (Stable-Baselines3 SAC), sac and rtac (rtrl, default train path);
    also sac-bf16 and rtac-bf16 (rtrl with its bf16 opt-in)."""
    steps: int = 1_000
    """Timed env steps per training run (after start_training and the warm-up updates)."""
    start_training: int = 10_000
    """Env steps before the first update, for rtrl and SB3 (learning_starts) alike."""
    repeats: int = 3
    """Alternating repetitions of every training run."""
    real_time: bool = True
    """rtrl SAC in the real-time setting (the default train path); RTAC always is."""
    threads: int = 0
    """torch threads for everything measured; 0 keeps torch's default (one per core)."""
    updates: int = 200
    """Timed updates per contestant for ms/update."""
    acts: int = 2_000
    """Timed calls per acting-latency figure."""
    csv: str | None = None
    """Also write the results table to this CSV file."""
    device: str = "cpu"
    """Torch device of the rtrl contestants (cpu, cuda, cuda:1); SB3 stays on the CPU."""

    def __post_init__(self) -> None:
        object.__setattr__(self, "agents", tuple(self.agents))
        for name in ("steps", "repeats", "updates", "acts"):
            value = getattr(self, name)
            if not isinstance(value, int) or isinstance(value, bool) or value <= 0:
                raise ValueError(f"{name} must be a positive integer, got {value!r}")
        if self.start_training < 1 or self.threads < 0:
            raise ValueError(
                f"need start_training >= 1 and threads >= 0, got {self.start_training!r} "
                f"and {self.threads!r}"
            )
        check_device_name(self.device)
        unknown = set(self.agents) - {*CONTESTANTS, *OPT_IN}
        if unknown or not self.agents:
            raise ValueError(
                f"unknown bench agents {sorted(unknown)}; choose from {(*CONTESTANTS, *OPT_IN)}"
            )


QUICK = BenchConfig(env="Pendulum-v1", steps=40, start_training=200, repeats=1, updates=5, acts=50)
"""A seconds-long smoke run (``rtrl bench --quick``): the same code paths, tiny counts."""


@dataclass
class Result:
    """One contestant's figures (medians; ``nan`` where not measured)."""

    agent: str
    steps_per_s: list[float] = dataclasses.field(default_factory=list)
    ms_per_update: float = float("nan")
    gflop_per_update: float = float("nan")
    latency_us: dict[str, tuple[float, float]] = dataclasses.field(default_factory=dict)
    """``{path: (median, p99)}`` for ``act``/``act-stochastic``/``numpy``/... paths."""


def run_bench(config: BenchConfig, echo: Callable[[str], None] = print) -> list[dict[str, Any]]:
    """Run every measurement of the module docstring; print and return the table rows.

    ``config.threads`` applies for the duration of the call only.

    Raises:
        DeviceError: ``config.device`` is not available here.
        ValueError: an env with image observations (see :func:`check_flat_observations`).
    """
    check_device(config.device)
    check_flat_observations(config.env)
    keep_freed_memory()  # as rtrl train does; SB3, in this process, gains alike
    threads = torch.get_num_threads()
    if config.threads > 0:
        torch.set_num_threads(config.threads)
    load = os.getloadavg()[0]
    try:
        results = {name: Result(name) for name in config.agents}
        with tempfile.TemporaryDirectory(prefix="rtrl-bench-") as scratch:
            for repeat in range(config.repeats):
                for name in config.agents:
                    rate = train_rate(name, config, Path(scratch) / f"{name}-{repeat}")
                    results[name].steps_per_s.append(rate)
                    echo(f"repeat {repeat + 1}/{config.repeats}: {name:9s} {rate:8.1f} steps/s")
        measure_updates(results, config, echo)
        sync = device_sync(config.device)  # an accelerator's peak needs bigger matrices
        peak = matmul_peak_gflops(2048 if sync is None else 4096, sync=sync, device=config.device)
    finally:
        torch.set_num_threads(threads)
    rows = table(results.values(), peak)
    used = config.threads or threads
    echo(format_table(rows, config, peak, load, used))
    if config.csv is not None:
        write_csv(rows, config.csv)
    return rows


def train_rate(name: str, config: BenchConfig, run_dir: Path) -> float:
    """Env steps/s of one training run after the warm-up."""
    if name == "sb3":
        return sb3_rate(config)
    return rtrl_rate(name, config, run_dir)


def timed_total(config: BenchConfig) -> tuple[int, int]:
    """``(clock start step, total steps)`` of one training run."""
    begin = config.start_training + min(WARMUP_UPDATES, config.steps)
    return begin, begin + config.steps


def rtrl_rate(agent: str, config: BenchConfig, run_dir: Path) -> float:
    """Steps/s of ``rtrl.training.loop.train`` read from its metrics.csv windows."""
    begin, total = timed_total(config)
    window = int(np.gcd.reduce([config.start_training, begin, total]))
    train_config = TrainConfig(
        steps=total,
        start_training=config.start_training,
        buffer_capacity=total,
        eval_every=total,
        eval_episodes=1,
        log_every=window,
        checkpoint_every=10 * total,
        out=str(run_dir),
        progress=False,
        device=config.device,
    )
    name, agent_config = rtrl_agent_config(agent)
    env = EnvConfig(id=config.env, real_time=config.real_time or name == "rtac")
    spec = RunSpec(name, env, agent_config, train_config)
    train(spec)
    seconds = 0.0
    with open(RunDir(spec.run_dir).metrics, newline="") as file:
        for row in csv.DictReader(file):
            if row["phase"] == "train" and int(row["step"]) > begin:
                seconds += window / float(row["time_steps_per_s"])
    return config.steps / seconds


def rtrl_agent_config(contestant: str) -> tuple[str, Any]:
    """``("sac" | "rtac", its default config)``, with ``bf16=True`` for ``*-bf16``."""
    name, _, variant = contestant.partition("-")
    return name, AGENTS[name][1](bf16=variant == "bf16")


def sb3_model(config: BenchConfig, buffer_size: int) -> Any:
    """Stable-Baselines3 SAC pinned to the paper's settings (fixed α = 0.2, CPU)."""
    import gymnasium as gym
    from stable_baselines3 import SAC

    return SAC(
        "MlpPolicy",
        gym.make(config.env),
        ent_coef=0.2,
        learning_starts=config.start_training,
        batch_size=256,
        train_freq=1,
        gradient_steps=1,
        buffer_size=buffer_size,
        policy_kwargs={"net_arch": [256, 256]},
        device="cpu",
        seed=0,
    )


def sb3_rate(config: BenchConfig) -> float:
    """Steps/s of SB3 ``SAC.learn`` from the clock start step to its end."""
    from stable_baselines3.common.callbacks import BaseCallback

    begin, total = timed_total(config)

    class Clock(BaseCallback):
        started = 0.0

        def _on_step(self) -> bool:
            if self.num_timesteps == begin:
                Clock.started = time.perf_counter()
            return True

    model = sb3_model(config, total)
    model.learn(total_timesteps=total, callback=Clock())
    return config.steps / (time.perf_counter() - Clock.started)


def make_model(name: str, config: BenchConfig) -> Any:
    """A fresh rtrl agent, or an SB3 model with enough random transitions to train on."""
    if name == "sb3":
        model = sb3_model(config, 1_000)
        model.learning_starts = 10**9  # collect data only
        model.learn(total_timesteps=300)
        return model
    agent, agent_config = rtrl_agent_config(name)
    env = make_env(EnvConfig(id=config.env, real_time=config.real_time or agent == "rtac"))
    return AGENTS[agent][0].from_env(agent_config, env, device=config.device)


def check_flat_observations(env_id: str) -> None:
    """``ValueError`` for an env whose real-time observation is a dict (images, conv
    networks): the bench and its SB3 contestant measure flat observations only."""
    env = make_env(EnvConfig(id=env_id))
    try:
        if isinstance(env.observation_space, spaces.Dict):
            raise ValueError(
                f"rtrl bench compares training on flat observations; {env_id!r} has images "
                "(conv networks): measure them with python benchmarks/driving.py"
            )
    finally:
        env.close()


def device_update_call(model: Any) -> Callable[[], Any]:
    """:func:`update_call`, with the fixed batch on an rtrl agent's device."""
    device = getattr(model, "device", None)
    if not hasattr(model, "update") or device is None or device.type == "cpu":
        return update_call(model)
    batch = random_batch(model.obs_dim, model.action_dim, model.config.batch_size, device)
    return lambda: model.update(batch)


def device_sync(device: str) -> Callable[[], None] | None:
    """What waits for ``device``'s queued kernels (``None`` on the CPU)."""
    return torch.cuda.synchronize if torch.device(device).type == "cuda" else None


def measure_updates(
    results: dict[str, Result], config: BenchConfig, echo: Callable[[str], None]
) -> None:
    """ms/update (interleaved rounds), FLOPs per update and acting latencies."""
    models = {name: make_model(name, config) for name in results}
    calls = {name: device_update_call(model) for name, model in models.items()}
    for call in calls.values():
        for _ in range(min(20, config.updates)):
            call()
    times = interleaved(calls, config.updates, rounds=5, sync=device_sync(config.device))
    for name, model in models.items():
        results[name].ms_per_update = 1e3 * statistics.median(times[name])
        results[name].gflop_per_update = count_flops(calls[name]) / 1e9
        results[name].latency_us = act_latencies(model, config.acts)
        echo(f"{name:9s} {results[name].ms_per_update:.2f} ms/update")


def table(results: Iterable[Result], peak_gflops: float) -> list[dict[str, Any]]:
    """The printed/CSV rows: medians, ratio to SB3, floor fraction, latencies."""
    results = list(results)
    base = next((statistics.median(r.steps_per_s) for r in results if r.agent == "sb3"), None)
    rows = []
    for r in results:
        rate = statistics.median(r.steps_per_s)
        floor_ms = 1e3 * r.gflop_per_update / peak_gflops
        row: dict[str, Any] = {
            "agent": r.agent,
            "steps_per_s": round(rate, 1),
            "runs": " ".join(f"{x:.1f}" for x in r.steps_per_s),
            "ratio_to_sb3": round(rate / base, 2) if base else float("nan"),
            "ms_per_update": round(r.ms_per_update, 2),
            "gflop_per_update": round(r.gflop_per_update, 3),
            "floor_ms": round(floor_ms, 2),
            "floor_fraction": round(floor_ms / r.ms_per_update, 2),
        }
        for path, (median, p99) in r.latency_us.items():
            row[f"{path}_us_median"], row[f"{path}_us_p99"] = round(median, 1), round(p99, 1)
        rows.append(row)
    return rows


def format_table(
    rows: list[dict[str, Any]],
    config: BenchConfig,
    peak_gflops: float,
    load: float,
    threads: int,
) -> str:
    """The results as a fixed-width text table with a header naming machine and settings."""

    header = (
        f"{config.env}, {config.steps} timed steps x {config.repeats} repeats after "
        f"{config.start_training} warm-up steps; rtrl on {config.device}; "
        f"torch {torch.__version__}, "
        f"{threads} threads, {os.cpu_count()} cores "
        f"({describe_cpu()}); fp32 matmul peak "
        f"{peak_gflops:.0f} GFLOP/s; load average before the bench {load:.2f}"
    )
    columns = [
        ("agent", "agent", "{}"),
        ("steps/s", "steps_per_s", "{:.1f}"),
        ("x SB3", "ratio_to_sb3", "{:.2f}"),
        ("ms/upd", "ms_per_update", "{:.2f}"),
        ("GFLOP", "gflop_per_update", "{:.3f}"),
        ("floor", "floor_fraction", "{:.2f}"),
        ("act µs", "act_us_median", "{:.1f}"),
        ("p99", "act_us_p99", "{:.1f}"),
        ("stoch", "act_stochastic_us_median", "{:.1f}"),
        ("p99", "act_stochastic_us_p99", "{:.1f}"),
        ("numpy", "numpy_us_median", "{:.1f}"),
        ("p99", "numpy_us_p99", "{:.1f}"),
        ("np stoch", "numpy_stochastic_us_median", "{:.1f}"),
        ("p99", "numpy_stochastic_us_p99", "{:.1f}"),
    ]
    lines = [header, " ".join(f"{title:>9s}" for title, _, _ in columns)]
    if load > 0.6 * (os.cpu_count() or 1):
        lines.insert(1, "warning: other processes keep the cores busy; timings are unreliable")
    for row in rows:
        cells = [fmt.format(row[key]) if key in row else "-" for _, key, fmt in columns]
        lines.append(" ".join(f"{cell:>9s}" for cell in cells))
    lines.append(
        "floor = fp32 FLOP-floor time / measured update time; runs (steps/s): "
        + "; ".join(f"{row['agent']} {row['runs']}" for row in rows)
    )
    return "\n".join(lines)


def write_csv(rows: list[dict[str, Any]], path: str) -> None:
    """The table rows as CSV (every column any row has)."""
    names = list(dict.fromkeys(key for row in rows for key in row))
    with open(path, "w", newline="") as file:
        writer = csv.DictWriter(file, fieldnames=names)
        writer.writeheader()
        writer.writerows(rows)
