"""Thread or process for the learner beside the wall-clock loop? The loop's timing and the
learner's speed, side by side in one run.

The acting loop (Pendulum-v1 ticking every ``--dt`` on its own, the numpy policy of the
paper's RTAC, 2 x 256) runs ``--steps`` steps in each case, in interleaved rounds:

- ``alone``: no learner;
- ``thread-<ms>``: the learner (RTAC updates at full speed on a filled buffer, one torch
  thread) in a thread of the same process, with the interpreter's switch interval set to
  ``<ms>`` ms (CPython's default is 5 ms: how long a thread waiting for the GIL waits
  before it asks the holder to drop it);
- ``process``: the same updates in the process learner
  (:class:`rtrl.realtime.process_learner.ProcessLearner`): the buffer in shared memory, the
  snapshots through its shared block, read by the loop's policy as the live trainer's
  (the cores are shared, the GIL is not).
- ``process-<options>``, options joined by ``-``: ``every<n>`` publishes a snapshot every
  ``n`` updates; ``pin`` puts the child on the last core and the acting process on the
  others (``os.sched_setaffinity``); ``fifo<p>`` runs the loop's thread under
  ``SCHED_FIFO`` at priority ``p`` (``LoopConfig.rt_priority``: root, ``CAP_SYS_NICE`` or
  ``ulimit -r``); ``nice<n>`` runs the child at niceness ``n``. For example
  ``process-pin-fifo10``. ``alone-fifo10`` and
  ``thread-5-fifo10`` work too.

Per case: late steps, the median and p99 of |boundary error| and of the policy's compute
time, the mean period, and the learner's updates/s.

    python benchmarks/live_learner.py [--steps 1000] [--dt 0.02] [--rounds 2]
"""

from __future__ import annotations

import argparse
import os
import statistics
import sys
import time
from typing import Any

import numpy as np

from rtrl.agents import RTAC, RTACConfig
from rtrl.envs import EnvConfig, make_env
from rtrl.realtime.learner import Learner, Snapshot, SnapshotBoard, SnapshotPolicy
from rtrl.realtime.learners import make_learner
from rtrl.realtime.loop import LoopConfig
from rtrl.realtime.process_learner import ProcessLearner
from rtrl.realtime.session import build_loop
from rtrl.realtime.telemetry import Telemetry


def _option(case: str, name: str, default: int) -> int:
    """The number after ``-<name>`` in a case's name (``process-every4``: 4), or default."""
    for part in case.split("-")[1:]:
        if part.startswith(name) and part[len(name) :].isdigit():
            return int(part[len(name) :])
    return default


def filled_learner(kind: str, seed: int = 0, publish_every: int = 1) -> Learner | ProcessLearner:
    """An RTAC learner (``kind`` "thread" or "process") on a buffer of 5 000 random
    Pendulum RTMDP transitions."""
    env = make_env(EnvConfig("Pendulum-v1"))
    agent = RTAC.from_env(RTACConfig(), env, seed=seed)
    first = Snapshot(0, agent.numpy_policy(seed=seed))
    learner, note = make_learner(
        kind,
        agent,
        lambda cls: cls(env.observation_space, env.action_space, 5000, seed=seed),
        first,
        256,
        0,
        publish_every=publish_every,
        seed=seed,
    )
    if note is not None:
        print(note, flush=True)
    rng = np.random.default_rng(seed)
    obs_dim = env.observation_space.shape[0]
    for _ in range(5000):
        x, y = rng.normal(size=obs_dim), rng.normal(size=obs_dim)
        learner.buffer.add(x, rng.uniform(-1, 1, 1), float(rng.normal()), y, False, False)
    return learner


def run_case(case: str, steps: int, dt: float) -> dict[str, Any]:
    learner = None
    all_cores = os.sched_getaffinity(0)
    previous = sys.getswitchinterval()
    if case.startswith("thread"):
        sys.setswitchinterval(float(case.split("-")[1]) / 1000)
        learner = filled_learner("thread")
        learner.start(1)
    elif case.startswith("process"):
        learner = filled_learner("process", publish_every=_option(case, "every", 1))
        learner.start(1)
        while learner.updates == 0:  # started and updating
            learner.check()
            time.sleep(0.05)
        if "-nice" in case:  # the child at a lower priority than the acting process's threads
            os.setpriority(os.PRIO_PROCESS, learner._process.pid, _option(case, "nice", 10))
        if "-pin" in case:  # the child on the last core, this process on the others
            cores = sorted(os.sched_getaffinity(0))
            os.sched_setaffinity(learner._process.pid, cores[-1:])
            os.sched_setaffinity(0, cores[:-1])  # this thread; threads started later inherit
    if learner is None:
        untrained = RTAC.from_env(RTACConfig(), make_env(EnvConfig("Pendulum-v1")))
        board = SnapshotBoard(untrained.numpy_policy(seed=0))
    else:
        board = learner.board
    env = make_env(EnvConfig("Pendulum-v1", real_time=False))
    policy = SnapshotPolicy(board)
    priority = _option(case, "fifo", 0) or None  # the loop's thread, while an episode runs
    config = LoopConfig(dt=dt, rt_priority=priority)
    loop = build_loop(env, policy, config, "wall", "moving", version=policy.version)
    telemetry = Telemetry(None)
    updates0 = learner.updates if learner else 0
    started = time.perf_counter()
    done, episode = 0, 0
    try:
        while done < steps:
            for step in loop.episode(episode):
                telemetry.record(step)
                if learner is not None:
                    learner.check()  # as act_and_learn does after every step
                done += 1
                if done >= steps:
                    break
            telemetry.end_episode()
            episode += 1
    finally:
        wall = time.perf_counter() - started
        loop.actor.close()
        loop.world.close()
        updates = learner.updates - updates0 if learner else 0
        if learner is not None:
            learner.stop()
        if isinstance(learner, ProcessLearner):
            learner.buffer.close()
            learner.board.close()  # their shared blocks
        sys.setswitchinterval(previous)
        os.sched_setaffinity(0, all_cores)
    s = telemetry.summary()
    return {
        "case": case,
        "late": s["late_steps"],
        "err_med_ms": 1e3 * s["boundary_error"]["median"],
        "err_p99_ms": 1e3 * s["boundary_error"]["p99"],
        "err_max_ms": 1e3 * s["boundary_error"]["max"],
        "compute_p99_ms": 1e3 * s["compute_s"]["p99"],
        "period_mean_ms": 1e3 * s["period"]["mean"],
        "updates_per_s": updates / wall,
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=1000)
    parser.add_argument("--dt", type=float, default=0.02)
    parser.add_argument("--rounds", type=int, default=2)
    parser.add_argument(
        "--cases", nargs="+", default=["alone", "thread-5", "thread-1", "thread-0.2", "process"]
    )
    args = parser.parse_args()
    import torch

    torch.set_num_threads(1)
    results: dict[str, list[dict[str, Any]]] = {c: [] for c in args.cases}
    for _ in range(args.rounds):
        for case in args.cases:
            results[case].append(run_case(case, args.steps, args.dt))
            print(results[case][-1], flush=True)
    keys = [k for k in results[args.cases[0]][0] if k != "case"]
    print(f"\nmedians over {args.rounds} rounds of {args.steps} steps at dt {args.dt} s")
    print("| case | " + " | ".join(keys) + " |")
    print("|---" * (len(keys) + 1) + "|")
    for case, rows in results.items():
        cells = [f"{statistics.median(r[k] for r in rows):.3g}" for k in keys]
        print(f"| {case} | " + " | ".join(cells) + " |")


if __name__ == "__main__":
    main()
