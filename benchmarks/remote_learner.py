"""The learner on another node vs the local process learner, side by side (issue 25, part 3).

Starts a two-node Ray cluster on this machine (Ray's test cluster: a "robot" head node and
a "gpu" node, one CPU each; custom resources stand in for the two machines), then for each
seed trains RTAC on Pendulum-v1 while acting at ``--dt 0.05`` twice *at the same time*:
once with ``--learner ray --learner-resources gpu=1`` (the actor on the gpu node) and once
with the default process learner, so that both see the same load. Then writes the table
and the figure with ``benchmarks/live_report.py``, and the snapshot staleness of the Ray
runs. Stop background work first; the runs take ``steps * dt`` seconds per seed.

    python benchmarks/remote_learner.py OUT_DIR [--seeds 0 1 2] [--steps 10000]
"""

from __future__ import annotations

import argparse
import csv
import inspect
import os
import statistics
import subprocess
import sys
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]
RTRL = [sys.executable, "-m", "rtrl"]


def cluster() -> Any:
    from ray.cluster_utils import Cluster

    options: dict[str, Any] = {}
    if "enable_token_auth" in inspect.signature(Cluster).parameters:
        options["enable_token_auth"] = False
    made = Cluster(**options)
    made.add_node(num_cpus=1, resources={"robot": 1})
    made.add_node(num_cpus=1, resources={"gpu": 1})
    return made


def command(seed: int, steps: int, out: Path, learner: list[str]) -> list[str]:
    return [
        *RTRL, "train", "rtac", "--env", "Pendulum-v1", "--clock", "wall", "--dt", "0.05",
        "--steps", str(steps), "--start-training", "1000", "--eval-every", "1000",
        "--seed", str(seed), "--no-progress", "--out", str(out), *learner,
    ]  # fmt: skip


def staleness(run: Path) -> dict[str, float]:
    with (run / "metrics.csv").open() as handle:
        rows = [r for r in csv.DictReader(handle) if r["phase"] == "train"]
    ages = [float(r["time_snapshot_age_s"]) for r in rows if r.get("time_snapshot_age_s")]
    behind = [float(r["time_snapshot_behind"]) for r in rows if r.get("time_snapshot_behind")]
    worst = [float(r["time_snapshot_age_max_s"]) for r in rows if r.get("time_snapshot_age_max_s")]
    return {
        "age_median_s": statistics.median(ages),
        "age_max_s": max(worst),
        "behind_mean": statistics.fmean(behind),
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("out", type=Path)
    parser.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    parser.add_argument("--steps", type=int, default=10_000)
    args = parser.parse_args()
    args.out.mkdir(parents=True, exist_ok=True)
    env = {**os.environ, "OMP_NUM_THREADS": "1", "MKL_NUM_THREADS": "1"}
    env["RAY_AUTH_MODE"] = "disabled"  # the test cluster has no token
    nodes = cluster()
    try:
        ray_flags = ["--learner", "ray", "--ray-address", nodes.address]
        ray_flags += ["--learner-resources", "gpu=1"]
        for seed in args.seeds:
            runs = [
                (args.out / f"ray-s{seed}", ray_flags),
                (args.out / f"proc-s{seed}", ["--learner", "process"]),
            ]
            started = []
            for out, flags in runs:
                log = (args.out / f"{out.name}.log").open("w")
                cmd = command(seed, args.steps, out, flags)
                started.append(subprocess.Popen(cmd, stdout=log, stderr=subprocess.STDOUT, env=env))
            codes = [p.wait() for p in started]
            print(f"seed {seed}: exit codes {codes}", flush=True)
    finally:
        nodes.shutdown()
    groups = [
        f"{label}=" + ",".join(str(args.out / f"{prefix}-s{s}") for s in args.seeds)
        for label, prefix in (("learner on the gpu node (Ray)", "ray"), ("process learner", "proc"))
    ]
    md, png = args.out / "remote-learner.md", args.out / "remote-learner.png"
    title = "--title=RTAC on Pendulum-v1 at 50 ms: the learner on another node vs a process"
    report = [sys.executable, str(ROOT / "benchmarks/live_report.py"), title, str(md), str(png)]
    subprocess.run([*report, *groups], check=True)
    lines = ["", "| Ray run | snapshot age median s | largest s | versions behind, mean |"]
    lines.append("|---|---|---|---|")
    for s in args.seeds:
        stale = staleness(args.out / f"ray-s{s}")
        lines.append(
            f"| ray-s{s} | {stale['age_median_s']:.3f} | {stale['age_max_s']:.3f} | "
            f"{stale['behind_mean']:.2f} |"
        )
    with md.open("a") as handle:
        handle.write("\n".join(lines) + "\n")
    print("\n".join(lines))


if __name__ == "__main__":
    main()
