"""Episodes of the real-time loop with their telemetry: what ``rtrl run`` runs.

:func:`build_loop` makes the clock, world and actor for ``clock = "wall" | "virtual"``
around a Gymnasium env in the turn-based setting (the loop itself adds the pending action:
``x = (s, a)`` as RealTimeMDP does); :func:`run_episodes` runs episodes and records every
step into ``RUN_DIR/realtime/<n>/`` (:mod:`rtrl.realtime.telemetry`).
"""

from __future__ import annotations

import dataclasses
import functools
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal

import gymnasium as gym
import numpy as np

from rtrl.envs.make import EnvConfig
from rtrl.envs.seeding import derive_seed
from rtrl.realtime.acting import act_and_learn
from rtrl.realtime.actor import Actor, ThreadActor, VirtualActor
from rtrl.realtime.clock import Clock, VirtualClock, WallClock
from rtrl.realtime.learner import Board, SnapshotPolicy
from rtrl.realtime.link import DelayedLink
from rtrl.realtime.loop import LoopConfig, RealTimeLoop
from rtrl.realtime.shared_board import ReaderHandle, SharedSnapshotBoard
from rtrl.realtime.staggered import (
    AUTO_CAP,
    StaggeredThreadActor,
    StaggeredVirtualActor,
    WorkerCount,
    Workers,
)
from rtrl.realtime.telemetry import Telemetry
from rtrl.realtime.world import SelfMovingWorld, SteppedWorld, World
from rtrl.wrappers.delay_distributions import DelayDistribution

Link = tuple[DelayDistribution, DelayDistribution]

ClockName = Literal["wall", "virtual"]
WorldName = Literal["stepped", "moving"]


@dataclass(frozen=True)
class Episode:
    """One episode's return, length and late steps."""

    ret: float
    length: int
    late: int


def build_loop(
    env: gym.Env[Any, Any],
    policy: Callable[[Any], Any],
    config: LoopConfig,
    clock_name: ClockName = "wall",
    world_name: WorldName | None = None,
    compute_s: float | Callable[[], float] = 0.0,
    version: Callable[[], int] | None = None,
    world: Callable[[Clock], World] | None = None,
    inference_workers: Workers | None = None,
    policy_factory: Callable[[int], Callable[[Any], Any]] | None = None,
    link: Link | None = None,
) -> RealTimeLoop:
    """The loop for ``env`` and ``policy``.

    Args:
        clock_name: ``wall`` (the policy computes in a thread) or ``virtual`` (its compute
            time is ``compute_s``, modelled).
        version: the weight snapshot the policy acts with (recorded per step; default 0).
        world: makes the world from the loop's clock instead (your own system: its spaces
            must be ``env``'s, which then only describes it); ``world_name`` is ignored.
        world_name: ``moving`` (the env ticks every ``config.dt`` on its own) or
            ``stepped``; default: ``moving`` on the wall clock, ``stepped`` on the virtual one.
        inference_workers: ``N`` or ``"auto"`` staggered workers (threads on the wall clock,
            modelled on the virtual one); None: one actor.
        policy_factory: wall clock with workers: each worker computes in a process of its
            own that builds its policy with this picklable callable of the worker's index
            (a CPU-bound policy; ``policy`` is then not called). ``auto`` is capped at the
            usable cores.
        link: ``(observation_delay, action_transfer)``: the world sits behind a
            :class:`~rtrl.realtime.link.DelayedLink` with these transfers (pair it with
            ``config.delays``, whose observation measures them).
    """
    clock: Clock = WallClock() if clock_name == "wall" else VirtualClock()
    world_name = world_name or ("moving" if clock_name == "wall" else "stepped")
    made: World
    if world is not None:
        made = world(clock)
        for name in ("observation_space", "action_space"):
            if getattr(made, name) != getattr(env, name):
                made.close()
                raise ValueError(
                    f"the world's {name} {getattr(made, name)} is not the env's "
                    f"{getattr(env, name)}"
                )
    elif world_name == "moving":
        initial = RealTimeLoop.default_initial_action(env.action_space, config)
        made = SelfMovingWorld(env, config.dt, clock, initial)
    else:
        made = SteppedWorld(env, clock)
    if link is not None:
        made = DelayedLink(made, *link, clock)
    config.check(made)
    version = version or (lambda: 0)
    actor: Actor
    if inference_workers is not None and clock_name == "wall":
        try:
            actor = _wall_workers(
                policy, clock, config.dt, inference_workers, version, policy_factory
            )
        except BaseException:
            made.close()
            raise
    elif inference_workers is not None:
        actor = StaggeredVirtualActor(policy, compute_s, config.dt, inference_workers, version)
    elif clock_name == "wall":
        actor = ThreadActor(policy, clock, version)
    else:
        actor = VirtualActor(policy, compute_s, version)
    try:
        return RealTimeLoop(made, actor, clock, config)
    except BaseException:  # late="wait" with workers that never wait
        actor.close()
        made.close()
        raise


def world_env_config(env: EnvConfig) -> EnvConfig:
    """The env a clock's world steps: the turn-based one, without the real-time augmentation
    or the simulated delays (the loop builds the observation; a link makes the delays)."""
    return dataclasses.replace(
        env,
        real_time=False,
        previous_action=False,
        observation_delay=None,
        action_transfer=None,
        delay_observe="all",
        conservative_delays=False,
    )


def link_of(env: EnvConfig) -> Link | None:
    """The link's transfers for an env set with random delays (None without): its
    distributions, their largest as constants for ``conservative_delays``."""
    if not env.random_delays:
        return None
    alpha, kappa = env.delay_distributions()
    if env.conservative_delays:
        return DelayDistribution.constant(alpha.max), DelayDistribution.constant(kappa.max)
    return alpha, kappa


def checked_safe_action(values: Any, space: gym.Space[Any]) -> np.ndarray | None:
    """``--safe-action`` as a float32 array of ``space``'s shape (None where none is given);
    ``ValueError`` saying how many values it needs otherwise."""
    if values is None:
        return None
    safe = np.asarray(values, np.float32)
    if safe.shape != space.shape:
        needed = int(np.prod(space.shape or ()))
        raise ValueError(
            f"--safe-action needs {needed} value{'s' * (needed != 1)} for the action space "
            f"{space}, got {safe.size}"
        )
    return safe


def layout_bounds(link: Link | None) -> tuple[int, int] | None:
    """``LoopConfig.delays`` behind ``link``: the observation holds its largest transfers
    (None without a link: ``x = (s, a)``)."""
    return None if link is None else (link[0].max, link[1].max)


def _wall_workers(
    policy: Callable[[Any], Any],
    clock: Clock,
    dt: float,
    workers: Workers,
    version: Callable[[], int],
    factory: Callable[[int], Callable[[Any], Any]] | None,
) -> StaggeredThreadActor:
    """Staggered threads, each computing in the loop's process or in one of its own."""
    if factory is None:
        return StaggeredThreadActor(policy, clock, dt, workers, version)
    from rtrl.realtime.worker_processes import ProcessPolicies
    from rtrl.resources import usable_cores

    cap = max(1, min(AUTO_CAP, usable_cores()))
    pool = ProcessPolicies(factory, WorkerCount(workers, dt, cap).most)
    return StaggeredThreadActor(pool, clock, dt, workers, version, cap=cap)


def next_folder(run_dir: Path) -> Path:
    """``run_dir/realtime/<n>``, ``n`` one more than the largest there (0 first)."""
    root = run_dir / "realtime"
    taken = [int(p.name) for p in root.glob("*") if p.name.isdigit()] if root.is_dir() else []
    return root / str(max(taken, default=-1) + 1)


def run_episodes(
    loop: RealTimeLoop, episodes: int, seeds: list[int], telemetry: Telemetry
) -> list[Episode]:
    """Run ``episodes`` episodes (episode ``i`` reset with ``seeds[i]``), recording each step:
    the acting loop of training (:func:`~rtrl.realtime.acting.act_and_learn`) without a
    learner or a buffer."""
    results: list[Episode] = []
    late = [loop.late_steps]

    def ended(episode: int, total: float, length: int) -> None:
        results.append(Episode(total, length, loop.late_steps - late[0]))
        late[0] = loop.late_steps

    try:
        act_and_learn(
            loop, None, None, None, telemetry,
            seed_of=seeds.__getitem__, on_episode=ended, episodes=episodes,
        )  # fmt: skip
    finally:
        loop.actor.close()
        loop.world.close()
        telemetry.close()
    return results


def board_policy(
    reader: ReaderHandle, uniform: bool, shape: tuple[int, ...], seed: int, index: int
) -> WarmupPolicy:
    """Worker process ``index``'s policy in training while acting: the newest snapshot of
    the learner's shared board, uniform before the first (each worker its own noise and
    warm-up draws)."""
    own = reader._replace(seed=derive_seed(reader.seed, "worker", index))
    board = SharedSnapshotBoard.attach(own)
    return WarmupPolicy(board, uniform, shape, derive_seed(seed, "worker", index))


def worker_factory(
    board: Board, uniform: bool, shape: tuple[int, ...], seed: int
) -> Callable[[int], WarmupPolicy]:
    """The factory of :func:`board_policy` for ``build_loop(policy_factory=...)``;
    ``ValueError`` unless the board is shared (a process learner's)."""
    if not isinstance(board, SharedSnapshotBoard):
        raise ValueError(
            "--inference-processes reads the snapshots of the process learner's shared "
            "board: use --learner process (and a /dev/shm that holds it)"
        )
    return functools.partial(board_policy, board.reader, uniform, shape, seed)


class WarmupPolicy:
    """The loop's policy: uniform actions before the first snapshot (``warmup = uniform``),
    then the newest snapshot (:class:`SnapshotPolicy`)."""

    def __init__(self, board: Board, uniform: bool, shape: tuple[int, ...], seed: int):
        self.board, self.uniform, self.shape = board, uniform, shape
        self.inner = SnapshotPolicy(board)
        self.rng = np.random.default_rng(seed)

    def __call__(self, obs: Any) -> np.ndarray:
        snapshot = self.inner.take()  # the one version() reported
        if self.uniform and snapshot.version == 0:
            return self.rng.uniform(-1.0, 1.0, size=self.shape).astype(np.float32)
        return snapshot.policy.act(obs, False)

    def version(self) -> int:
        return self.inner.version()
