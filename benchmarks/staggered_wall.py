"""Staggered workers on the wall clock: a sleep-bound policy of 70 ms at ``dt`` = 20 ms.

Pendulum-v1 ticks every ``dt`` on its own for one episode of ``--steps`` steps (no episode
end in between, so the pipeline fills once); the policy sleeps ``--compute-ms`` (a stand-in
for a GPU or a remote service: the thread waits, the core is free) and returns a fixed
action. For each worker setting the loop's own telemetry gives the inaction share (late
steps after the first decision landed), the p99 of |boundary error|, the action age in
steps and ms, and the jitter of the interval between new actions.

    python benchmarks/staggered_wall.py [--dt 0.02] [--compute-ms 70] [--steps 2000]
        [--workers 1 auto] [--rt-priority auto|off|P] [--out DIR]
        [--busy [--processes]]

``--busy`` makes the policy CPU-bound instead (it computes for ``--compute-ms`` holding the
GIL, as a Python policy does); ``--processes`` runs each worker's computation in a process
of its own (``rtrl run --inference-processes``).

``--out DIR`` keeps each case's ``steps.csv``, ``summary.json`` and ``timing.png`` under
``DIR/<workers>/``.
"""

from __future__ import annotations

import argparse
import functools
import json
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from rtrl.envs import EnvConfig, make_env
from rtrl.realtime.loop import LoopConfig
from rtrl.realtime.plot import plot_timing
from rtrl.realtime.priority import resolve
from rtrl.realtime.session import build_loop, run_episodes
from rtrl.realtime.staggered import parse_workers
from rtrl.realtime.telemetry import Telemetry

ACTION = np.array([0.3], np.float32)


def sleeping(ms: float, index: int = 0) -> Callable[[Any], np.ndarray]:
    """A policy that waits ``ms`` (a GPU, a service): the core and the GIL are free."""

    def policy(x: Any) -> np.ndarray:
        time.sleep(ms / 1000)
        return ACTION

    return policy


def busy(ms: float, index: int = 0) -> Callable[[Any], np.ndarray]:
    """A policy that computes for ``ms`` of its thread's CPU time, holding the GIL."""

    def policy(x: Any) -> np.ndarray:
        end = time.thread_time() + ms / 1000
        total = 0.0
        while time.thread_time() < end:
            total += sum(range(200))
        return ACTION

    return policy


def run(args: argparse.Namespace, workers: str, folder: Path | None) -> dict[str, object]:
    env = make_env(EnvConfig("Pendulum-v1", real_time=False, max_episode_steps=args.steps))
    make = busy if args.busy else sleeping
    policy = make(args.compute_ms)
    factory = functools.partial(make, args.compute_ms) if args.processes else None

    priority, note = resolve(args.rt_priority, wall=True)
    if note:
        print(f"note: {note}")
    pool = parse_workers(workers)
    config = LoopConfig(dt=args.dt, rt_priority=priority)
    loop = build_loop(
        env, policy, config, "wall", "moving", inference_workers=pool, policy_factory=factory
    )
    telemetry = Telemetry(folder)
    run_episodes(loop, 1, [0], telemetry)
    if folder is not None:
        plot_timing(folder)
    s = telemetry.summary()
    limit = loop.actor.count.limit()  # type: ignore[attr-defined]
    interval = s["action_interval"]
    return {
        "workers": f"{workers} ({limit})" if workers == "auto" else workers,
        "steps": s["steps"],
        "ramp": s["ramp_steps"],
        "inaction %": round(100 * s["inaction_share"], 2),
        "inaction incl. ramp %": round(100 * s["late_share"], 2),
        "p99 abs boundary error ms": round(1e3 * s["boundary_error"]["p99"], 3),
        "max abs boundary error ms": round(1e3 * s["boundary_error"]["max"], 3),
        "action age steps (median, max)": (
            f"{s['action_age_steps']['median']:.0f}, {s['action_age_steps']['max']:.0f}"
        ),
        "action age ms (median)": round(1e3 * s["action_age_s"]["median"], 2),
        "interval ms (median, p99)": (
            f"{1e3 * interval['median']:.2f}, {1e3 * interval['p99']:.2f}"
        ),
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--dt", type=float, default=0.02)
    parser.add_argument("--compute-ms", type=float, default=70.0)
    parser.add_argument("--steps", type=int, default=2000)
    parser.add_argument("--workers", nargs="+", default=["1", "auto"])
    parser.add_argument("--rt-priority", default="auto")
    parser.add_argument("--out", type=Path, default=None)
    parser.add_argument("--busy", action="store_true", help="a CPU-bound policy")
    parser.add_argument("--processes", action="store_true", help="workers in processes")
    args = parser.parse_args()
    rows = []
    for workers in args.workers:
        folder = None if args.out is None else args.out / workers
        rows.append(run(args, workers, folder))
        print(json.dumps(rows[-1]), flush=True)
    print("| " + " | ".join(rows[0]) + " |")
    print("|---" * len(rows[0]) + "|")
    for row in rows:
        print("| " + " | ".join(str(v) for v in row.values()) + " |")


if __name__ == "__main__":
    main()
