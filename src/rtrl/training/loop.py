"""The off-policy training loop: collect, update, log, evaluate, checkpoint, resume.

Before the first step, evaluate the untrained policy (``eval_at_start``). Per env step, in
this order: choose an action (the warm-up policy before ``start_training``), step the env,
store the transition (the real final observation at a truncation), update
``updates_per_step`` times once ``start_training`` transitions are stored (at every
``update_every``-th step only), write a train row every ``log_every`` steps, evaluate every
``eval_every`` steps and at the end; when the episode ended, record it and reset the env
with the next episode's seed; then checkpoint
when due: at every multiple of ``checkpoint_every``, at ``steps``, and at once when
SIGINT/SIGTERM asked to stop (the run then exits after at most one env step, its updates
and an evaluation due at that step; in an env that is not replayable, below, at the end
of the episode).

Checkpoints at any step (docs/design.md): a checkpoint holds the episode in progress (its
reset seed, the actions applied since, return, length, observation; :mod:`.episode`).
Resuming replays those actions in the fresh env and checks that the replayed observation
and return equal the stored ones. Before a mid-episode checkpoint is written, the same
replay is checked in a fresh env; an env that fails it is not replayable: one warning names
it, and from then on periodic and signal checkpoints wait for the end of the episode. The
checkpoint at ``steps`` is written anyway (the final agent is always kept); extending such
a run continues from a new episode. Because every seed derives from the run seed, a resumed
run reproduces the uninterrupted one exactly (on the CPU; the thread count changes no
result, see :mod:`.threads`).
"""

from __future__ import annotations

import time
from pathlib import Path
from typing import Any

import numpy as np
import torch

from rtrl.agents import Agent
from rtrl.buffers import BufferDropped, BufferStore, ReplayBuffer
from rtrl.buffers.windows import sample_batch
from rtrl.durable import write_json_atomic
from rtrl.envs import derive_seed, make_env
from rtrl.nn.runtime import keep_freed_memory
from rtrl.training.checkpoint import (
    BUFFER_MANIFEST,
    CHUNK_FOLDER,
    LEGACY_BUFFER_FILE,
    dropped_buffer_message,
)
from rtrl.training.config import check_device
from rtrl.training.episode import ReplayWarning
from rtrl.training.evaluation import EpisodeStats
from rtrl.training.finite import data_problem
from rtrl.training.lifecycle import (
    TwoStageStop,
    check_stored_config,
    evaluate_and_log,
    open_run,
    restore_run,
    save_run_checkpoint,
    train_row,
)
from rtrl.training.metrics import MetricsLogger
from rtrl.training.outcomes import RunResult, StoppedNow, TrainingDiverged
from rtrl.training.progress import Progress
from rtrl.training.run_dir import RunDir, RunDirError, check_observation_form
from rtrl.training.spec import AGENTS, RunSpec, SpecError, build_agent
from rtrl.training.state import LoopState
from rtrl.training.threads import FixedThreads, ThreadTuner, choose_threads, single_threaded_numpy

__all__ = ["ReplayWarning", "RunResult", "StoppedNow", "Trainer", "TrainingDiverged", "train"]

#: Losses are checked for NaN/inf at least this often (in updates) and before checkpoints.
NAN_CHECK_EVERY = 250


def train(spec: RunSpec) -> RunResult:
    """Train (or resume) the run ``spec`` in its run folder; see the module docstring."""
    check_device(spec.train.device)
    run_dir = RunDir(spec.run_dir)
    # Built before the folder exists, so that a run that cannot start leaves none behind.
    trainer = Trainer(spec, run_dir)
    run_dir.create()
    lock = run_dir.lock()
    try:
        return trainer.run()
    finally:
        lock.close()


class Trainer:
    """One process driving one run folder (use :func:`train`, which takes the lock).

    Construction builds the envs, the agent and the replay buffer and touches no file, so a
    run that cannot start fails before its folder exists; :meth:`run` reads and writes it.

    Raises:
        EnvError: the env cannot be built (unknown id, discrete actions, ...).
        SpecError: the agent cannot use the env's spaces (e.g. image observations).
        InsufficientMemoryError: the replay buffer would not fit in memory.
    """

    threads: FixedThreads | ThreadTuner
    """The update threads, chosen when the loop starts (:mod:`.threads`)."""

    def __init__(self, spec: RunSpec, run_dir: RunDir):
        self.spec, self.run_dir, self.config = spec, run_dir, spec.train
        keep_freed_memory()  # no page faults on the update's activations (rtrl.nn.runtime)
        self.env = make_env(spec.env)
        try:  # before the agent is built
            check_observation_form(run_dir.read_config(), spec, self.env, run_dir.root)
        except RunDirError:
            self.env.close()
            raise
        self.eval_env = make_env(spec.env)
        agent_class = AGENTS[spec.agent][0]
        seed = self.config.seed
        try:
            self.agent: Agent = build_agent(spec, self.env)
        except SpecError:
            self.env.close()
            self.eval_env.close()
            raise
        self.buffer = ReplayBuffer(
            self.env.observation_space,
            self.env.action_space,
            self.config.buffer_capacity,
            device=self.config.device,
            seed=derive_seed(seed, "buffer"),
        )
        self.store = BufferStore(run_dir.checkpoint / CHUNK_FOLDER)
        self.warmup_rng = np.random.default_rng(derive_seed(seed, "warmup"))
        self.logger = MetricsLogger(run_dir.metrics, run_dir.tensorboard, agent_class.metric_keys)
        self.state = LoopState()
        self.last_eval: dict[str, Any] | None = None
        self._stop = TwoStageStop(run_dir, lambda: self.state.step, self._stopping, StoppedNow)
        self._window_clock = (time.perf_counter(), 0)

    def _check_stored_config(self) -> None:
        if not self.config.force:
            check_stored_config(self.run_dir, self.spec.to_dict())

    def run(self) -> RunResult:
        self._check_stored_config()
        config = self.config
        finished = open_run(self.run_dir, config.steps, config.force, TrainingDiverged)
        if finished is not None:
            return RunResult(str(self.run_dir.root), finished, "already finished", None)
        self._restore()
        self.run_dir.write_config(self.spec.to_dict())
        progress = Progress(self.config.steps, self.config.progress, start=self.state.step)
        if self.state.step:
            progress.message(f"resuming from step {self.state.step}")
        self._progress = progress  # for the signal handler's acknowledgement
        try:
            with self._stop.installed():
                status = self._loop(progress)
        except TrainingDiverged as error:
            good = error.good_step if error.good_step is not None else self.state.step
            self.run_dir.mark_diverged(good, str(error))
            raise
        finally:
            progress.close()
            self.logger.close()
            self.env.close()
            self.eval_env.close()
        if status == "finished":
            write_json_atomic(self.run_dir.finished, {"steps": self.state.step})
        return RunResult(str(self.run_dir.root), self.state.step, status, self.last_eval)

    def _restore(self) -> None:
        if restore_run(self.run_dir, self.config.steps, self.logger, self._load) is not None:
            self.state.resume_episode(self.env, self.config.seed, self.spec.env.id)

    def _load(self, checkpoint: Path, state: dict[str, Any]) -> None:
        self.agent.load_state_dict(state["agent"])
        self._restore_buffer(checkpoint)
        self.state = LoopState.from_dict(state["loop"], self.agent.device)
        self.warmup_rng.bit_generator.state = state["warmup_rng"]

    def _restore_buffer(self, checkpoint: Path) -> None:
        manifest = checkpoint / BUFFER_MANIFEST
        if not manifest.exists():  # formats 1 and 2: the whole buffer in one file
            self.buffer.load(checkpoint / LEGACY_BUFFER_FILE)
            return
        try:
            self.store.load(self.buffer, manifest)
        except BufferDropped:
            if not self.config.force:
                raise RunDirError(dropped_buffer_message(self.run_dir.root, manifest)) from None

    def _stopping(self, again: str) -> None:
        """The first stop signal's acknowledgement (a second one stops at once)."""
        when = "after this step" if self.state.replayable else "at the end of this episode"
        self._progress.message(f"stopping {when}; {again} to stop now")

    def _loop(self, progress: Progress) -> str:
        caller_threads = torch.get_num_threads()  # given back when the loop ends
        self.threads = choose_threads(self.config.threads, self.config.device)
        try:
            with single_threaded_numpy():
                return self._steps(progress)
        finally:
            torch.set_num_threads(caller_threads)

    def _steps(self, progress: Progress) -> str:
        state, config = self.state, self.config
        if state.current is None:
            state.start_episode(self.env, config.seed)
        if state.step == 0 and config.eval_at_start:  # the untrained policy: R_random
            self._evaluate(progress)
        self._window_clock = (time.perf_counter(), state.step)
        while state.step < config.steps:
            self._step(progress)
            if self._checkpoint_due():
                self._checkpoint()
                if self._stop.requested and state.step < config.steps:
                    return "interrupted"
        return "finished"

    def _step(self, progress: Progress) -> None:
        """One env step and everything due at it (see the module docstring)."""
        state, config, episode = self.state, self.config, self.state.current
        assert episode is not None
        obs = episode.observation
        action = self._act(obs)
        next_obs, reward, terminated, truncated, _ = self.env.step(action)
        bad = data_problem(next_obs, float(reward))
        if bad:  # refused before it is stored: no checkpoint holds it
            raise TrainingDiverged(f"{bad} at env step {state.step + 1}", state.step)
        self.buffer.add(obs, action, float(reward), next_obs, terminated, truncated)
        episode.record(action, float(reward), next_obs)
        state.step += 1
        if state.step >= config.start_training and state.step % config.update_every == 0:
            self._update()
        if state.step % config.log_every == 0:
            self._log_train()
        if state.step % config.eval_every == 0 or state.step == config.steps:
            self._evaluate(progress)
        progress.update(state.step)
        if terminated or truncated:
            state.window.returns.append(episode.ret)
            state.window.lengths.append(episode.length)
            state.episode += 1
            state.start_episode(self.env, config.seed)

    def _checkpoint_due(self) -> bool:
        """At ``steps``; at a multiple of ``checkpoint_every`` or on a signal, where the
        episode in progress replays (else at the next episode boundary)."""
        state, config = self.state, self.config
        assert state.current is not None
        if state.step == config.steps:  # the final agent is always kept
            if state.current.length > 0:
                self._replay_holds()  # records (and warns) whether a resume can replay it
            return True
        every = config.checkpoint_every
        periodic = state.step // every > state.last_checkpoint // every
        if not (periodic or self._stop.requested):
            return False
        return state.current.length == 0 or self._replay_holds()

    def _replay_holds(self) -> bool:
        return self.state.replay_holds(lambda: make_env(self.spec.env), self.spec.env.id)

    def _act(self, obs: Any) -> np.ndarray:
        if self.state.step < self.config.start_training and self.config.warmup == "uniform":
            shape = self.env.action_space.shape
            return self.warmup_rng.uniform(-1.0, 1.0, size=shape).astype(np.float32)
        return self.agent.act(obs)

    def _update(self) -> None:
        state = self.state
        batch_size = self.spec.agent_config.batch_size

        def step() -> dict[str, torch.Tensor]:  # transitions, or the agent's windows (DCAC)
            return self.agent.update(sample_batch(self.agent, self.buffer, batch_size))

        for _ in range(self.config.updates_per_step):
            metrics = self.threads.call(step)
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
                    "the last good checkpoint is kept",
                    good_step=state.checked_step,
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
        means: dict[str, float] = {}
        if state.metric_count:
            values = torch.stack(list(state.metric_sums.values())) / state.metric_count
            means = dict(zip(state.metric_sums, values.tolist(), strict=True))
        row = train_row(
            state.step, state.window, means, state.elapsed, steps_per_s, self.threads.threads
        )
        self.logger.log(row)
        state.window = EpisodeStats([], [])
        state.metric_sums, state.metric_count = {}, 0

    def _evaluate(self, progress: Progress) -> None:
        state, config = self.state, self.config
        title = f"{self.spec.agent} on {self.spec.env.id} (seed {config.seed})"
        self.last_eval = evaluate_and_log(
            self.agent, self.eval_env, config, state.evaluation, state.step,
            self.logger, progress, self.run_dir, title,
        )  # fmt: skip
        state.evaluation += 1

    def _checkpoint(self) -> None:
        self._check_losses()  # never save a diverged state as "good"
        state = self.state
        state.last_checkpoint = state.step  # saved with it: the next one is due from here
        payload = {
            "loop": state.to_dict(),
            "agent": self.agent.state_dict(),
            "warmup_rng": self.warmup_rng.bit_generator.state,
            "files": self.logger.sizes(),
        }
        save_run_checkpoint(self.run_dir, self.store, state.step, payload, self._save_buffer)

    def _save_buffer(self, manifest: Path) -> None:
        if self.config.drop_buffer and self.state.step == self.config.steps:
            self.store.save_dropped(self.buffer, manifest)
        else:
            self.store.save(self.buffer, manifest)
