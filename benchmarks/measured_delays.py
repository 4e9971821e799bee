"""Delays measured on the wall clock: does ``⌊age/dt + 1/4⌋`` give the counted α, and what
does the link cost the loop?

Pendulum-v1 ticks every ``dt`` on its own for one episode of ``--steps`` steps. Cases:

- ``plain``: no link, the RTMDP observation (the baseline of the boundary error);
- ``link``: the world behind a ``DelayedLink`` with ``--delays`` on both channels, a fast
  policy: the measured α against the link's counted one (``info["link_age"]``), and the
  shares of α, κ, β;
- ``link+late``: the same with a policy that sleeps 0.5–1.5 × ``--slow-ms`` (uniformly;
  a share of its decisions miss their boundary at the default ``dt``: late steps, rule
  repeat), so the applied action ages and κ grows.

    python benchmarks/measured_delays.py [--dt 0.02] [--steps 2000] [--delays wifi]
        [--slow-ms 14] [--rt-priority auto|off|P] [--out DIR]

``--out DIR`` keeps each case's ``steps.csv``, ``summary.json`` and ``timing.png``.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path
from typing import Any

import numpy as np

from rtrl.envs import EnvConfig, make_env
from rtrl.realtime.loop import LoopConfig
from rtrl.realtime.plot import plot_timing
from rtrl.realtime.priority import resolve
from rtrl.realtime.session import build_loop, layout_bounds
from rtrl.realtime.telemetry import Telemetry
from rtrl.wrappers.delay_distributions import parse_delay_spec


def policy_of(ms: float) -> Any:
    rng = np.random.default_rng(0)

    def policy(x: Any) -> np.ndarray:
        if ms:
            time.sleep(rng.uniform(0.5, 1.5) * ms / 1000)
        return np.array([np.tanh(float(np.sum(x[:3])))], np.float32)

    return policy


def run(args: argparse.Namespace, case: str, folder: Path | None) -> dict[str, object]:
    env = make_env(EnvConfig("Pendulum-v1", real_time=False, max_episode_steps=args.steps))
    delay = parse_delay_spec(args.delays)
    link = None if case == "plain" else (delay, delay)
    priority, note = resolve(args.rt_priority, wall=True)
    if note:
        print(f"note: {note}")
    config = LoopConfig(
        dt=args.dt,
        rt_priority=priority,
        delays=layout_bounds(link),
    )
    ms = args.slow_ms if case == "link+late" else 0.0
    loop = build_loop(env, policy_of(ms), config, "wall", "moving", link=link)
    telemetry = Telemetry(folder)
    agree = total = 0
    try:
        for step in loop.episode(seed=0):
            telemetry.record(step)
            if step.delays is not None:
                total += 1
                agree += step.delays.alpha == step.info["link_age"]
    finally:
        loop.actor.close()
        loop.world.close()
        telemetry.close()
    if folder is not None:
        plot_timing(folder)
    s = telemetry.summary()

    def shares(name: str) -> str:
        counts = s["delays"][name]
        n = sum(counts.values())
        return " ".join(f"{k}:{100 * v / n:.0f}" for k, v in counts.items()) if n else ""

    kappa = s["delays"]["kappa"]
    n = sum(kappa.values())
    return {
        "case": case,
        "steps": s["steps"],
        "late %": round(100 * s["late_share"], 2),
        "p99 abs boundary error ms": round(1e3 * s["boundary_error"]["p99"], 3),
        "α measured = counted %": round(100 * agree / total, 2) if total else "",
        "α shares %": shares("alpha"),
        "κ shares %": shares("kappa"),
        "mean κ": round(sum(k * v for k, v in kappa.items()) / n, 3) if n else "",
        "clipped": loop.augment.clipped if link is not None else "",  # type: ignore[attr-defined]
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--dt", type=float, default=0.02)
    parser.add_argument("--steps", type=int, default=2000)
    parser.add_argument("--delays", default="wifi")
    parser.add_argument("--slow-ms", type=float, default=14.0)
    parser.add_argument("--cases", nargs="+", default=["plain", "link", "link+late"])
    parser.add_argument("--rt-priority", default="auto")
    parser.add_argument("--out", type=Path, default=None)
    args = parser.parse_args()
    rows = []
    for case in args.cases:
        folder = None if args.out is None else args.out / case.replace("+", "-")
        rows.append(run(args, case, folder))
        print(json.dumps(rows[-1], ensure_ascii=False), flush=True)
    print("| " + " | ".join(rows[0]) + " |")
    print("|---" * len(rows[0]) + "|")
    for row in rows:
        print("| " + " | ".join(str(v) for v in row.values()) + " |")


if __name__ == "__main__":
    main()
