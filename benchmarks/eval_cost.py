"""Cost of the paper's evaluation (100 000 test steps every 20 000 training steps), as a
fraction of the training time of those 20 000 steps, on HalfCheetah-v5 with one thread.

    OMP_NUM_THREADS=1 .venv/bin/python benchmarks/eval_cost.py
"""

import csv
import shutil
import tempfile
import time

import torch

from rtrl.agents import SAC, SACConfig
from rtrl.envs import EnvConfig, make_env
from rtrl.training import TrainConfig
from rtrl.training.evaluation import evaluate
from rtrl.training.loop import train
from rtrl.training.spec import RunSpec

torch.set_num_threads(1)
env_config = EnvConfig(id="HalfCheetah-v5", real_time=True)
out = tempfile.mkdtemp() + "/run"
shutil.rmtree(out, ignore_errors=True)
config = TrainConfig(
    steps=2_500,
    start_training=500,
    log_every=500,
    eval_every=100_000,
    eval_episodes=1,
    checkpoint_every=100_000,
    buffer_capacity=10_000,
    progress=False,
    threads=1,
    out=out,
)
train(RunSpec("sac", env_config, SACConfig(), config))
with open(f"{out}/metrics.csv", newline="") as handle:
    elapsed = {
        int(r["step"]): float(r["time_elapsed_s"])
        for r in csv.DictReader(handle)
        if r["phase"] == "train"
    }
train_2k = elapsed[2_500] - elapsed[500]
train_20k = 10 * train_2k

env = make_env(env_config)
agent = SAC.from_env(SACConfig(), env, seed=0)
start = time.perf_counter()
stats = evaluate(agent, env, 0, run_seed=0, evaluation=0, steps=100_000)
eval_s = time.perf_counter() - start
print(
    f"train 2 000 steps (after start_training): {train_2k:.1f} s -> 20 000 steps {train_20k:.0f} s"
)
print(
    f"eval {len(stats.lengths)} episodes, {sum(stats.lengths)} steps: {eval_s:.1f} s "
    f"({sum(stats.lengths) / eval_s:.0f} steps/s)"
)
share = eval_s / (eval_s + train_20k)
print(f"eval / train(20 000 steps) = {eval_s / train_20k:.3f}; share of wall time = {share:.3f}")
