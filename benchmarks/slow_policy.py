"""A deliberately slow policy on the wall clock: is every late step detected and handled by
the late rule, and does the self-moving world keep ticking?

Pendulum-v1 ticks every ``--dt`` on its own; the policy sleeps ``--compute-ms`` (one value,
or several drawn in turn) before returning a fixed action. For each step the script checks
from the loop's own records that

- an on-time step's decision took at most ``dt`` (it started at the boundary it was
  offered at and was done by the next);
- a late step sends what the rule says (``repeat``: the previous applied action; ``safe``:
  the safe action), an on-time step the decision;
- the world ticked ``elapsed / dt`` times (within 1 %).

    python benchmarks/slow_policy.py [--dt 0.02] [--steps 300] [--compute-ms 30 15 25]
"""

from __future__ import annotations

import argparse
import itertools
import time

import numpy as np

from rtrl.envs import EnvConfig, make_env
from rtrl.realtime.loop import LoopConfig, RealTimeLoop
from rtrl.realtime.session import build_loop


def run(rule: str, dt: float, steps: int, compute_ms: list[float]) -> dict[str, object]:
    env = make_env(EnvConfig("Pendulum-v1", real_time=False, max_episode_steps=10 * steps))
    durations = itertools.cycle(compute_ms)
    counter = itertools.count()

    def policy(x: np.ndarray) -> np.ndarray:
        i = next(counter)
        time.sleep(next(durations) / 1000)
        return np.array([0.8 if i % 2 else -0.8], np.float32)

    safe = np.array([0.1], np.float32)
    loop: RealTimeLoop = build_loop(
        env, policy, LoopConfig(dt=dt, late=rule, safe_action=safe), "wall", "moving"
    )
    late = wrong = mismatched = 0
    previous = loop.initial_action
    started = loop.clock.now()
    n = 0
    for step in loop.episode(0):
        late += not step.on_time
        if step.on_time:  # a decision: +-0.8, never the safe action
            wrong += not np.allclose(np.abs(step.action), 0.8)
        else:
            wrong += not np.allclose(step.action, previous if rule == "repeat" else safe)
        if step.on_time and step.timing.compute_s > dt + 1e-3:
            mismatched += 1  # an on-time decision that took longer than a step
        previous, n = step.action, n + 1
        if n >= steps:
            break
    elapsed = loop.clock.now() - started
    ticks = loop.world.ticks  # type: ignore[attr-defined]
    loop.actor.close()
    loop.world.close()
    return {
        "rule": rule,
        "compute_ms": "/".join(f"{c:g}" for c in compute_ms),
        "steps": n,
        "late": late,
        "late_rule_wrong": wrong,
        "on_time_but_slow": mismatched,
        "ticks": ticks,
        "elapsed_over_dt": round(elapsed / dt, 1),
        "overruns": loop.world.overruns,  # type: ignore[attr-defined]
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--dt", type=float, default=0.02)
    parser.add_argument("--steps", type=int, default=300)
    parser.add_argument("--compute-ms", type=float, nargs="+", default=None)
    args = parser.parse_args()
    cases = [args.compute_ms] if args.compute_ms else [[30.0], [15.0], [15.0, 25.0, 35.0]]
    print("| rule | compute ms | steps | late | late rule wrong | on time but > dt | ticks | "
          "elapsed / dt | overruns |")  # fmt: skip
    print("|---" * 9 + "|")
    for compute in cases:
        for rule in ("repeat", "safe"):
            r = run(rule, args.dt, args.steps, compute)
            print("| " + " | ".join(str(v) for v in r.values()) + " |", flush=True)


if __name__ == "__main__":
    main()
