"""Where the learner of a live run runs: :func:`make_learner` builds each kind with its
replay buffer and snapshot board.

- ``"thread"``: :class:`~rtrl.realtime.learner.Learner` beside the loop in this process;
- ``"process"``: :class:`~rtrl.realtime.process_learner.ProcessLearner` on a shared buffer
  and board (the thread learner where /dev/shm or the agent does not allow it, noted);
- ``"ray"``: :class:`~rtrl.realtime.ray_learner.RayLearner`, an actor on a node of a Ray
  cluster (placed by resources), fed from a :class:`~rtrl.realtime.tee_buffer.TeeBuffer`.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

from rtrl.buffers import InsufficientMemoryError, ReplayBuffer, SharedReplayBuffer
from rtrl.envs.seeding import derive_seed
from rtrl.realtime.learner import Learner, Snapshot, SnapshotBoard
from rtrl.realtime.process_learner import ProcessLearner, numpy_policy_problem
from rtrl.realtime.ray_cluster import RayPlacement
from rtrl.realtime.ray_learner import RayLearner
from rtrl.realtime.shared_board import SharedSnapshotBoard
from rtrl.realtime.tee_buffer import TeeBuffer

#: The kinds of :func:`make_learner`.
KINDS = ("thread", "process", "ray")


def make_learner(
    kind: str,
    agent: Any,
    new_buffer: Callable[[type[ReplayBuffer]], ReplayBuffer],
    first: Snapshot,
    batch_size: int,
    start_training: int,
    *,
    publish_every: int = 1,
    seed: int = 0,
    budget: Callable[[], float] | None = None,
    placement: RayPlacement | None = None,
) -> tuple[Learner | ProcessLearner | RayLearner, str | None]:
    """A learner of ``kind`` with its buffer and board (``learner.buffer``, ``.board``).

    ``"process"`` gives a :class:`ProcessLearner` on a shared buffer and board; where it
    cannot run (an agent without a numpy policy, /dev/shm missing or too small for the
    buffer) the thread learner instead, with one line saying why. ``"thread"`` gives a
    :class:`~rtrl.realtime.learner.Learner` on a ``ReplayBuffer`` and a ``SnapshotBoard``.
    ``"ray"`` gives a :class:`~rtrl.realtime.ray_learner.RayLearner` on a ``TeeBuffer``
    and a ``SnapshotBoard``, joined to the cluster of ``placement`` (no fallback: the run
    asked for another machine).

    Args:
        kind: ``"thread"``, ``"process"`` or ``"ray"``.
        agent: the agent to train.
        new_buffer: makes the buffer, given its class (``SharedReplayBuffer`` or
            ``ReplayBuffer``): ``lambda cls: cls(obs_space, act_space, capacity, ...)``.
        first: the first snapshot, ``Snapshot(version, agent.numpy_policy(seed=...))``.
        batch_size, start_training, publish_every, budget: as for ``Learner``.
        seed: the run seed: snapshot ``v`` of the process learner draws its noise with
            ``derive_seed(seed, "snapshot", v)``; the thread learner's seeds derive from
            ``derive_seed(seed, "snapshot")`` and its update count, as before.
        placement: the Ray learner's cluster and resources (default: a local instance).

    Returns:
        ``(learner, note)``: the note is None unless the thread learner replaced the
        process learner.

    Raises:
        ValueError: an unknown kind; for ``"ray"``, as ``RayLearner`` (an agent without a
            numpy policy, resources no node offers).
        ConnectionError: ``"ray"`` cannot join its cluster.
    """
    if kind not in KINDS:
        raise ValueError(f"kind must be 'thread', 'process' or 'ray', got {kind!r}")
    if kind == "ray":
        problem = numpy_policy_problem(agent)
        if problem is not None:
            raise ValueError(f"--learner ray sends numpy policies: {problem}")
        buffer = new_buffer(TeeBuffer)
        board = SnapshotBoard(first.policy, first.version)
        where = placement or RayPlacement(None, {})
        args = (batch_size, start_training, publish_every, seed, budget)
        return RayLearner(agent, buffer, board, *args, placement=where), None  # type: ignore[arg-type]
    note = None
    if kind == "process":
        shared = numpy_policy_problem(agent) or _shared(new_buffer, first, seed)
        if not isinstance(shared, str):
            learner = ProcessLearner(
                agent, *shared, batch_size, start_training, publish_every, seed, budget
            )
            return learner, None
        note = f"a learner thread, not a process: {shared}"
    buffer = new_buffer(ReplayBuffer)  # a memory error here is not one of /dev/shm's
    board = SnapshotBoard(first.policy, first.version)
    args = (batch_size, start_training, publish_every, derive_seed(seed, "snapshot"), budget)
    return Learner(agent, buffer, board, *args), note


def _shared(
    new_buffer: Callable[[type[ReplayBuffer]], ReplayBuffer], first: Snapshot, seed: int
) -> tuple[SharedReplayBuffer, SharedSnapshotBoard] | str:
    """The shared buffer and board, or why /dev/shm cannot hold them (too small, missing)."""
    try:
        buffer = new_buffer(SharedReplayBuffer)
    except (InsufficientMemoryError, OSError) as error:
        return str(error)
    try:
        board = SharedSnapshotBoard(first.policy, first.version, seed)
    except OSError as error:
        assert isinstance(buffer, SharedReplayBuffer)
        buffer.close()
        return str(error)
    assert isinstance(buffer, SharedReplayBuffer)
    return buffer, board
