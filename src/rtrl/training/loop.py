"""The off-policy training loop: collect, update, log, evaluate, checkpoint, resume.

Per env step, in this order: choose an action (warm-up policy before ``start_training``),
step the env, store the transition (the real final observation at a truncation), update
``updates_per_step`` times once ``start_training`` transitions are stored, write a train row
every ``log_every`` steps, evaluate every ``eval_every`` steps and at the end, and at an
episode boundary checkpoint when due (or when SIGINT/SIGTERM asked to stop). Because every
seed derives from the run seed and checkpoints sit at episode boundaries, a resumed run
reproduces the uninterrupted one exactly (on the CPU, same thread count).
"""

from __future__ import annotations

import contextlib
import json
import signal
import time
from dataclasses import dataclass, field
from types import FrameType
from typing import Any

import numpy as np
import torch

from rtrl.agents import Agent
from rtrl.buffers import ReplayBuffer
from rtrl.envs import derive_seed, make_env
from rtrl.nn.runtime import keep_freed_memory
from rtrl.training.checkpoint import (
    BUFFER_FILE,
    CheckpointError,
    latest_checkpoint,
    load_state,
    save_checkpoint,
)
from rtrl.training.config import NON_ALGORITHMIC
from rtrl.training.evaluation import EpisodeStats, evaluate
from rtrl.training.metrics import MetricsLogger
from rtrl.training.plot import plot_run
from rtrl.training.progress import Progress
from rtrl.training.run_dir import RunDir, RunDirError, config_differences, write_json_atomic
from rtrl.training.spec import AGENTS, RunSpec

#: Losses are checked for NaN/inf at least this often (in updates) and before checkpoints.
NAN_CHECK_EVERY = 250


class TrainingDiverged(RuntimeError):
    """Non-finite observations or losses; the last good checkpoint is kept."""


@dataclass
class LoopState:
    """Counters and windows of the loop; saved in every checkpoint."""

    step: int = 0
    episode: int = 0
    evaluation: int = 0
    last_checkpoint: int = 0
    checked_step: int = 0
    elapsed: float = 0.0
    window: EpisodeStats = field(default_factory=lambda: EpisodeStats([], []))
    metric_sums: dict[str, torch.Tensor] = field(default_factory=dict)
    metric_count: int = 0
    unchecked_updates: int = 0

    def to_dict(self) -> dict[str, Any]:
        return {
            "step": self.step,
            "episode": self.episode,
            "evaluation": self.evaluation,
            "last_checkpoint": self.last_checkpoint,
            "checked_step": self.checked_step,
            "elapsed": self.elapsed,
            "window_returns": list(self.window.returns),
            "window_lengths": list(self.window.lengths),
            "metric_sums": {k: v.cpu() for k, v in self.metric_sums.items()},
            "metric_count": self.metric_count,
        }

    @classmethod
    def from_dict(cls, data: dict[str, Any], device: torch.device) -> LoopState:
        return cls(
            step=data["step"],
            episode=data["episode"],
            evaluation=data["evaluation"],
            last_checkpoint=data["last_checkpoint"],
            checked_step=data["checked_step"],
            elapsed=data["elapsed"],
            window=EpisodeStats(list(data["window_returns"]), list(data["window_lengths"])),
            metric_sums={k: v.to(device) for k, v in data["metric_sums"].items()},
            metric_count=data["metric_count"],
        )


@dataclass(frozen=True)
class RunResult:
    """How a call to :func:`train` ended."""

    run_dir: str
    step: int
    status: str  # "finished", "already finished" or "interrupted"
    last_eval: dict[str, Any] | None


def train(spec: RunSpec) -> RunResult:
    """Train (or resume) the run ``spec`` in its run folder; see the module docstring."""
    run_dir = RunDir(spec.run_dir)
    run_dir.create()
    lock = run_dir.lock()
    try:
        return Trainer(spec, run_dir).run()
    finally:
        lock.close()


class Trainer:
    """One process driving one run folder (use :func:`train`, which takes the lock)."""

    def __init__(self, spec: RunSpec, run_dir: RunDir):
        self.spec, self.run_dir, self.config = spec, run_dir, spec.train
        self._check_stored_config()
        keep_freed_memory()  # no page faults on the update's activations (rtrl.nn.runtime)
        if self.config.threads > 0:
            torch.set_num_threads(self.config.threads)
        self.env = make_env(spec.env)
        self.eval_env = make_env(spec.env)
        agent_class = AGENTS[spec.agent][0]
        seed = self.config.seed
        self.agent: Agent = agent_class.from_env(
            spec.agent_config, self.env, device=self.config.device, seed=derive_seed(seed, "agent")
        )
        self.buffer = ReplayBuffer(
            self.env.observation_space,
            self.env.action_space,
            self.config.buffer_capacity,
            device=self.config.device,
            seed=derive_seed(seed, "buffer"),
        )
        self.warmup_rng = np.random.default_rng(derive_seed(seed, "warmup"))
        self.logger = MetricsLogger(run_dir.metrics, run_dir.tensorboard, agent_class.metric_keys)
        self.state = LoopState()
        self.last_eval: dict[str, Any] | None = None
        self._stop_signal: int | None = None
        self._window_clock = (time.perf_counter(), 0)

    def _check_stored_config(self) -> None:
        stored = self.run_dir.read_config()
        if stored is None or self.config.force:
            return
        # Fields added to rtrl since the run was made compare at their defaults; a config
        # that no longer parses is compared as written (the differences are named below).
        with contextlib.suppress(KeyError, TypeError, ValueError):
            stored = RunSpec.from_dict(stored).to_dict()
        differences = config_differences(stored, self.spec.to_dict(), NON_ALGORITHMIC)
        if differences:
            raise RunDirError(
                f"run folder {str(self.run_dir.root)!r} holds a run with a different config: "
                f"{'; '.join(differences)}; pass --force to continue it anyway or choose "
                "another --out"
            )

    def run(self) -> RunResult:
        finished = self._finished_steps()
        if finished is not None and finished >= self.config.steps:
            return RunResult(str(self.run_dir.root), finished, "already finished", None)
        self.run_dir.finished.unlink(missing_ok=True)
        self._restore()
        self.run_dir.write_config(self.spec.to_dict())
        progress = Progress(self.config.steps, self.config.progress)
        previous = {s: signal.signal(s, self._on_signal) for s in (signal.SIGINT, signal.SIGTERM)}
        try:
            status = self._loop(progress)
        finally:
            for sig, handler in previous.items():
                signal.signal(sig, handler)
            progress.close()
            self.logger.close()
            self.env.close()
            self.eval_env.close()
        if status == "finished":
            write_json_atomic(self.run_dir.finished, {"steps": self.state.step})
        return RunResult(str(self.run_dir.root), self.state.step, status, self.last_eval)

    def _finished_steps(self) -> int | None:
        if not self.run_dir.finished.exists():
            return None
        return int(json.loads(self.run_dir.finished.read_text())["steps"])

    def _restore(self) -> None:
        checkpoint = latest_checkpoint(self.run_dir.checkpoint)
        if checkpoint is None:
            self.logger.open(None)
            return
        state = load_state(checkpoint)
        if state["loop"]["step"] > self.config.steps:
            raise RunDirError(
                f"the checkpoint in {str(self.run_dir.root)!r} is at step "
                f"{state['loop']['step']}, beyond --steps {self.config.steps}"
            )
        try:
            self.agent.load_state_dict(state["agent"])
            self.buffer.load(checkpoint / BUFFER_FILE)
        except (ValueError, KeyError, FileNotFoundError) as error:
            raise CheckpointError(f"incompatible checkpoint {str(checkpoint)!r}: {error}") from None
        self.warmup_rng.bit_generator.state = state["warmup_rng"]
        self.state = LoopState.from_dict(state["loop"], self.agent.device)
        self.logger.open(state["files"])

    def _on_signal(self, signum: int, frame: FrameType | None) -> None:
        if self._stop_signal is not None:  # a second signal stops at once
            raise KeyboardInterrupt
        self._stop_signal = signum

    def _loop(self, progress: Progress) -> str:
        state, config = self.state, self.config
        obs, _ = self.env.reset(seed=derive_seed(config.seed, "train", state.episode))
        ep_return, ep_length = 0.0, 0
        self._window_clock = (time.perf_counter(), state.step)
        while state.step < config.steps:
            action = self._act(obs)
            next_obs, reward, terminated, truncated, _ = self.env.step(action)
            if not np.all(np.isfinite(next_obs)):
                raise TrainingDiverged(f"non-finite observation at env step {state.step + 1}")
            self.buffer.add(obs, action, float(reward), next_obs, terminated, truncated)
            state.step += 1
            ep_return, ep_length = ep_return + float(reward), ep_length + 1
            if state.step >= config.start_training:
                self._update()
            if state.step % config.log_every == 0:
                self._log_train()
            if state.step % config.eval_every == 0 or state.step == config.steps:
                self._evaluate(progress)
            progress.update(state.step)
            if not (terminated or truncated):
                obs = next_obs
                continue
            if self._end_episode(ep_return, ep_length):
                return "interrupted"
            obs, _ = self.env.reset(seed=derive_seed(config.seed, "train", state.episode))
            ep_return, ep_length = 0.0, 0
        return "finished"

    def _end_episode(self, ep_return: float, ep_length: int) -> bool:
        """Record the episode and checkpoint when due; True when a signal asked to stop."""
        state = self.state
        state.window.returns.append(ep_return)
        state.window.lengths.append(ep_length)
        state.episode += 1
        at_end = state.step == self.config.steps
        due = state.step - state.last_checkpoint >= self.config.checkpoint_every
        if due or at_end or self._stop_signal is not None:
            self._checkpoint()
        return self._stop_signal is not None and not at_end

    def _act(self, obs: Any) -> np.ndarray:
        if self.state.step < self.config.start_training and self.config.warmup == "uniform":
            shape = self.env.action_space.shape
            return self.warmup_rng.uniform(-1.0, 1.0, size=shape).astype(np.float32)
        return self.agent.act(obs)

    def _update(self) -> None:
        state = self.state
        batch_size = self.spec.agent_config.batch_size
        for _ in range(self.config.updates_per_step):
            metrics = self.agent.update(self.buffer.sample(batch_size))
            for key, value in metrics.items():
                total = state.metric_sums.get(key)
                state.metric_sums[key] = value.detach() if total is None else total + value
            state.metric_count += 1
            state.unchecked_updates += 1
        if state.unchecked_updates >= NAN_CHECK_EVERY:
            self._check_losses()

    def _check_losses(self) -> None:
        """Raise if any loss since the last check was NaN/inf (sums propagate them)."""
        state = self.state
        if state.metric_sums:
            finite = torch.isfinite(torch.stack(list(state.metric_sums.values()))).all()
            if not bool(finite):
                raise TrainingDiverged(
                    f"non-finite loss between env steps {state.checked_step} and {state.step}; "
                    "the last good checkpoint is kept"
                )
        state.checked_step, state.unchecked_updates = state.step, 0

    def _log_train(self) -> None:
        state = self.state
        self._check_losses()
        start, start_step = self._window_clock
        now = time.perf_counter()
        state.elapsed += now - start
        steps_per_s = (state.step - start_step) / max(now - start, 1e-9)
        self._window_clock = (now, state.step)
        row: dict[str, Any] = {"step": state.step, "phase": "train", **state.window.summary()}
        if state.metric_count:
            means = torch.stack(list(state.metric_sums.values())) / state.metric_count
            for key, value in zip(state.metric_sums, means.tolist(), strict=True):
                row[key.split("/", 1)[-1]] = value
        row["time_elapsed_s"] = state.elapsed
        row["time_steps_per_s"] = steps_per_s
        self.logger.log(row)
        state.window = EpisodeStats([], [])
        state.metric_sums, state.metric_count = {}, 0

    def _evaluate(self, progress: Progress) -> None:
        state, config = self.state, self.config
        stats = evaluate(
            self.agent, self.eval_env, config.eval_episodes, config.seed, state.evaluation
        )
        state.evaluation += 1
        self.last_eval = {"step": state.step, **stats.summary()}
        self.logger.log({"phase": "eval", **self.last_eval})
        progress.last_eval = self.last_eval["return_mean"]
        title = f"{self.spec.agent} on {self.spec.env.id} (seed {config.seed})"
        plot_run(self.run_dir.metrics, self.run_dir.curve, title)

    def _checkpoint(self) -> None:
        self._check_losses()  # never save a diverged state as "good"
        state = self.state
        state.last_checkpoint = state.step
        payload = {
            "loop": state.to_dict(),
            "agent": self.agent.state_dict(),
            "warmup_rng": self.warmup_rng.bit_generator.state,
            "files": self.logger.sizes(),
        }
        save_checkpoint(self.run_dir.checkpoint, state.step, payload, self.buffer.save)
