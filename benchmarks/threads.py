"""The default thread choice against every fixed one, idle and next to busy neighbours.

Runs ``rtrl train sac --env HalfCheetah-v5 --steps 13000`` (10 000 warm-up steps, then
3 000 steps with one update each) with ``--threads 0`` (the tuned default) and with every
fixed count 1 … cores, interleaved, ``--repeats`` times, in three scenarios:

- ``idle``: nothing else runs;
- ``before``: two ``rtrl train sac --threads 1`` neighbours started 60 s before the first
  measured run (they keep running through the scenario);
- ``after``: the two neighbours start 30 s (``--after-delay``) after each measured run
  starts, and stop with it.

The time of a run is the wall-clock time of its 3 000 update steps (``time_elapsed_s`` at
step 13 000 minus at 10 000 in ``metrics.csv``). A run slower than ``--limit-factor`` × the
fastest run of its scenario so far (and at least ``--min-limit`` s) is stopped and recorded
as censored (``>=``): it is not the best setting. Writes one CSV row per run and prints a
Markdown table of medians with the ratio default / best fixed.

    .venv/bin/python benchmarks/threads.py --csv docs/threads-halfcheetah.csv
"""

from __future__ import annotations

import argparse
import csv
import os
import shutil
import statistics
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

RTRL = [sys.executable, "-m", "rtrl"]
COMMON = ["--env", "HalfCheetah-v5", "--eval-every", "100000", "--eval-episodes", "1"]


def neighbours(folder: Path) -> list[subprocess.Popen[bytes]]:
    """Two CPU-bound ``rtrl train --threads 1`` runs (they never finish on their own)."""
    processes = []
    for i in range(2):
        command = [*RTRL, "train", "sac", *COMMON, "--threads", "1", "--steps", "1000000"]
        command += ["--no-progress", "--out", str(folder / f"neighbour-{i}")]
        processes.append(
            subprocess.Popen(command, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        )
    return processes


def stop(processes: list[subprocess.Popen[bytes]]) -> None:
    for process in processes:
        process.kill()
        process.wait()


def update_phase_seconds(metrics: Path) -> float:
    with open(metrics, newline="") as handle:
        rows = {r["step"]: r for r in csv.DictReader(handle) if r["phase"] == "train"}
    return float(rows["13000"]["time_elapsed_s"]) - float(rows["10000"]["time_elapsed_s"])


def measure(
    folder: Path, threads: int, scenario: str, limit: float, delay: float = 30.0
) -> tuple[float, bool]:
    """Seconds of the update phase of one run, and whether it was stopped at ``limit``."""
    out = folder / "measured"
    shutil.rmtree(out, ignore_errors=True)
    started: list[subprocess.Popen[bytes]] = []
    timer = None
    if scenario == "after":
        timer = threading.Timer(delay, lambda: started.extend(neighbours(folder)))
        timer.start()
    command = [*RTRL, "train", "sac", *COMMON, "--threads", str(threads), "--steps", "13000",
               "--log-every", "1000", "--checkpoint-every", "100000", "--no-progress",
               "--out", str(out)]  # fmt: skip
    start = time.monotonic()
    run = subprocess.Popen(command, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    censored = False
    try:
        run.wait(timeout=limit)
    except subprocess.TimeoutExpired:
        run.kill()
        run.wait()
        censored = True
    finally:
        if timer is not None:
            timer.cancel()
        stop(started)
    if censored:
        return time.monotonic() - start, True
    if run.returncode != 0:
        raise RuntimeError(f"{command} failed: {run.stderr.read().decode() if run.stderr else ''}")
    return update_phase_seconds(out / "metrics.csv"), False


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--scenarios", nargs="+", default=["idle", "before", "after"])
    parser.add_argument("--limit-factor", type=float, default=3.0)
    parser.add_argument("--min-limit", type=float, default=150.0)
    parser.add_argument("--csv", type=Path, default=None)
    parser.add_argument("--settings", type=int, nargs="+", default=None, help="[0 1 … cores]")
    parser.add_argument(
        "--after-delay", type=float, default=30.0, help="seconds before 'after' neighbours [30]"
    )
    args = parser.parse_args()
    cores = len(os.sched_getaffinity(0))
    settings = args.settings or [0, *range(1, cores + 1)]
    rows: list[dict[str, object]] = []
    with tempfile.TemporaryDirectory() as tmp:
        folder = Path(tmp)
        for scenario in args.scenarios:
            background = neighbours(folder) if scenario == "before" else []
            if background:
                time.sleep(60)
            fastest = float("inf")
            try:
                for repeat in range(args.repeats):
                    order = settings[repeat % len(settings) :] + settings[: repeat % len(settings)]
                    for threads in order:
                        limit = max(args.min_limit, args.limit_factor * fastest)
                        seconds, censored = measure(
                            folder, threads, scenario, limit, args.after_delay
                        )
                        if not censored:
                            fastest = min(fastest, seconds)
                        row = {
                            "scenario": scenario,
                            "repeat": repeat,
                            "threads": threads,
                            "update_phase_s": round(seconds, 2),
                            "censored": censored,
                        }
                        rows.append(row)
                        print(row, flush=True)
            finally:
                stop(background)
    if args.csv is not None:
        with open(args.csv, "w", newline="") as handle:
            writer = csv.DictWriter(handle, fieldnames=list(rows[0]))
            writer.writeheader()
            writer.writerows(rows)
    print_table(rows, settings)


def print_table(rows: list[dict[str, object]], settings: list[int]) -> None:
    names = {0: "default (0)", **{n: f"fixed {n}" for n in settings if n}}
    print("| scenario | " + " | ".join(names[s] for s in settings) + " | default / best fixed |")
    print("|---|" + "---|" * (len(settings) + 1))
    for scenario in dict.fromkeys(str(r["scenario"]) for r in rows):
        medians, cells = {}, []
        for threads in settings:
            mine = [r for r in rows if r["scenario"] == scenario and r["threads"] == threads]
            seconds = statistics.median(float(str(r["update_phase_s"])) for r in mine)
            censored = sum(bool(r["censored"]) for r in mine) > len(mine) // 2
            medians[threads] = float("inf") if censored else seconds
            cells.append(f"≥ {seconds:.1f} s" if censored else f"{seconds:.1f} s")
        best = min((medians[s] for s in settings if s), default=float("nan"))
        ratio = medians.get(0, float("nan")) / best
        print(f"| {scenario} | " + " | ".join(cells) + f" | {ratio:.2f} |")


if __name__ == "__main__":
    main()
