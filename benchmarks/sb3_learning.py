"""Stable-Baselines3 SAC learning curves next to rtrl's, for docs/results/README.md.

``run`` trains one SB3 SAC run with the settings of rtrl's turn-based SAC runs in
docs/results/*.toml (fixed α = 0.2, learning starts 10 000, 2×256 networks, batch 256,
lr 3e-4, γ 0.99, τ 0.005, one update per env step, a buffer holding every transition, one
torch thread) and evaluates it every ``--eval-every`` steps over 10 deterministic episodes.
It writes the layout of an rtrl sweep folder (``sweep.json``, then
``<setting>/<env>/s<seed>/metrics.csv`` with ``eval`` rows, ``config.json``,
``finished.json``), so :func:`rtrl.experiments.curves.read_sweep` reads it like any sweep.

``compare`` puts SB3 next to rtrl settings of other sweep folders: per env, the return at
the last evaluation and the area under the curve (mean ± sd over seeds, Welch's t-test),
a per-step table, and a figure of the smoothed curves with 95 % bands.

Commands (docs/results/README.md, "Stable-Baselines3"):

    python benchmarks/sb3_learning.py init --out sweeps/sb3 --envs HalfCheetah-v5 Hopper-v5 \\
        --seeds 0 1 2
    python benchmarks/sb3_learning.py run --out sweeps/sb3 --env Hopper-v5 --seed 0
    python benchmarks/sb3_learning.py compare sweeps/sb3 sweeps/mujoco:sac-e \\
        sweeps/halfcheetah-ablation:sac-e-no-popart-uniform --markdown docs/results/sb3.md \\
        --figure docs/results/sb3.png
"""

from __future__ import annotations

import argparse
import csv
import json
import os
import sys
import time
from pathlib import Path
from typing import Any

SETTING = "sb3-sac-e"
SETTINGS = {
    "ent_coef": 0.2,
    "learning_starts": 10_000,
    "batch_size": 256,
    "learning_rate": 3e-4,
    "gamma": 0.99,
    "tau": 0.005,
    "train_freq": 1,
    "gradient_steps": 1,
    "net_arch": [256, 256],
}
FIELDS = ("step", "phase", "return_mean", "return_std", "episodes", "length_mean", "time_elapsed_s")


def init(out: Path, envs: list[str], seeds: list[int], steps: int) -> None:
    """Write ``out/sweep.json``: one setting, ``envs`` × ``seeds``."""
    out.mkdir(parents=True, exist_ok=True)
    sweep = {
        "name": "sb3",
        "description": "Stable-Baselines3 SAC in E, settings of benchmarks/sb3_learning.py",
        "settings": [{"label": SETTING, "agent": "sb3-sac", "real_time": False}],
        "envs": envs,
        "seeds": seeds,
        "steps": steps,
    }
    (out / "sweep.json").write_text(json.dumps(sweep, indent=2) + "\n")


def run(
    out: Path, env_id: str, seed: int, steps: int, eval_every: int, episodes: int, starts: int
) -> None:
    """Train SB3 SAC on ``env_id`` and write its eval rows to ``out/<setting>/<env>/s<seed>``."""
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    import gymnasium as gym
    import numpy as np
    import torch
    from stable_baselines3 import SAC
    from stable_baselines3.common.callbacks import BaseCallback

    torch.set_num_threads(1)
    folder = out / SETTING / env_id / f"s{seed}"
    if (folder / "finished.json").exists():
        print(f"{folder}: finished")
        return
    folder.mkdir(parents=True, exist_ok=True)
    hyper = {**SETTINGS, "learning_starts": starts, "buffer_size": steps}
    config = {
        "agent": "sb3-sac",
        "sb3": hyper,
        "env": {"id": env_id, "real_time": False},
        "train": {
            "seed": seed,
            "steps": steps,
            "start_training": starts,
            "eval_every": eval_every,
            "eval_episodes": episodes,
            "threads": 1,
        },
    }
    (folder / "config.json").write_text(json.dumps(config, indent=2) + "\n")
    settings = {k: v for k, v in hyper.items() if k != "net_arch"}
    model = SAC(
        "MlpPolicy",
        gym.make(env_id),
        seed=seed,
        device="cpu",
        policy_kwargs={"net_arch": hyper["net_arch"]},
        **settings,
    )
    eval_env = gym.make(env_id)
    started = time.perf_counter()
    metrics = (folder / "metrics.csv").open("w", newline="")
    writer = csv.DictWriter(metrics, FIELDS)
    writer.writeheader()

    def evaluate(index: int) -> dict[str, Any]:
        returns, lengths = [], []
        for episode in range(episodes):
            # Seeds of their own: never the training env's episodes.
            obs, _ = eval_env.reset(seed=1_000_003 * (seed + 1) + 1_000 * index + episode)
            total, length, done = 0.0, 0, False
            while not done:
                action, _ = model.predict(obs, deterministic=True)
                obs, reward, terminated, truncated, _ = eval_env.step(action)
                total, length, done = total + float(reward), length + 1, terminated or truncated
            returns.append(total)
            lengths.append(length)
        return {
            "return_mean": float(np.mean(returns)),
            "return_std": float(np.std(returns)),
            "episodes": episodes,
            "length_mean": float(np.mean(lengths)),
        }

    class Evaluations(BaseCallback):
        def _on_step(self) -> bool:
            step = self.num_timesteps
            if step % eval_every == 0:
                row = {"step": step, "phase": "eval", **evaluate(step // eval_every)}
                writer.writerow({**row, "time_elapsed_s": time.perf_counter() - started})
                metrics.flush()
                print(f"{env_id} s{seed} step {step}: {row['return_mean']:.1f}", flush=True)
            return True

    model.learn(total_timesteps=steps, callback=Evaluations())
    metrics.close()
    elapsed = time.perf_counter() - started
    (folder / "finished.json").write_text(json.dumps({"step": steps, "wall_s": elapsed}) + "\n")


def compare(sb3: Path, others: list[str], markdown: Path | None, figure: Path | None) -> None:
    """Tables (and a figure) of SB3 against ``others`` (``SWEEP_DIR:SETTING``)."""
    import numpy as np
    from scipy import stats

    from rtrl.experiments.curves import auc, band, read_sweep

    groups: dict[str, dict[str, list]] = {}
    ours = read_sweep(sb3, finished_only=True)
    for env in ours.envs:
        groups.setdefault(f"SB3 SAC ({SETTING})", {})[env] = ours.of(SETTING, env)
    for other in others:
        folder, _, setting = other.rpartition(":")
        curves = read_sweep(folder, finished_only=True)
        for env in curves.envs:
            if curves.of(setting, env):
                groups.setdefault(f"rtrl {setting}", {})[env] = curves.of(setting, env)
    envs = list(dict.fromkeys(env for by_env in groups.values() for env in by_env))
    base = f"SB3 SAC ({SETTING})"
    lines = [
        "| env | run | seeds | last eval (mean ± sd) | AUC (mean ± sd) | "
        "Welch p vs SB3 (last, AUC) |",
        "|---|---|---|---|---|---|",
    ]
    for env in envs:
        reference = groups[base].get(env, [])
        for name, by_env in groups.items():
            runs = by_env.get(env, [])
            if not runs:
                continue
            last = [float(r.returns[-1]) for r in runs]
            areas = [auc(r) for r in runs]
            p = "—"
            if name != base and len(reference) > 1 and len(runs) > 1:
                p_last = stats.ttest_ind(
                    last, [float(r.returns[-1]) for r in reference], equal_var=False
                ).pvalue
                p_auc = stats.ttest_ind(areas, [auc(r) for r in reference], equal_var=False).pvalue
                p = f"{p_last:.2f}, {p_auc:.2f}"
            lines.append(
                f"| {env} | {name} | {len(runs)} | {np.mean(last):.0f} ± "
                f"{np.std(last, ddof=1) if len(last) > 1 else 0:.0f} | "
                f"{np.mean(areas):.0f} ± {np.std(areas, ddof=1) if len(areas) > 1 else 0:.0f}"
                f" | {p} |"
            )
    lines += ["", "Return at each evaluation (mean ± sd over seeds):", ""]
    for env in envs:
        names = [n for n in groups if groups[n].get(env)]
        lines += [
            f"**{env}**",
            "",
            "| step | " + " | ".join(names) + " |",
            "|---|" + "---|" * len(names),
        ]
        steps = sorted({int(s) for n in names for r in groups[n][env] for s in r.steps})
        for step in steps:
            cells = []
            for n in names:
                values = [
                    float(r.returns[r.steps == step][0]) for r in groups[n][env] if step in r.steps
                ]
                sd = np.std(values, ddof=1) if len(values) > 1 else 0.0
                cells.append(f"{np.mean(values):.0f} ± {sd:.0f}" if values else "—")
            lines.append(f"| {step} | " + " | ".join(cells) + " |")
        lines.append("")
    text = "\n".join(lines)
    print(text)
    if markdown:
        markdown.write_text(text + "\n")
    if figure:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt

        fig, axes = plt.subplots(1, len(envs), figsize=(5 * len(envs), 3.6), squeeze=False)
        for ax, env in zip(axes[0], envs, strict=True):
            for name, by_env in groups.items():
                if by_env.get(env):
                    b = band(by_env[env])
                    ax.plot(b.steps, b.mean, label=f"{name} (n={len(by_env[env])})")
                    ax.fill_between(b.steps, b.low, b.high, alpha=0.2)
            ax.set_title(env)
            ax.set_xlabel("env steps")
            ax.set_ylabel("test return")
            ax.grid(alpha=0.3)
        axes[0][0].legend(fontsize=8)
        fig.tight_layout()
        fig.savefig(figure, dpi=110)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    commands = parser.add_subparsers(dest="command", required=True)
    p = commands.add_parser("init", help="write OUT/sweep.json")
    p.add_argument("--out", type=Path, required=True)
    p.add_argument("--envs", nargs="+", required=True)
    p.add_argument("--seeds", nargs="+", type=int, required=True)
    p.add_argument("--steps", type=int, default=50_000)
    p = commands.add_parser("run", help="train and evaluate one SB3 SAC run")
    p.add_argument("--out", type=Path, required=True)
    p.add_argument("--env", required=True)
    p.add_argument("--seed", type=int, required=True)
    p.add_argument("--steps", type=int, default=50_000)
    p.add_argument("--eval-every", type=int, default=5_000)
    p.add_argument("--episodes", type=int, default=10)
    p.add_argument("--learning-starts", type=int, default=SETTINGS["learning_starts"])
    p = commands.add_parser("compare", help="SB3 next to rtrl settings")
    p.add_argument("sb3", type=Path, help="the SB3 sweep folder")
    p.add_argument("others", nargs="+", help="SWEEP_DIR:SETTING of rtrl runs")
    p.add_argument("--markdown", type=Path)
    p.add_argument("--figure", type=Path)
    args = parser.parse_args(argv)
    if args.command == "init":
        init(args.out, args.envs, args.seeds, args.steps)
    elif args.command == "run":
        run(
            args.out,
            args.env,
            args.seed,
            args.steps,
            args.eval_every,
            args.episodes,
            args.learning_starts,
        )
    else:
        compare(args.sb3, args.others, args.markdown, args.figure)
    return 0


if __name__ == "__main__":
    sys.exit(main())
