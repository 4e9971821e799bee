"""Training steps/s per env × agent on this machine, for ``rtrl sweep --dry-run``'s estimate.

For each env and agent: a run of the paper's networks (256 × 256, batch 256) with one
update thread, ``--start-training 500``, ``--steps 2500``; its rate is the env steps/s of
the last train row (2 000 steps with one update each: the sweep's steady state). Writes the
table as Python to ``src/rtrl/experiments/sweep_cost_table.py`` (``--write``) or prints it.

    OMP_NUM_THREADS=1 .venv/bin/python benchmarks/sweep_cost.py [--write] [ENV ...]

Run it on an otherwise idle machine: the estimate is only as good as these rates.
"""

from __future__ import annotations

import csv
import platform
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ENVS = ["Hopper-v5", "Walker2d-v5", "HalfCheetah-v5", "Ant-v5", "Humanoid-v5", "Reacher-v5"]
AGENTS = ["sac", "rtac"]
TABLE = Path(__file__).parents[1] / "src" / "rtrl" / "experiments" / "sweep_cost_table.py"


def rate(env: str, agent: str, folder: Path) -> float:
    out = folder / f"{agent}-{env}"
    command = [
        sys.executable, "-m", "rtrl", "train", agent, "--env", env, "--threads", "1",
        "--start-training", "500", "--steps", "2500", "--log-every", "500",
        "--eval-every", "100000", "--eval-episodes", "1", "--checkpoint-every", "100000",
        "--no-progress", "--out", str(out),
    ]  # fmt: skip
    subprocess.run(command, check=True, capture_output=True)
    with open(out / "metrics.csv", newline="") as handle:
        rows = [row for row in csv.DictReader(handle) if row["phase"] == "train"]
    return float(rows[-1]["time_steps_per_s"])


def act_rate(env_id: str, steps: int = 3000) -> float:
    """Env steps/s of the deterministic policy alone (what an evaluation costs)."""
    from rtrl.agents import SAC, SACConfig
    from rtrl.envs import EnvConfig, make_env

    env = make_env(EnvConfig(id=env_id, real_time=True))
    agent = SAC.from_env(SACConfig(), env, device="cpu", seed=0)
    obs, _ = env.reset(seed=0)
    start = time.perf_counter()
    for _ in range(steps):
        obs, _, terminated, truncated, _ = env.step(agent.act(obs, deterministic=True))
        if terminated or truncated:
            obs, _ = env.reset()
    return steps / (time.perf_counter() - start)


def cpu_model() -> str:
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or "unknown CPU"


def main() -> None:
    write = "--write" in sys.argv
    envs = [arg for arg in sys.argv[1:] if not arg.startswith("--")] or ENVS
    rates: dict[tuple[str, str], float] = {}
    with tempfile.TemporaryDirectory() as folder:
        for env in envs:
            for agent in AGENTS:
                start = time.perf_counter()
                rates[env, agent] = rate(env, agent, Path(folder))
                took = time.perf_counter() - start
                print(f"{env:16} {agent:5} {rates[env, agent]:7.1f} steps/s ({took:.0f} s)")
    acting = {env: act_rate(env) for env in envs}
    lines = [
        '"""Measured training steps/s per (env, agent), one update thread, and acting steps/s',
        f"per env (written by benchmarks/sweep_cost.py on {cpu_model()},",
        f"{time.strftime('%Y-%m-%d')}).",
        '"""',
        "",
        "STEPS_PER_S: dict[tuple[str, str], float] = {",
        *(f"    ({env!r}, {agent!r}): {value:.1f}," for (env, agent), value in rates.items()),
        "}",
        "ACT_STEPS_PER_S: dict[str, float] = {",
        *(f"    {env!r}: {value:.1f}," for env, value in acting.items()),
        "}",
        f"MACHINE = {cpu_model()!r}",
        "",
    ]
    if write:
        TABLE.write_text("\n".join(lines))
        print(f"wrote {TABLE}")
    else:
        print("\n".join(lines))


if __name__ == "__main__":
    main()
