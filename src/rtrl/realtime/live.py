"""Training while acting against a clock: ``rtrl train AGENT --clock wall --dt S``.

:class:`LiveTrainer` runs the real-time loop (:func:`~rtrl.realtime.session.build_loop`)
on the run's env in the turn-based setting (the loop adds the pending action, as
``RealTimeMDP`` does) and feeds its transitions to the replay buffer and a learner
(:func:`~rtrl.realtime.acting.act_and_learn`); its run folder is
:class:`~rtrl.realtime.live_lifecycle.LiveLifecycle`'s, its settings and counters
:mod:`rtrl.realtime.live_config`'s (docs/realtime.md, "Training while acting").

Resuming is **not bit-exact**: a resumed run starts a new episode. The stop has two
stages, as the turn-based loop's: the first Ctrl-C or SIGTERM ends the acting after the
current step (the loop sends the safe action, if one is configured), then the final
evaluation (of a finished run), the checkpoint, the finish marker and last the timing
plot; a second signal stops at once, without a checkpoint (:class:`LiveStopped` either
way). A failure of the world, the policy or the learner checkpoints the data so far
(:class:`LiveFailed`); a non-finite loss keeps the last good checkpoint, a non-finite step
(never stored) checkpoints the step before it (:class:`LiveDiverged`, ``diverged.json``).
"""

from __future__ import annotations

__all__ = [
    "LIVE_EXTRAS",
    "LIVE_FILE",
    "LIVE_KEYS",
    "LiveConfig",
    "LiveDiverged",
    "LiveFailed",
    "LiveResult",
    "LiveState",
    "LiveStopped",
    "LiveTrainer",
    "read_live_config",
    "train_live",
]

import shutil
import signal
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import torch

from rtrl.buffers import BufferStore, ReplayBuffer
from rtrl.durable import write_json_atomic
from rtrl.envs import derive_seed, make_env
from rtrl.envs.make import observation_form
from rtrl.realtime.acting import NonFiniteStep, act_and_learn
from rtrl.realtime.clock import Clock
from rtrl.realtime.learner import Snapshot
from rtrl.realtime.learners import make_learner
from rtrl.realtime.live_config import (
    LIVE_EXTRAS,
    LIVE_FILE,
    LIVE_KEYS,
    LiveConfig,
    LiveDiverged,
    LiveFailed,
    LiveResult,
    LiveState,
    LiveStopped,
    buffer_extras,
    check_live_spec,
    read_live_config,
)
from rtrl.realtime.live_lifecycle import LiveLifecycle
from rtrl.realtime.loop import LoopConfig
from rtrl.realtime.priority import resolve
from rtrl.realtime.ray_cluster import RayPlacement
from rtrl.realtime.session import (
    WarmupPolicy,
    build_loop,
    checked_safe_action,
    layout_bounds,
    link_of,
    next_folder,
    worker_factory,
    world_env_config,
)
from rtrl.realtime.snapshots import snapshot_policy
from rtrl.realtime.telemetry import Telemetry
from rtrl.realtime.world import World
from rtrl.training.checkpoint import CHUNK_FOLDER
from rtrl.training.config import check_device
from rtrl.training.evaluation import EpisodeStats
from rtrl.training.lifecycle import TwoStageStop, open_run
from rtrl.training.metrics import MetricsLogger
from rtrl.training.progress import Progress
from rtrl.training.run_dir import RunDir
from rtrl.training.spec import AGENTS, RunSpec, SpecError, build_agent
from rtrl.training.threads import single_threaded_numpy


def train_live(
    spec: RunSpec, live: LiveConfig, world: Callable[[Clock], World] | None = None
) -> LiveResult:
    """Train (or resume) ``spec`` against ``live``'s clock in its run folder.

    ``world(clock)``, if given, makes the world to act on (your own system, e.g. a robot:
    docs/realtime.md, "Your own system") instead of the self-moving simulator of
    ``spec.env``, whose spaces it must have; ``spec.env`` is then what evaluations run on
    (a simulator of the system).
    """
    check_device(spec.train.device)
    run_dir = RunDir(spec.run_dir)
    new = _first_missing(run_dir.root)  # what create() makes, removed if the set-up fails
    run_dir.create()
    lock = run_dir.lock()  # before the world (a robot's connection) is made
    try:
        try:
            trainer = LiveTrainer(spec, live, run_dir, world)
        except BaseException:
            if new is not None:  # a run that cannot start leaves no folder behind
                shutil.rmtree(new, ignore_errors=True)
            raise
        return trainer.run()
    finally:
        lock.close()


def _first_missing(path: Path) -> Path | None:
    """The outermost folder of ``path`` (itself included) that does not exist yet."""
    missing = None
    for folder in (path, *path.parents):
        if folder.exists():
            break
        missing = folder
    return missing


class LiveTrainer(LiveLifecycle):
    """One process training one run folder against a clock (use :func:`train_live`).

    Raises:
        SpecError: the run is set in the turn-based env (``--no-real-time``), or the agent
            cannot use the env's spaces.
        EnvError: the env cannot be built.
        SpecError: a safe action of the wrong size.
    """

    def __init__(
        self,
        spec: RunSpec,
        live: LiveConfig,
        run_dir: RunDir,
        world: Callable[[Clock], World] | None = None,
    ):
        check_live_spec(spec)
        self.spec, self.live, self.run_dir, self.config = spec, live, run_dir, spec.train
        try:  # before anything is built: a priority that this user may not take
            priority, self.priority_note = resolve(live.rt_priority, wall=live.clock == "wall")
        except ValueError as error:
            raise SpecError(str(error)) from None
        self.world_env = make_env(world_env_config(spec.env))
        self.eval_env = make_env(spec.env)  # the stepped RealTimeMDP (RandomDelayMDP) copy
        agent_class = AGENTS[spec.agent][0]
        space = self.world_env.action_space
        try:  # the learner's buffer and board too (shared memory for a process)
            self.agent = build_agent(spec, self.eval_env)
            self.safe_action = self._safe_action(space)
            self._make_learner()
        except (ValueError, ConnectionError) as error:  # ... and the Ray learner's placement
            self._close_envs()
            raise SpecError(str(error)) from None
        self.store = BufferStore(run_dir.checkpoint / CHUNK_FOLDER)
        self.logger = MetricsLogger(
            run_dir.metrics, run_dir.tensorboard, [*agent_class.metric_keys, *LIVE_KEYS]
        )
        self.state = LiveState()
        # The loop is made here, so that a world that does not fit fails before the run
        # starts; the board gets the restored agent in run().
        self.loop = self._build_loop(world, priority)
        self.last_eval: dict[str, Any] | None = None
        self.legacy_buffer = False
        self._stop = TwoStageStop(run_dir, lambda: self.state.step, self._stopping, LiveStopped)
        self.progress = Progress(1, False)  # the run's own from run() on
        self._window = EpisodeStats([], [])
        self._window_mark = (time.perf_counter(), 0, 0, 0, 0)  # time, step, updates, late, off
        self._due = {"eval": False, "checkpoint": False}

    def _safe_action(self, space: Any) -> np.ndarray | None:
        """``--safe-action`` as an array of ``space``'s shape (``SpecError`` otherwise)."""
        try:
            return checked_safe_action(self.live.safe_action, space)
        except ValueError as error:
            raise SpecError(f"{self.spec.env.id}: {error}") from None

    def _build_loop(self, world: Callable[[Clock], World] | None, priority: Any) -> Any:
        """The real-time loop of the live config, acting with the warm-up policy on the
        board (closing the envs and raising ``SpecError`` for a world of other spaces)."""
        spec, live, seed = self.spec, self.live, self.config.seed
        warmup = (self.config.warmup == "uniform", self.world_env.action_space.shape or ())
        policy = WarmupPolicy(self.board, *warmup, derive_seed(seed, "warmup"))
        form = observation_form(spec.env, self.world_env.observation_space)  # dict for images
        link = link_of(spec.env)
        loop_config = LoopConfig(
            live.dt,
            live.late,
            self.safe_action,
            observation=form,
            rt_priority=priority,
            delays=layout_bounds(link),
            delay_observe=spec.env.delay_observe,
        )
        factory = worker_factory(self.board, *warmup, seed) if live.inference_processes else None
        try:
            return build_loop(
                self.world_env,
                policy,
                loop_config,
                live.clock,
                live.world_name,
                live.compute_ms / 1000,
                version=policy.version,
                world=world,
                inference_workers=live.inference_workers,
                policy_factory=factory,
                link=link,
            )
        except ValueError as error:  # a world of other spaces
            self._close_envs()
            raise SpecError(f"{spec.env.id}: {error}") from None

    def _make_learner(self) -> None:
        """The learner of ``--learner`` (the thread one on the virtual clock, or where a
        process cannot run: ``learner_note`` says why) with its buffer and board."""
        config, seed = self.config, self.config.seed
        pace, start = self.live.max_updates_per_step, max(config.start_training, 1)

        def new_buffer(cls: type[ReplayBuffer]) -> ReplayBuffer:
            return cls(
                self.eval_env.observation_space,
                self.eval_env.action_space,
                config.buffer_capacity,
                device=config.device,
                seed=derive_seed(seed, "buffer"),
                extras=buffer_extras(self.live, self.eval_env.observation_space),
            )

        first = Snapshot(0, snapshot_policy(self.agent, derive_seed(seed, "snapshot", 0)))
        self.learner, self.learner_note = make_learner(
            self.live.learner_kind,
            self.agent,
            new_buffer,
            first,
            self.spec.agent_config.batch_size,
            config.start_training,
            seed=seed,
            # this call's updates, against the budget of the whole run
            budget=None
            if pace is None
            else (lambda: pace * (self.state.step - start + 1) - self._base_updates),
            placement=RayPlacement(self.live.ray_address, dict(self.live.learner_resources)),
        )
        self.buffer, self.board = self.learner.buffer, self.learner.board

    def _close_envs(self) -> None:
        """Close the actor, the world and both envs (once; every exit path calls it)."""
        if getattr(self, "_closed", False):
            return
        self._closed = True
        loop = getattr(self, "loop", None)
        if loop is not None:
            loop.actor.close()
            loop.world.close()
        self.world_env.close()
        self.eval_env.close()
        learner = getattr(self, "learner", None)
        for shared in (getattr(self, "buffer", None), getattr(self, "board", None), learner):
            close = getattr(shared, "close", None)  # shared memory unlinked, Ray left
            if close is not None:
                close()

    # -- the run ---------------------------------------------------------------------------

    def run(self) -> LiveResult:
        """Run (or resume) the folder's run; everything it opened is closed on every path,
        a failed set-up included."""
        try:
            self._check_stored()
            config = self.config
            finished = open_run(self.run_dir, config.steps, config.force, LiveDiverged)
            if finished is not None:
                root = str(self.run_dir.root)
                return LiveResult(root, finished, "already finished", None, None, None)
            self._restore()
            with self._stop.installed():
                return self._act_and_finish()
        finally:
            self.logger.close()
            self._close_envs()

    def _act_and_finish(self) -> LiveResult:
        """Act and learn until ``steps`` or a stop; then, in this order: the final
        evaluation (finished runs), the checkpoint, the finish marker, the timing plot."""
        folder = self._start_acting()
        state, start_step, started = self.state, self.state.step, time.perf_counter()
        caller_threads = torch.get_num_threads()
        failure, keep = None, False
        try:
            try:
                failure, keep = self._act()
            finally:  # also after a second signal (LiveStopped), which goes on up
                torch.set_num_threads(caller_threads)
                failure, stuck, timing = self._stop_acting(failure)
            wall = time.perf_counter() - started
            self._finish(start_step, failure, keep, stuck)
        finally:
            self._plot_timing(folder)  # last: a view of steps.csv
        steps, updates = state.step - start_step, self.learner.updates
        return LiveResult(
            str(self.run_dir.root),
            state.step,
            "finished",
            self.last_eval,
            timing,
            str(folder),
            updates,
            updates / wall if wall > 0 else 0.0,
            updates / steps if steps else 0.0,
        )

    def _start_acting(self) -> Path:
        """Writes the config, restores the snapshot version, opens the telemetry folder (its
        path is returned) and the progress line."""
        self.run_dir.write_config(self.spec.to_dict())
        write_json_atomic(self.run_dir.root / LIVE_FILE, self.live.to_dict())
        state, seed = self.state, self.config.seed
        self._base_updates = state.updates
        self._window_mark = (time.perf_counter(), state.step, state.updates, 0, 0)
        self._late = self._off_ticks = 0
        if state.version:  # the restored agent, under the version it had
            policy = snapshot_policy(self.agent, derive_seed(seed, "snapshot", state.version))
            self.board.latest = Snapshot(state.version, policy)
        self.threads = self.config.threads or 1
        folder = next_folder(self.run_dir.root)
        self.telemetry = Telemetry(folder)
        self.progress = Progress(self.config.steps, self.config.progress, start=state.step)
        if hasattr(self.learner, "notify"):  # a Ray learner's notes: lost, taken over
            self.learner.notify = self.progress.message
        if state.step:
            self.progress.message(f"resuming from step {state.step} (a new episode; not bit-exact)")
        for note in (self.learner_note, self.priority_note):
            if note:
                self.progress.message(f"note: {note}")
        if self.legacy_buffer:
            self.progress.message(
                "note: this run's replay buffer predates the ticks column: its off-tick steps "
                "are counted but not left out of the losses"
            )
        return folder

    def _act(self) -> tuple[BaseException | None, bool]:
        """The evaluation at start, then acting and learning until ``steps`` or a first stop.
        Returns ``(failure, keep)``: what stopped the run (None: the end or a first stop)
        and whether the state is still good after it (a diverged step was not stored); a
        second signal's :class:`LiveStopped` goes on up."""
        config, state, seed = self.config, self.state, self.config.seed
        sync = self.live.clock == "virtual"
        try:
            with single_threaded_numpy():
                torch.set_num_threads(self.threads)
                if state.step == 0 and config.eval_at_start and not state.evaluation:
                    self._evaluate()  # the untrained policy: R_random
                if state.step < config.steps:
                    act_and_learn(
                        self.loop,
                        self.learner,
                        self.buffer,
                        config.steps - state.step,
                        self.telemetry,
                        updates_per_step=config.updates_per_step if sync else 0,
                        threads=self.threads,
                        seed_of=lambda i: derive_seed(seed, "live", i),
                        on_step=self._on_step,
                        on_episode=self._on_episode,
                        first_episode=state.episode,
                        should_stop=lambda: self._stop.requested,
                    )
        except LiveStopped:
            raise  # a second signal: at once, no checkpoint
        except KeyboardInterrupt:  # raised by the world or the policy: a first stop
            self._stop.signum = self._stop.signum or signal.SIGINT
        except NonFiniteStep as error:  # not stored: the state before it is good
            return LiveDiverged(f"{error} at step {state.step + 1}"), True
        except Exception as error:  # the world, the policy or the learner
            return error, False
        return None, False
