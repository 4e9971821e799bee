"""The run-folder side of training against a clock, a part of :class:`LiveTrainer`.

:class:`LiveLifecycle` holds what happens around the acting: the stored-config check
(normalised as the turn-based loop's), restore (agent, buffer, logger), the train rows,
evaluations and ``curve.png``, the loss check, the checkpoints, the two-stage stop, the
stop of the learner and the world, the final path and the timing plot. What is due is
computed from the restored counters, so an evaluation or checkpoint due before an
interruption happens after the resume. :mod:`rtrl.realtime.live` builds the trainer and runs it.
"""

from __future__ import annotations

import contextlib
import json
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

from rtrl.durable import write_json_atomic
from rtrl.envs import derive_seed
from rtrl.realtime.learner import LearnerStuck
from rtrl.realtime.live_config import (
    LIVE_EXTRAS,
    LiveDiverged,
    LiveFailed,
    LiveState,
    LiveStopped,
    read_live_config,
)
from rtrl.realtime.plot import plot_timing
from rtrl.training.checkpoint import CheckpointError
from rtrl.training.evaluation import EpisodeStats
from rtrl.training.lifecycle import (
    TwoStageStop,
    check_stored_config,
    evaluate_and_log,
    restore_run,
    resume_point,
    save_run_checkpoint,
    train_row,
)
from rtrl.training.run_dir import RunDirError

#: Clock settings that say where a run computes, not what it learns: a resume may change them.
PLACEMENT = (
    "learner", "ray_address", "learner_resources", "rt_priority", "inference_processes"
)  # fmt: skip


class LiveLifecycle:
    """The run-folder methods of :class:`~rtrl.realtime.live.LiveTrainer` (its attributes:
    ``spec``, ``live``, ``config``, ``run_dir``, ``agent``, ``buffer``, ``store``,
    ``logger``, ``state``, ``board``, ``learner``, ``progress``, ``eval_env``)."""

    spec: Any
    live: Any
    config: Any
    run_dir: Any
    agent: Any
    buffer: Any
    store: Any
    logger: Any
    state: LiveState
    board: Any
    learner: Any
    progress: Any
    eval_env: Any
    loop: Any
    telemetry: Any
    threads: int
    legacy_buffer: bool
    last_eval: dict[str, Any] | None
    _window: EpisodeStats
    _window_mark: tuple[float, int, int, int, int]
    _due: dict[str, bool]
    _late: int
    _off_ticks: int
    _base_updates: int
    _stop: TwoStageStop

    def _stopping(self, again: str) -> None:
        """The first stop signal's acknowledgement (:class:`TwoStageStop`: the acting ends
        after the current step with a checkpoint; a second signal stops at once)."""
        self.progress.message(f"stopping after this step; {again} to stop now")

    def _stop_acting(
        self, failure: BaseException | None
    ) -> tuple[BaseException | None, LearnerStuck | None, Any]:
        """Stops the learner (with a timeout) and the actor, leaves a moving world at rest
        and closes it, the progress line and the telemetry. Returns the failure (a learner's
        added to none), the learner if it is stuck in an update, and the telemetry's
        timing summary."""
        loop, stuck = self.loop, None
        try:
            self.learner.stop()
        except LearnerStuck as error:  # its agent may be mid-update: not to be saved
            stuck, failure = error, failure or error
        except Exception as error:  # a failed learner is the failure already, if any
            failure = failure or error
        loop.actor.close()
        if loop.safe_action is not None and not loop.world.can_wait:
            # whatever ended the run: a stop between episodes (in an evaluation or a
            # checkpoint) has sent nothing yet, and a finished run is left at rest
            with contextlib.suppress(Exception):
                loop.world.send(loop.safe_action)
        loop.world.close()  # it stops moving (holding the safe action, if any)
        self.progress.close()
        return failure, stuck, self.telemetry.close()

    def _finish(
        self, start_step: int, failure: BaseException | None, keep: bool, stuck: LearnerStuck | None
    ) -> None:
        """The final path: the evaluation at ``steps`` (a finished run), the checkpoint
        (never of a diverged state or a stuck learner's), then the finish marker, or the
        error saying why the run stopped and where it resumes."""
        config, state = self.config, self.state
        interrupted = self._stop.requested and state.step < config.steps
        state.episode += 1  # the episode cut by the end, a stop or a failure is not resumed
        if failure is None and not interrupted and state.last_eval != state.step:
            self._evaluate()  # at steps (a resumed finished run was evaluated already)
        ran = state.step != start_step or state.last_checkpoint != state.step
        if ran and not stuck and (keep or not isinstance(failure, LiveDiverged)):
            self._checkpoint()
        where = f"a checkpoint at step {state.step} keeps the data so far"
        if stuck:
            where = f"no checkpoint; {resume_point(self.run_dir)}"
        if isinstance(failure, LiveDiverged):
            self.run_dir.mark_diverged(state.step, str(failure))
            raise failure
        if interrupted:
            raise LiveStopped(
                f"interrupted at step {state.step}; {where}; the same command resumes "
                "(from a new episode, not bit-exact)"
            )
        if failure is not None:
            raise LiveFailed(f"stopped at step {state.step}: {failure}; {where}") from failure
        write_json_atomic(self.run_dir.finished, {"steps": state.step})

    def _plot_timing(self, folder: Path) -> None:
        if not (folder / "steps.csv").exists():
            return
        try:
            plot_timing(folder)
        except Exception as error:  # the data is in steps.csv; the figure is a view of it
            self.progress.message(f"warning: no timing.png: {error!r}")

    def _check_stored(self) -> None:
        if self.run_dir.read_config() is None:
            return
        stored_live = read_live_config(self.run_dir.root)
        if stored_live is None:
            raise RunDirError(
                f"run folder {str(self.run_dir.root)!r} holds a turn-based run (rtrl train "
                "without --clock): choose another --out for training against a clock"
            )
        if not self.config.force:
            identity = [  # where the learner runs, at which priority: nothing it learns
                {k: v for k, v in c.to_dict().items() if k not in PLACEMENT}
                for c in (stored_live, self.live)
            ]
            clock = {"realtime": (identity[0], identity[1])}
            check_stored_config(self.run_dir, self.spec.to_dict(), clock)

    def _restore(self) -> None:
        restore_run(self.run_dir, self.config.steps, self.logger, self._load)

    def _load(self, checkpoint: Path, state: dict[str, Any]) -> None:
        loop = state["loop"]
        if not loop.get("live"):
            raise CheckpointError(f"{str(checkpoint)!r} is not a checkpoint of a live run")
        self.agent.load_state_dict(state["agent"])
        self._load_buffer(checkpoint / "buffer.json")
        self.state = LiveState.from_dict(loop)

    def _load_buffer(self, manifest: Path) -> None:
        """The checkpoint's replay buffer. One saved before the ``ticks`` column existed keeps
        its own columns for the rest of the run (its chunks stay valid): its steps are then
        stored without their ticks, and no loss can leave the off-tick ones out."""
        if not _holds_ticks(manifest):
            self._use_legacy_buffer()
        self.store.load(self.buffer, manifest)

    def _use_legacy_buffer(self) -> None:
        """Replace the buffer by one without the ``ticks`` column (the same kind: shared for
        a process learner), for a checkpoint saved before the column existed."""
        legacy = type(self.buffer)(  # shared for a process learner, as the one it replaces
            self.eval_env.observation_space,
            self.eval_env.action_space,
            self.config.buffer_capacity,
            device=self.config.device,
            seed=derive_seed(self.config.seed, "buffer"),
            extras={"chosen": LIVE_EXTRAS["chosen"]},
        )
        close = getattr(self.buffer, "close", None)
        if close is not None:
            close()
        self.buffer = self.learner.buffer = legacy
        self.legacy_buffer = True

    def _on_step(self, step: Any) -> None:
        state, config = self.state, self.config
        state.step += 1
        self._late += not step.on_time
        self._off_ticks += step.timing.ticks != 1
        if state.step % config.log_every == 0:
            self._log_train()
        if state.step // config.eval_every > state.last_eval // config.eval_every:
            self._due["eval"] = True  # from the restored counters too: the schedule resumes
        every = config.checkpoint_every
        if state.step // every > state.last_checkpoint // every:
            self._due["checkpoint"] = True
        self.progress.update(state.step)

    def _on_episode(self, episode: int, ret: float, length: int) -> None:
        self.state.episode = episode + 1
        self._window.returns.append(ret)
        self._window.lengths.append(length)
        between = getattr(self.learner, "between_episodes", None)
        if between is not None:  # a lost Ray learner's successor gets the buffer here
            between()
        if self._due["eval"]:
            self._evaluate()
        if self._due["checkpoint"]:
            with self._learner_paused():
                self._checkpoint()

    def _updates(self) -> int:
        """Updates of the whole run (resumed calls included)."""
        return self._base_updates + self.learner.updates

    @contextlib.contextmanager
    def _learner_paused(self) -> Iterator[None]:
        """The thread learner stops while a checkpoint is written; a process learner goes
        on (the checkpoint fetches its agent between two updates: :meth:`_checkpoint`)."""
        running = self.learner.running and not hasattr(self.learner, "sync_agent")
        if running:
            self.learner.stop()
        try:
            yield
        finally:
            if running:
                self.learner.start(self.threads)

    def _log_train(self) -> None:
        state = self.state
        now = time.perf_counter()
        since, since_step, since_updates, since_late, since_off = self._window_mark
        updates = self._updates()
        self._check_losses()
        sums, count = self.learner.take_metrics()
        staleness: dict[str, float] = getattr(self.learner, "take_staleness", dict)()  # Ray
        state.elapsed += now - since
        row = train_row(
            state.step,
            self._window,
            {key: total / count for key, total in sums.items()},
            state.elapsed,
            (state.step - since_step) / max(now - since, 1e-9),
            self.threads,
            late_steps=self._late - since_late,
            off_tick_steps=self._off_ticks - since_off,
            updates=updates,
            updates_per_s=(updates - since_updates) / max(now - since, 1e-9),
            version=self.board.latest.version,
            **{f"time_{key}": value for key, value in staleness.items()},
        )
        self.logger.log(row)
        self._window = EpisodeStats([], [])
        self._window_mark = (now, state.step, updates, self._late, self._off_ticks)

    def _evaluate(self) -> None:
        state, config = self.state, self.config
        self._due["eval"] = False
        clock = f"{self.live.clock} clock"
        title = f"{self.spec.agent} on {self.spec.env.id}, {clock} (seed {config.seed})"
        self.last_eval = evaluate_and_log(
            self.board.latest.policy, self.eval_env, config, state.evaluation, state.step,
            self.logger, self.progress, self.run_dir, title,
        )  # fmt: skip
        state.evaluation += 1
        state.last_eval = state.step

    def _check_losses(self) -> None:
        """Raise :class:`LiveDiverged` if a loss since the last train row was NaN or inf."""
        if not self.learner.finite():
            raise LiveDiverged(
                f"non-finite loss between steps {self._window_mark[1]} and {self.state.step}; "
                "the last good checkpoint is kept"
            )

    def _checkpoint(self) -> None:
        version = self.board.latest.version
        if hasattr(self.learner, "sync_agent") and self.learner.running:
            version = self.learner.sync_agent().version  # its agent, into self.agent
        self._check_losses()  # never save a diverged state as good
        state = self.state
        self._due["checkpoint"] = False
        state.last_checkpoint = state.step
        state.version = version
        payload = {
            "loop": {**state.to_dict(), "updates": self._updates()},
            "agent": self.agent.state_dict(),
            "files": self.logger.sizes(),
            "live": self.live.to_dict(),
        }
        save_run_checkpoint(self.run_dir, self.store, state.step, payload, self._save_buffer)

    def _save_buffer(self, manifest: Path) -> None:
        self.store.save(self.buffer, manifest)


def _holds_ticks(manifest: Path) -> bool:
    """Whether the buffer ``manifest`` describes has the ``ticks`` column; True when the
    manifest cannot be read (loading it then names the problem)."""
    try:
        columns = json.loads(manifest.read_text())["columns"]
        return any(column[0] == "extra.ticks" for column in columns)
    except (OSError, ValueError, KeyError, TypeError, IndexError):
        return True
