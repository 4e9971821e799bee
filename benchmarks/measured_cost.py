"""What ``paper-all`` costs on this machine, from the rates that finished sweeps measured.

For every finished run of the given sweep folders (committed ones under docs/results/ do),
the training rate is the env steps/s from ``start_training`` to the last train row of its
``metrics.csv`` (updates, acting and its evaluations included: what a sweep run really
costs per step). Per env × agent the median of those rates replaces the one-thread table
of ``rtrl sweep --dry-run`` (:mod:`rtrl.experiments.sweep_cost_table`); envs not measured
keep the table's rate scaled by the median ratio measured / table. It prints both
estimates of ``paper-all`` in CPU-hours and the wall time on clusters of ``N`` nodes ×
``--cores`` one-thread workers (longest runs first onto the least loaded worker).

    .venv/bin/python benchmarks/measured_cost.py docs/results/mujoco docs/results/pendulum \\
        --nodes 1 4 16 --cores 32
"""

from __future__ import annotations

import argparse
import csv
import heapq
import json
import statistics
import sys
from pathlib import Path

from rtrl.experiments.sweep_cost import evaluation_steps
from rtrl.experiments.sweep_cost_table import ACT_STEPS_PER_S, STEPS_PER_S
from rtrl.experiments.sweep_presets import SWEEP_PRESETS


def run_rate(run: Path) -> tuple[str, str, float] | None:
    """``(env, agent, steps/s after start_training)`` of a finished run, else None."""
    if not (run / "finished.json").is_file():
        return None
    config = json.loads((run / "config.json").read_text())
    start = int(config["train"]["start_training"])
    with (run / "metrics.csv").open(newline="") as handle:
        rows = [r for r in csv.DictReader(handle) if r["phase"] == "train"]
    at_start = [r for r in rows if int(r["step"]) == start]
    if not at_start or int(rows[-1]["step"]) <= start:
        return None
    seconds = float(rows[-1]["time_elapsed_s"]) - float(at_start[0]["time_elapsed_s"])
    steps = int(rows[-1]["step"]) - start
    return config["env"]["id"], config["agent"], steps / seconds


def makespan(hours: list[float], workers: int) -> float:
    """Hours until the last run ends: longest first, each onto the least loaded worker."""
    loads = [0.0] * workers
    for h in sorted(hours, reverse=True):
        heapq.heapreplace(loads, loads[0] + h)
    return max(loads)


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("sweeps", type=Path, nargs="+")
    parser.add_argument("--nodes", type=int, nargs="+", default=[1, 4, 16])
    parser.add_argument("--cores", type=int, default=32, help="one-thread workers per node")
    args = parser.parse_args()
    measured: dict[tuple[str, str], list[float]] = {}
    seen: set[bytes] = set()  # a run copied into two result folders counts once
    for sweep in args.sweeps:
        for run in sorted(sweep.glob("*/*/s*")):
            metrics = (run / "metrics.csv").read_bytes() if (run / "metrics.csv").is_file() else b""
            if metrics in seen:
                continue
            seen.add(metrics)
            found = run_rate(run)
            if found:
                measured.setdefault(found[:2], []).append(found[2])
    rates = {key: statistics.median(values) for key, values in measured.items()}
    ratios = [rates[k] / STEPS_PER_S[k] for k in rates if k in STEPS_PER_S]
    ratio = statistics.median(ratios) if ratios else 1.0
    print("| env | agent | runs | measured steps/s (median) | table steps/s | ratio |")
    print("|---|---|---|---|---|---|")
    for (env, agent), values in sorted(measured.items()):
        table = STEPS_PER_S.get((env, agent))
        cells = f"{table:.1f} | {rates[env, agent] / table:.2f}" if table else "— | —"
        print(f"| {env} | {agent} | {len(values)} | {rates[env, agent]:.1f} | {cells} |")
    runs = SWEEP_PRESETS["paper-all"].runs(Path("paper-all"))
    estimates = {}
    for name, rate_of in (
        ("table (rtrl sweep --dry-run)", lambda key: STEPS_PER_S[key]),
        (
            f"measured here (others × {ratio:.2f})",
            lambda key: rates.get(key, STEPS_PER_S[key] * ratio),
        ),
    ):
        hours = []
        for run in runs:
            key, train = (run.spec.env.id, run.spec.agent), run.spec.train
            seconds = train.steps / rate_of(key)
            seconds += evaluation_steps(train) / ACT_STEPS_PER_S[run.spec.env.id]
            hours.append(seconds / 3600)
        estimates[name] = hours
    print(f"\npaper-all: {len(runs)} runs of {runs[0].spec.train.steps:,} steps")
    print(
        "| rates | CPU-hours | longest run (h) | "
        + " | ".join(f"{n} node{'s' * (n > 1)} × {args.cores}" for n in args.nodes)
        + " |"
    )
    print("|---|---|---|" + "---|" * len(args.nodes))
    for name, hours in estimates.items():
        walls = " | ".join(f"{makespan(hours, n * args.cores):.1f} h" for n in args.nodes)
        print(f"| {name} | {sum(hours):,.0f} | {max(hours):.1f} | {walls} |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
