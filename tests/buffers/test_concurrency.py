"""One writer adds while a reader samples: every sampled row was written, and written whole.

Transition ``i`` of the writer's stream is encoded from ``i`` in every field: ``obs`` is ``i``
in all ``OBS_DIM`` entries (large enough that a reader's gather takes a while, without the
GIL, so that a writer thread stores meanwhile), ``action = (i, -i)``, ``reward = -i``,
extras ``index = i`` and ``odd = i % 2``; ``next_obs`` is ``i + 1`` inside an episode and
``-(i + 1)`` at an episode's end (terminated or truncated, by a seeded schedule of random
lengths, 1 included). A row whose fields
disagree with its ``obs``, or whose ``i`` the writer had not added yet, is *torn*. The ring
is small, so that it wraps thousands of times while the reader samples.

Free-running writers and readers (threads, processes) meet at whatever points the machine
picks; a :class:`Scheduler` instead lets the writer make its stores into the storage one at
a time between the reader's reads, by a seeded schedule, so each interleaving is exactly
reproducible. The deliberately broken buffers below (each undoes one step of the protocol
in rtrl.buffers.replay) prove that these tests see torn rows when there are some. Child
processes are started with ``spawn``, so their entry points live at the top level.
"""

from __future__ import annotations

import functools
import multiprocessing
import threading
import time
from collections.abc import Callable
from typing import Any, NamedTuple

import numpy as np
import pytest
import torch
from gymnasium import spaces

from rtrl.buffers import ReplayBuffer, SharedReplayBuffer
from rtrl.buffers.batch import Batch
from rtrl.buffers.replay import BEGIN, HEAD

OBS_DIM = 2048
CAPACITY = 128
BATCH = 64
SEED = 7
MAX_TRANSITIONS = 1 << 21  # float32 holds every index below 2**24 exactly
EXTRAS = {"index": ((), np.int64), "odd": ((), bool)}
OBS_SPACE = spaces.Box(-np.inf, np.inf, (OBS_DIM,), np.float32)
ACTION_SPACE = spaces.Box(-np.inf, np.inf, (2,), np.float32)
CONTINUES, TERMINATED, TRUNCATED = 0, 1, 2
SECONDS = 1.0  # each correct buffer is read for this long
PATIENCE = 5.0  # a broken buffer must be caught within this
SCHEDULED_CAPACITY = 8
SCHEDULED_SAMPLES = 200


@functools.cache
def episode_ends(seed: int, n: int) -> np.ndarray:
    """``(n,)`` int8: how transition ``i`` ends (CONTINUES, TERMINATED or TRUNCATED)."""
    rng = np.random.default_rng(seed)
    kinds = np.zeros(n, np.int8)
    ends = np.cumsum(rng.integers(1, 9, size=n)) - 1  # episodes of 1 to 8 transitions
    ends = ends[ends < n]
    kinds[ends] = rng.integers(TERMINATED, TRUNCATED + 1, size=ends.size)
    return kinds


def write_stream(buffer: ReplayBuffer, kinds: np.ndarray, stop: Any, progress: Any) -> None:
    """Adds transitions ``0, 1, ...`` until ``stop`` is set; ``progress.value`` counts them."""
    for i, kind in enumerate(kinds.tolist()):
        if stop.is_set():
            return
        obs = np.full(OBS_DIM, i, np.float32)
        next_obs = np.full(OBS_DIM, i + 1 if kind == CONTINUES else -(i + 1), np.float32)
        extras = {"index": i, "odd": i % 2 == 1}
        buffer.add(obs, (i, -i), -i, next_obs, kind == TERMINATED, kind == TRUNCATED, extras)
        progress.value = i + 1


def write_in_child(buffer: ReplayBuffer, stop: Any, progress: Any) -> None:
    """Entry point of the writer process (``buffer`` arrives attached to the shared block)."""
    torch.set_num_threads(1)
    write_stream(buffer, episode_ends(SEED, MAX_TRANSITIONS), stop, progress)


def torn_rows(batch: Batch, kinds: np.ndarray, written: int) -> int:
    """How many rows of ``batch`` are not transitions that the first ``written`` adds wrote."""
    assert isinstance(batch.obs, torch.Tensor)
    assert isinstance(batch.next_obs, torch.Tensor)
    obs, next_obs = batch.obs.numpy(), batch.next_obs.numpy()
    i = obs[:, 0].astype(np.int64)
    kind = kinds[np.clip(i, 0, kinds.size - 1)]
    expected_next = np.where(kind == CONTINUES, i + 1, -(i + 1))
    ok = (i >= 0) & (i < written) & (obs == obs[:, :1]).all(axis=1)
    ok &= (next_obs == expected_next[:, None]).all(axis=1)
    ok &= (batch.action.numpy() == np.stack([i, -i], axis=1)).all(axis=1)
    ok &= batch.reward.numpy() == -i
    ok &= batch.terminated.numpy() == (kind == TERMINATED)
    ok &= batch.truncated.numpy() == (kind == TRUNCATED)
    ok &= batch.extras["index"].numpy() == i
    ok &= batch.extras["odd"].numpy() == (i % 2 == 1)
    return int((~ok).sum())


class Tally(NamedTuple):
    batches: int  # sampled
    torn: int  # rows
    written: int  # transitions added


def read_while_writing(
    buffer: ReplayBuffer, progress: Any, seconds: float, until_torn: bool = False
) -> Tally:
    """Samples for ``seconds`` (or until a torn row, if ``until_torn``) while a writer adds."""
    kinds = episode_ends(SEED, MAX_TRANSITIONS)
    batches = torn = 0
    deadline = time.monotonic() + seconds
    while time.monotonic() < deadline and not (until_torn and torn):
        batch = buffer.sample(BATCH)
        # Read after sampling: only add(progress) may not have returned yet.
        torn += torn_rows(batch, kinds, progress.value + 1)
        batches += 1
    return Tally(batches, torn, progress.value)


def wait_for(progress: Any, count: int, child: Any = None, timeout: float = 60.0) -> None:
    """Waits until the writer added ``count`` transitions (a failed child fails the test)."""
    deadline = time.monotonic() + timeout
    while progress.value < count:
        if child is not None and not child.is_alive():
            pytest.fail(f"the writer process exited early (exit code {child.exitcode})")
        assert time.monotonic() < deadline, f"the writer added {progress.value} in {timeout} s"
        time.sleep(0.01)


def run_with_thread(buffer: ReplayBuffer, seconds: float, until_torn: bool = False) -> Tally:
    """A writer thread adds to ``buffer`` while this thread samples it."""
    stop, progress, kinds = threading.Event(), Progress(), episode_ends(SEED, MAX_TRANSITIONS)
    writer = threading.Thread(target=write_stream, args=(buffer, kinds, stop, progress))
    writer.start()
    try:
        wait_for(progress, 2 * CAPACITY)
        return read_while_writing(buffer, progress, seconds, until_torn)
    finally:
        stop.set()
        writer.join()


def run_with_process(buffer: SharedReplayBuffer, seconds: float, until_torn: bool = False) -> Tally:
    """A writer process, attached to ``buffer``, adds while this process samples it."""
    context = multiprocessing.get_context("spawn")
    stop, progress = context.Event(), context.RawValue("q", 0)
    writer = context.Process(target=write_in_child, args=(buffer, stop, progress), daemon=True)
    writer.start()
    try:
        wait_for(progress, 2 * CAPACITY, writer)
        tally = read_while_writing(buffer, progress, seconds, until_torn)
    finally:
        stop.set()
        writer.join(timeout=30)
    assert writer.exitcode == 0, f"the writer process failed (exit code {writer.exitcode})"
    return tally


class Progress:
    """How many transitions a writer thread added (a ``RawValue`` does it across processes)."""

    value = 0


class Scheduler:
    """Lets a writer thread store into a buffer's storage only between the reader's reads.

    The writer's storage views are :class:`GatedStores`: each store waits for a permit. The
    reader's are :class:`GatedReads`: before each read (a ``take``, a counter) the reader
    grants some stores, as a seeded generator says, and waits until they are made. Only one
    of the two touches the storage at a time, so every sampled row is reproducible.
    """

    def __init__(self, seed: int) -> None:
        self.rng = np.random.default_rng(seed)
        self.permits, self.stored = threading.Semaphore(0), threading.Semaphore(0)
        self.gating = True

    def store(self, store: Callable[[], None]) -> None:
        """In the writer thread: waits for a permit, then stores."""
        if self.gating:
            assert self.permits.acquire(timeout=PATIENCE), "the reader stopped granting stores"
        store()
        self.stored.release()

    def grant(self, count: int) -> None:
        """In the reader thread: lets the writer make ``count`` stores, and waits for them."""
        for _ in range(count):
            self.permits.release()
        for _ in range(count):
            assert self.stored.acquire(timeout=PATIENCE), "the writer stopped storing"

    def before_read(self) -> None:
        """Mostly nothing or one store; now and then a burst of up to three adds."""
        draw = self.rng.random()
        self.grant(0 if draw < 0.7 else 1 if draw < 0.9 else int(self.rng.integers(2, 45)))

    def finish(self) -> None:
        """Lets the writer run freely (to see that it must stop)."""
        self.gating = False
        self.permits.release()


class GatedStores(np.ndarray):
    scheduler: Scheduler

    def __setitem__(self, key: Any, value: Any) -> None:
        self.scheduler.store(lambda: np.ndarray.__setitem__(self, key, value))


class GatedReads(np.ndarray):
    scheduler: Scheduler

    def __getitem__(self, key: Any) -> Any:
        self.scheduler.before_read()
        return np.ndarray.__getitem__(np.asarray(self), key)

    def take(self, *args: Any, **kwargs: Any) -> Any:
        self.scheduler.before_read()
        return np.ndarray.take(np.asarray(self), *args, **kwargs)


def gate(buffer: ReplayBuffer, kind: type[np.ndarray], scheduler: Scheduler) -> None:
    """Makes ``buffer`` reach its storage through views of ``kind``."""

    def view(array: np.ndarray) -> Any:
        gated = array.view(kind)
        gated.scheduler = scheduler
        return gated

    buffer._columns = {name: view(array) for name, array in buffer._columns.items()}
    names = buffer.layout.obs_columns()
    buffer._obs = {k: buffer._columns[n] for k, n in zip(buffer.layout.obs, names, strict=True)}
    buffer._counters = view(buffer._counters)


def run_scheduled(
    writer_cls: type[SharedReplayBuffer],
    reader_cls: type[SharedReplayBuffer],
    samples: int,
    until_torn: bool = False,
) -> Tally:
    """Samples ``samples`` batches while a writer adds, interleaved by a :class:`Scheduler`."""
    kinds, scheduler = episode_ends(SEED, MAX_TRANSITIONS), Scheduler(SEED)
    with make(writer_cls, SCHEDULED_CAPACITY) as writer:
        reader = reader_cls.attach(writer.handle, seed=SEED)
        gate(writer, GatedStores, scheduler)
        gate(reader, GatedReads, scheduler)
        stop, progress = threading.Event(), Progress()
        thread = threading.Thread(target=write_stream, args=(writer, kinds, stop, progress))
        thread.start()
        batches = torn = 0
        try:
            scheduler.grant(40 * SCHEDULED_CAPACITY)  # a few laps of the ring
            while batches < samples and not (until_torn and torn):
                torn += torn_rows(reader.sample(BATCH), kinds, progress.value + 1)
                batches += 1
        finally:
            stop.set()
            scheduler.finish()
            thread.join()
        reader.close()
    return Tally(batches, torn, progress.value)


# The broken protocols: each mixin undoes one step of rtrl.buffers.replay's.


def _redraw(buffer: Any, n: int, torn_of: Callable[[np.ndarray], np.ndarray]) -> Any:
    """``n`` gathered rows, those that ``torn_of(g)`` flags drawn again."""
    g = buffer._draw(n)
    rows = buffer._gather(g)
    torn = torn_of(g)
    if torn.any():
        fresh = _redraw(buffer, int(torn.sum()), torn_of)
        for name, column in rows.items():
            column[torn] = fresh[name]
    return rows


class _NoRecheck:
    """Keeps rows that the writer overwrote while they were gathered (no redraw)."""

    def _sample_rows(self: Any, n: int) -> dict[str, np.ndarray]:
        return self._gather(self._draw(n))


class _RecheckTooEarly:
    """Reads how far the writer has begun *before* gathering, not after."""

    def _sample_rows(self: Any, n: int) -> dict[str, np.ndarray]:
        begin = int(self._counters[BEGIN])  # and never again
        return _redraw(self, n, lambda g: g + self._slots <= begin)


class _RecheckAgainstHead:
    """Redraws the rows that completed adds overwrote, not those of the add in progress."""

    def _sample_rows(self: Any, n: int) -> dict[str, np.ndarray]:
        return _redraw(self, n, lambda g: g + self._slots <= int(self._counters[HEAD]))


class _RecheckOffByOne:
    """Misses the row whose slot the writer is claiming as its new next observation."""

    def _sample_rows(self: Any, n: int) -> dict[str, np.ndarray]:
        return _redraw(self, n, lambda g: g + self._slots < int(self._counters[BEGIN]))


class _EarlyPublish:
    """Publishes a transition (its valid flag and ``head``) before writing its rows."""

    def _claim(self: Any, g: int) -> None:
        super()._claim(g)  # type: ignore[misc]
        if g == self._counters[BEGIN]:  # the claim of the new next-observation slot
            self._columns["valid"][(g - 1) % self._slots] = True
            self._counters[HEAD] = g + 1


class NoRecheck(_NoRecheck, ReplayBuffer): ...


class RecheckTooEarly(_RecheckTooEarly, ReplayBuffer): ...


class NoRecheckShared(_NoRecheck, SharedReplayBuffer): ...


class RecheckTooEarlyShared(_RecheckTooEarly, SharedReplayBuffer): ...


class RecheckAgainstHeadShared(_RecheckAgainstHead, SharedReplayBuffer): ...


class RecheckOffByOneShared(_RecheckOffByOne, SharedReplayBuffer): ...


class EarlyPublishShared(_EarlyPublish, SharedReplayBuffer): ...


def make(cls: type[ReplayBuffer], capacity: int = CAPACITY) -> Any:
    return cls(OBS_SPACE, ACTION_SPACE, capacity, seed=SEED, extras=EXTRAS)


def test_a_reader_thread_never_samples_a_torn_row():
    tally = run_with_thread(make(ReplayBuffer), SECONDS)
    assert tally.torn == 0, f"{tally.torn} torn rows in {tally.batches} batches"
    assert tally.written > 20 * CAPACITY  # the ring wrapped while the reader sampled


def test_a_reader_process_never_samples_a_torn_row(monkeypatch):
    monkeypatch.setenv("OMP_NUM_THREADS", "1")  # the writer process inherits it
    with make(SharedReplayBuffer) as buffer:
        tally = run_with_process(buffer, SECONDS)
    assert tally.torn == 0, f"{tally.torn} torn rows in {tally.batches} batches"
    assert tally.written > 20 * CAPACITY


def test_a_reader_never_samples_a_torn_row_whatever_the_interleaving():
    tally = run_scheduled(SharedReplayBuffer, SharedReplayBuffer, SCHEDULED_SAMPLES)
    assert tally.torn == 0, f"{tally.torn} torn rows in {tally.batches} batches"
    assert tally.written > 20 * SCHEDULED_CAPACITY


@pytest.mark.parametrize(
    ("writer", "reader"),
    [
        (SharedReplayBuffer, NoRecheckShared),
        (SharedReplayBuffer, RecheckTooEarlyShared),
        (SharedReplayBuffer, RecheckAgainstHeadShared),
        (SharedReplayBuffer, RecheckOffByOneShared),
        (EarlyPublishShared, SharedReplayBuffer),
    ],
)
def test_some_interleaving_tears_rows_of_a_broken_protocol(writer, reader):
    tally = run_scheduled(writer, reader, 10 * SCHEDULED_SAMPLES, until_torn=True)
    assert tally.torn > 0, f"no torn row in {tally.batches} batches"


@pytest.mark.parametrize("broken", [NoRecheck, RecheckTooEarly])
def test_a_free_running_writer_tears_rows_of_a_broken_reader(broken):
    tally = run_with_thread(make(broken), PATIENCE, until_torn=True)
    assert tally.torn > 0, f"no torn row in {tally.batches} batches of a {broken.__name__}"


@pytest.mark.slow
def test_a_writer_process_tears_rows_of_a_broken_reader(monkeypatch):
    monkeypatch.setenv("OMP_NUM_THREADS", "1")
    with make(NoRecheckShared) as buffer:
        tally = run_with_process(buffer, PATIENCE, until_torn=True)
    assert tally.torn > 0, f"no torn row in {tally.batches} batches"


def test_the_stream_has_episodes_of_one_transition():
    kinds = episode_ends(SEED, 10_000)
    ends = np.flatnonzero(kinds)
    assert (np.diff(ends) == 1).any()  # an episode of length 1
    assert {TERMINATED, TRUNCATED} <= set(kinds[ends].tolist())
