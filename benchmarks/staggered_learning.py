"""Does staggering a slow policy help it learn? RTAC on Pendulum-v1 on the virtual clock,
each decision taking 2.9 steps (145 ms at dt 50 ms), with one worker against ``auto``
staggered workers (3), 3 seeds × 20 000 steps each (the ``pendulum-20k`` preset).

Every run trains with ``rtrl train rtac --clock virtual``; then ``rtrl run`` drives its
final policy on the same clock, compute time and workers for 10 episodes: that return (what
the slow policy achieves where it acts) is the verdict's metric. The runs' evaluation rows
are not: they evaluate on the stepped RealTimeMDP, where a decision takes no time. The
verdict is the report's Welch test (``rtrl.experiments.claims.welch``, one-sided, p < 0.05)
on the 3 + 3 final returns, and the same on the area under the acting-return curve.

    python benchmarks/staggered_learning.py --out runs/staggered [--jobs 2] [--seeds 0 1 2]
        [--markdown docs/results/realtime/staggered-learning.md]

Writes ``OUT/<setting>/s<seed>/`` run folders, ``OUT/results.json``, a figure
``OUT/staggered-learning.png`` (acting returns per step, mean and 95 % CI over seeds) and
the Markdown table. Resumes: a finished run is not trained again.
"""

from __future__ import annotations

import argparse
import csv
import json
import os
import subprocess
import sys
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import numpy as np

SETTINGS = {"one-worker": "1", "staggered": "auto"}
CLOCK = ["--clock", "virtual", "--dt", "0.05", "--compute-ms", "145"]
RTRL = [sys.executable, "-m", "rtrl"]


def train(folder: Path, workers: str, seed: int) -> None:
    env = {**os.environ, "OMP_NUM_THREADS": "1", "MKL_NUM_THREADS": "1"}
    command = [*RTRL, "train", "rtac", "--preset", "pendulum-20k", *CLOCK]
    command += ["--inference-workers", workers, "--seed", str(seed), "--out", str(folder)]
    done = subprocess.run(command, env=env, capture_output=True, text=True)
    if done.returncode != 0:
        raise RuntimeError(f"{folder}: {done.stderr.strip().splitlines()[-1:]}")


def on_clock(folder: Path, workers: str) -> list[float]:
    command = [*RTRL, "run", str(folder), *CLOCK[2:], "--clock", "virtual"]
    command += ["--inference-workers", workers, "--episodes", "10", "--seed", "1000", "--json"]
    done = subprocess.run(command, capture_output=True, text=True, check=True)
    return json.loads(done.stdout)["returns"]


def acting_curve(folder: Path) -> tuple[np.ndarray, np.ndarray]:
    """The train rows' returns of the episodes acted (steps, returns)."""
    with (folder / "metrics.csv").open() as handle:
        rows = [r for r in csv.DictReader(handle) if r["phase"] == "train" and r["return_mean"]]
    return np.array([int(r["step"]) for r in rows]), np.array(
        [float(r["return_mean"]) for r in rows]
    )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--out", type=Path, default=Path("runs/staggered"))
    parser.add_argument("--jobs", type=int, default=2)
    parser.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    parser.add_argument("--markdown", type=Path, default=None)
    args = parser.parse_args()
    jobs = [
        (args.out / s / f"s{seed}", w, seed) for s, w in SETTINGS.items() for seed in args.seeds
    ]
    with ThreadPoolExecutor(args.jobs) as pool:
        list(pool.map(lambda job: train(*job), jobs))
    results: dict[str, dict[str, list[float]]] = {}
    for setting, workers in SETTINGS.items():
        finals, aucs = [], []
        for seed in args.seeds:
            folder = args.out / setting / f"s{seed}"
            finals.append(float(np.mean(on_clock(folder, workers))))
            _, returns = acting_curve(folder)
            aucs.append(float(np.mean(returns)))
        results[setting] = {"final": finals, "auc": aucs}
    report(args, results)


def report(args: argparse.Namespace, results: dict[str, dict[str, list[float]]]) -> None:
    from rtrl.experiments.claims import welch

    lines = [
        "| setting | on-clock final return (10 episodes) per seed | mean | acting-return AUC |",
        "|---|---|---|---|",
    ]
    for setting, r in results.items():
        per_seed = ", ".join(f"{v:.1f}" for v in r["final"])
        lines.append(
            f"| {setting} | {per_seed} | {np.mean(r['final']):.1f} ± "
            f"{np.std(r['final'], ddof=1):.1f} | {np.mean(r['auc']):.1f} |"
        )
    verdicts, n = {}, len(args.seeds)
    for metric in ("final", "auc"):
        test = welch("Pendulum-v1", results["staggered"][metric], results["one-worker"][metric])
        p = verdicts[metric] = test.p_greater
        lines.append("")
        lines.append(
            f"- staggered beats one worker on the {metric}: one-sided Welch p = {p:.4f} → "
            f"{'supported' if p < 0.05 else 'not supported'} (n = {n} + {n})"
        )
    text = "\n".join(lines)
    print(text)
    (args.out / "results.json").write_text(
        json.dumps({"results": results, "p": verdicts}, indent=2)
    )
    figure(args, args.out / "staggered-learning.png")
    if args.markdown is not None:
        args.markdown.write_text(text + "\n")


def figure(args: argparse.Namespace, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from scipy import stats

    fig, ax = plt.subplots(figsize=(6, 4))
    for setting in SETTINGS:
        curves = [acting_curve(args.out / setting / f"s{seed}") for seed in args.seeds]
        n = min(len(c[0]) for c in curves)
        steps, values = curves[0][0][:n], np.stack([c[1][:n] for c in curves])
        mean = values.mean(0)
        half = stats.t.ppf(0.975, len(curves) - 1) * values.std(0, ddof=1) / np.sqrt(len(curves))
        ax.plot(steps, mean, label=f"{setting} ({len(curves)} seeds)")
        ax.fill_between(steps, mean - half, mean + half, alpha=0.2)
    ax.set_xlabel("loop step")
    ax.set_ylabel("return of the episodes acted")
    ax.set_title("RTAC, Pendulum-v1, virtual clock, decisions of 2.9 steps", fontsize=9)
    ax.legend()
    fig.tight_layout()
    fig.savefig(path, dpi=90)


if __name__ == "__main__":
    main()
