"""A learner on another machine, on Ray: the acting side of ``--learner ray``.

:class:`RayLearner` has :class:`~rtrl.realtime.learner.Learner`'s interface. The updates
run in a :class:`~rtrl.realtime.ray_actor.LearnerActor` placed by resources on another
node (a GPU workstation); the loop, the world, the policy, the run folder and the replay
buffer of record stay here (design: docs/realtime.md, "A learner on another machine"):

- the loop writes its :class:`TeeBuffer` as any buffer; each ``add`` also queues a copy
  of the transition, and a *link* thread of this process sends the queue to the actor in
  one :meth:`~rtrl.realtime.ray_actor.LearnerActor.exchange` call right after each stored
  step (at least every ``PERIOD_S``), with the update budget, and gets back the counts,
  the metric sums and, when there is one, the newest snapshot's layers, which become the
  board's newest ``NumpyPolicy``. Nothing the
  loop calls waits for the network: the loop reads the board (one reference) and
  :meth:`RayLearner.check` reads what the link thread noted;
- checkpoints call :meth:`RayLearner.sync_agent`, which loads the actor's agent state
  (taken between two updates) into this process's agent;
- a lost actor (its node died, or it was killed) is said once through :attr:`notify`;
  acting goes on with the last snapshot and keeps every transition. At the next episode
  end (:meth:`RayLearner.between_episodes`, in the loop's thread) the buffer's contents are
  taken, and a new actor starts from the agent of the last sync (the last checkpoint)
  with those rows; it is placed as soon as a node offers the resources.

Updates made by a lost actor after the last sync still count in :attr:`RayLearner.updates`
(the count only grows); their effect on the agent is lost with it.
"""

from __future__ import annotations

import contextlib
import math
import pickle
import sys
import threading
import time
from collections import deque
from collections.abc import Callable
from typing import Any

import numpy as np

from rtrl.envs.seeding import derive_seed
from rtrl.nn.numpy_policy import NumpyPolicy
from rtrl.realtime.learner import STOP_TIMEOUT_S, Snapshot, SnapshotBoard
from rtrl.realtime.process_learner import RemoteTraceback, SyncPoint
from rtrl.realtime.ray_actor import LearnerActor, Reply, Row, Settings
from rtrl.realtime.ray_cluster import RayPlacement, join, one_line
from rtrl.realtime.tee_buffer import RESEND_ROWS, TeeBuffer

#: The most seconds between two exchanges with the actor; while the loop stores steps, one
#: exchange follows each stored step (a reply that takes longer delays the next).
PERIOD_S = 0.1
#: Seconds one wait for a reply lasts before the link thread looks at its stop flag.
WAIT_S = 0.2
#: Seconds without a reply after which a checkpoint does not wait for the actor's state.
STALE_S = 5.0
#: Seconds without a first reply after which a note says the actor is not placed yet.
PLACEMENT_NOTE_S = 15.0


class RayLearner:
    """Updates ``agent`` in a Ray actor placed by ``placement``; see the module docstring.

    Constructed like :class:`~rtrl.realtime.learner.Learner` (``buffer`` a
    :class:`TeeBuffer`, ``board`` a :class:`~rtrl.realtime.learner.SnapshotBoard`), and
    joins the cluster at once, so that a wrong address or resources no node offers fail
    before the run starts.

    Raises:
        ValueError: ``publish_every`` < 1, the agent has no numpy policy, or no node of the
            cluster offers ``placement.resources``.
        ConnectionError: the cluster cannot be joined (or Ray is not installed).
    """

    def __init__(
        self,
        agent: Any,
        buffer: TeeBuffer,
        board: SnapshotBoard,
        batch_size: int,
        start_training: int,
        publish_every: int = 1,
        seed: int = 0,
        budget: Callable[[], float] | None = None,
        *,
        placement: RayPlacement,
    ) -> None:
        if publish_every < 1:
            raise ValueError(f"publish_every must be >= 1, got {publish_every!r}")
        if not isinstance(buffer, TeeBuffer):
            raise TypeError(f"the Ray learner needs a TeeBuffer, got {buffer!r}")
        first = board.latest.policy
        if not isinstance(first, NumpyPolicy):
            raise ValueError("the Ray learner sends numpy policies: this agent has none")
        self.agent, self.buffer, self.board = agent, buffer, board
        self.batch_size, self.start_training = batch_size, start_training
        self.publish_every, self.seed, self.budget = publish_every, seed, budget
        self.placement = placement
        self.notify: Callable[[str], None] = _to_stderr
        self.notes: list[str] = []
        self._ray, self._owner = join(placement)
        self._remote = self._ray.remote(LearnerActor)
        self._policy_args = (first.metadata, first.action_bounds)
        self._updates, self._synced = 0, SyncPoint(0, board.latest.version)
        self._sums: dict[str, float] = {}
        self._count, self._lost, self._starts = 0, 0, 0
        self._lock = threading.Lock()  # the metric sums and the staleness samples
        self._staleness: list[tuple[int, float]] = []
        self._installed: tuple[float, float] | None = None  # a snapshot's arrival, age then
        self._error: str | None = None
        self._new_notes: deque[str] = deque()
        self._actor: Any = None
        self._connected = False  # the actor has replied once
        self._ever_connected = False  # an actor of this learner has
        self._created_at = self._replied_at = 0.0
        self._resend: list[Row] | None = None
        self._chunks: deque[list[Row]] = deque()
        self._want_resend = False
        self._threads = 1
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None

    # -- the Learner interface -------------------------------------------------------------

    @property
    def updates(self) -> int:
        """Updates done by this call's actors so far (as last reported)."""
        return self._updates

    @property
    def running(self) -> bool:
        """Started and not stopped (the actor may be lost: :attr:`lost`)."""
        return self._thread is not None

    @property
    def lost(self) -> int:
        """How many actors were lost so far."""
        return self._lost

    def ready(self) -> bool:
        """The buffer holds enough transitions to train, and the budget allows an update."""
        enough = len(self.buffer) >= max(self.start_training, 1)
        return enough and self._updates < self._allowed()

    def run(self, n: int) -> int:
        """Refused: updates in the caller's thread (the virtual clock) need the thread Learner."""
        raise NotImplementedError(
            "the Ray learner updates in its actor only (start/stop); updates in the "
            "caller's thread need the thread Learner"
        )

    def start(self, threads: int = 1) -> None:
        """Start an actor with the buffer's contents and ``threads`` torch threads (call it
        from the buffer's writer), and the link thread."""
        if self._thread is not None:
            raise RuntimeError("the learner is already running")
        self._threads = threads
        self._stop.clear()
        self._resend = self.buffer.all_rows()
        self._thread = threading.Thread(target=self._link, name="rtrl-ray-link", daemon=True)
        self._thread.start()

    def between_episodes(self) -> None:
        """At an episode end (in the loop's thread): after a loss, take the buffer's
        contents for a new actor."""
        if self._want_resend and self._resend is None:
            self._want_resend = False
            self._resend = self.buffer.all_rows()

    def check(self) -> None:
        """Pass new notes to :attr:`notify`; raise RuntimeError if the actor's updates failed."""
        while self._new_notes:
            self.notify(self._new_notes.popleft())
        if self._error is not None:
            last = self._error.strip().splitlines()[-1]
            raise RuntimeError(f"the learner failed: {last}") from RemoteTraceback(self._error)

    def take_metrics(self) -> tuple[dict[str, float], int]:
        """The sums of each metric over the updates reported since the last call, and their
        count (at most one exchange behind)."""
        with self._lock:
            sums, count = self._sums, self._count
            self._sums, self._count = {}, 0
        return sums, count

    def finite(self) -> bool:
        """Every metric since the last :meth:`take_metrics` is finite; the sums are kept."""
        with self._lock:
            return all(math.isfinite(v) for v in self._sums.values())

    def take_staleness(self) -> dict[str, float]:
        """Of the snapshot the loop acted with, sampled at each reply since the last call
        (once one came from an actor): the mean versions it was behind the actor's newest,
        and its mean and largest age in seconds since the actor made it (empty: none)."""
        with self._lock:
            samples, self._staleness = self._staleness, []
        if not samples:
            return {}
        behind, ages = zip(*samples, strict=True)
        return {
            "snapshot_behind": float(np.mean(behind)),
            "snapshot_age_s": float(np.mean(ages)),
            "snapshot_age_max_s": float(max(ages)),
        }

    def sync_agent(self, timeout: float = 60.0) -> SyncPoint:
        """Load the actor's agent state into :attr:`agent` (for a checkpoint); returns the
        updates and the version it had then. Without a connected actor, when it has not
        replied for ``STALE_S`` seconds, or sends nothing within ``timeout`` seconds (both
        noted), the agent and the point of the last sync stay."""
        actor = self._actor
        if actor is None or not self._connected:
            return self._synced
        silent = time.monotonic() - self._replied_at
        if silent > STALE_S:  # a node cut off: the episode end must not wait for it
            self._note(f"no reply from the learner for {silent:.0f} s: the checkpoint keeps "
                       "the agent of the last sync")  # fmt: skip
            return self._synced
        from ray.exceptions import GetTimeoutError, RayError, RayTaskError

        try:
            reply = self._ray.get(actor.state.remote(), timeout=timeout)
        except GetTimeoutError:
            self._note(f"no agent state from the learner in {timeout:g} s: the checkpoint "
                       "keeps the agent of the last sync")  # fmt: skip
            return self._synced
        except RayTaskError as error:
            self._error = str(error)
            return self._synced
        except RayError as error:
            self._lose(actor, error)
            return self._synced
        self._load(reply)
        return self._synced

    def stop(self, timeout: float = STOP_TIMEOUT_S) -> None:
        """Stop the link thread and the actor after its update under way, loading its
        agent's state into :attr:`agent`; a lost actor leaves the agent of the last sync.

        Raises:
            RuntimeError: the actor's updates failed.
        """
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout)
            self._thread = None
        actor, self._actor = self._actor, None
        if actor is not None:
            from ray.exceptions import GetTimeoutError, RayError, RayTaskError

            try:
                if self._connected:
                    self._load(self._ray.get(actor.stop.remote(timeout), timeout=timeout))
            except RayTaskError as error:
                self._error = str(error)
            except (RayError, GetTimeoutError) as error:
                self._note(f"the learner did not stop cleanly ({one_line(error)}): the agent "
                           "is that of the last sync")  # fmt: skip
            self._ray.kill(actor)
        self._connected = False
        self.check()

    def close(self) -> None:
        """Stop (its error was raised by ``stop`` or ``check`` before, if any), and leave the
        Ray instance if this learner joined it."""
        if self._thread is not None:
            with contextlib.suppress(RuntimeError):
                self.stop()
        if self._owner:
            self._owner = False
            self._ray.shutdown()

    # -- the link thread -------------------------------------------------------------------

    def _allowed(self) -> float:
        return math.inf if self.budget is None else float(self.budget())

    def _link(self) -> None:
        while not self._stop.is_set():
            if self._resend is not None:
                self._open(self._resend)
                self._resend = None
            actor = self._actor
            if actor is None:
                self._stop.wait(PERIOD_S)
                continue
            self.buffer.stored.clear()  # before taking: an add after it wakes the next round
            rows = self._chunks.popleft() if self._chunks else self.buffer.take_pending()
            ref = actor.exchange.remote(rows, self._allowed(), self.board.latest.version)
            reply = self._await(actor, ref)
            if reply is not None:
                self._take(reply)
            if not self._chunks:
                self.buffer.stored.wait(PERIOD_S)  # the next stored step, or a while

    def _open(self, rows: list[Row]) -> None:
        """A new actor from the agent of the last sync, with ``rows`` to be sent first."""
        resources = dict(self.placement.resources)
        options = {
            "num_cpus": resources.pop("CPU", self._threads),
            "num_gpus": resources.pop("GPU", 0),
            "resources": resources,
            "max_restarts": 0,
        }
        self._starts += 1
        settings = Settings(
            self.batch_size, self.start_training, self.publish_every,
            derive_seed(self.seed, "ray-learner", self._starts), self._threads,
        )  # fmt: skip
        version = self.board.latest.version
        self._actor = self._remote.options(**options).remote(
            self.agent, self.buffer.args, settings, version, self._updates, self._allowed()
        )
        self._connected, self._created_at = False, time.monotonic()
        self._chunks = deque(rows[i : i + RESEND_ROWS] for i in range(0, len(rows), RESEND_ROWS))

    def _await(self, actor: Any, ref: Any) -> Reply | None:
        """The reply to ``ref`` (None: the actor was lost, failed, or the link stops)."""
        from ray.exceptions import RayError, RayTaskError

        while not self._stop.is_set():
            ready, _ = self._ray.wait([ref], timeout=WAIT_S)
            if ready:
                try:
                    reply: Reply = self._ray.get(ref)
                    return reply
                except RayTaskError as error:
                    self._error = str(error)
                except RayError as error:
                    self._lose(actor, error)
                return None
            waited = time.monotonic() - self._created_at
            if not self._connected and waited > PLACEMENT_NOTE_S and self._created_at:
                self._created_at = 0.0  # said once per actor
                self._note(f"the learner is not placed yet: no node offers {self._wants()}")
        return None

    def _take(self, reply: Reply) -> None:
        if reply.error is not None:
            self._error = reply.error
        self._replied_at = time.monotonic()
        if not self._connected:
            self._connected = self._ever_connected = True
            if self._lost:
                self._note(f"a new learner took over at update {reply.updates}, from the "
                           f"agent of update {self._synced.updates}")  # fmt: skip
        now, current = time.monotonic(), self.board.latest
        with self._lock:
            for key, value in reply.sums.items():
                self._sums[key] = self._sums.get(key, 0.0) + value
            self._count += reply.metric_count
            if self._installed is not None:  # the acting snapshot came from an actor
                since, age = self._installed
                self._staleness.append((reply.version - current.version, now - since + age))
        if reply.layers is not None:
            layers = list(zip(reply.layers[::2], reply.layers[1::2], strict=True))
            metadata, bounds = self._policy_args
            seed = derive_seed(self.seed, "snapshot", reply.version)
            policy = NumpyPolicy(layers, seed=seed, metadata=metadata, action_bounds=bounds)
            self.board.latest = Snapshot(reply.version, policy)  # one atomic assignment
            self._installed = (now, reply.snapshot_age_s)
        self._updates = max(self._updates, reply.updates)  # last: its snapshot is in

    def _lose(self, actor: Any, error: BaseException) -> None:
        """Forget ``actor``; say so unless it never replied after an earlier loss (Ray may
        place a successor on a node it has not yet noticed is dead: tried again quietly)."""
        if self._actor is not actor:
            return  # already lost (the link thread and a checkpoint both saw it)
        replied = self._connected or not self._ever_connected
        self._actor, self._connected, self._chunks = None, False, deque()
        self._lost += 1
        self._want_resend = True
        if replied:
            self._note(
                f"the learner is lost ({type(error).__name__}: {one_line(error)}): acting "
                f"goes on with snapshot v{self.board.latest.version}; at the next episode end "
                f"a new learner starts from the agent of the last checkpoint (update "
                f"{self._synced.updates})"
            )

    def _load(self, reply: bytes) -> None:
        state, updates, version = pickle.loads(reply)
        self.agent.load_state_dict(state)
        self._synced = SyncPoint(updates, version)
        self._updates = max(self._updates, updates)  # those since the last exchange too

    def _note(self, text: str) -> None:
        self.notes.append(text)
        self._new_notes.append(text)

    def _wants(self) -> str:
        return ", ".join(f"{k}={v:g}" for k, v in self.placement.resources.items()) or "a CPU"


def _to_stderr(text: str) -> None:
    print(text, file=sys.stderr, flush=True)
