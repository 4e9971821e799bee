"""The learner in its own process: it trains from the shared buffer, publishes versioned
snapshots that equal its agent, sends metrics, its state, its errors and its non-finite
losses back, stops in time, leaves nothing behind when its parent is killed; the seqlock
never hands out a half-written snapshot; and make_learner falls back to a thread.

Each test that starts a child pays its start (a second Python importing torch: seconds on
a busy machine), so the tests start as few as they can."""

from __future__ import annotations

import contextlib
import json
import math
import multiprocessing
import os
import select
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import torch

from rtrl.agents import RTAC, RTACConfig
from rtrl.buffers import ReplayBuffer, SharedReplayBuffer, shared
from rtrl.envs import EnvConfig, make_env
from rtrl.envs.seeding import derive_seed
from rtrl.nn.numpy_policy import NumpyPolicy
from rtrl.realtime.learner import Learner, Snapshot, SnapshotBoard, SnapshotPolicy
from rtrl.realtime.learners import make_learner
from rtrl.realtime.process_learner import ProcessLearner, SyncPoint
from rtrl.realtime.shared_board import SharedSnapshotBoard, SnapshotBlock

TINY = RTACConfig(hidden_sizes=(16, 16), batch_size=32)
ROOT = Path(__file__).resolve().parents[2]


class FlakyRTAC(RTAC):
    """RTAC whose update number ``hang_at`` hangs, ``fail_at`` raises, and from ``nan_from``
    on reports a NaN critic loss (a class the child can import to unpickle the agent)."""

    hang_at: int | None = None
    hang_flag: str | None = None
    """A file the hanging update creates first (the test then knows the child hangs)."""
    fail_at: int | None = None
    nan_from: int | None = None
    calls = 0

    def update(self, batch):
        self.calls += 1
        if self.calls == self.hang_at:
            if self.hang_flag is not None:
                Path(self.hang_flag).touch()
            time.sleep(600)
        if self.calls == self.fail_at:
            raise ValueError(f"boom at update {self.calls}")
        metrics = super().update(batch)
        if self.nan_from is not None and self.calls >= self.nan_from:
            metrics["train/loss_critic"] = torch.tensor(float("nan"))
        return metrics


def parts(agent_class=RTAC, **flaky):
    """Pendulum's real-time env, an agent, a shared buffer of 300 transitions and a board."""
    env = make_env(EnvConfig(id="Pendulum-v1"))
    agent = agent_class.from_env(TINY, env, seed=0)
    for name, value in flaky.items():
        setattr(agent, name, value)
    buffer = SharedReplayBuffer(env.observation_space, env.action_space, 1000, seed=0)
    obs, _ = env.reset(seed=0)
    env.action_space.seed(0)
    for _ in range(300):
        action = env.action_space.sample()
        next_obs, reward, terminated, truncated, _ = env.step(action)
        buffer.add(obs, action, float(reward), next_obs, terminated, truncated)
        obs = next_obs if not (terminated or truncated) else env.reset()[0]
    board = SharedSnapshotBoard(agent.numpy_policy(seed=0), seed=0)
    return env, agent, buffer, board


@pytest.fixture
def closing():
    """Stops the learners and closes the buffers and boards it is given, however a test ends."""
    things = []
    yield things.append
    for thing in reversed(things):
        if isinstance(thing, ProcessLearner):
            with contextlib.suppress(RuntimeError):
                thing.stop(timeout=10)
        else:
            thing.close()


def wait_until(learner, condition, timeout=90.0):
    """Poll ``condition`` while ``learner.check()`` says the child is well."""
    deadline = time.monotonic() + timeout
    while not condition():
        learner.check()
        assert time.monotonic() < deadline, "the learner's process took too long"
        time.sleep(0.01)


def same_layers(first, second):
    return all(
        np.array_equal(w, v) and np.array_equal(b, c)
        for (w, b), (v, c) in zip(first.layers, second.layers, strict=True)
    )


def test_the_child_trains_publishes_its_agent_sends_metrics_and_state_and_resumes(closing):
    env, agent, buffer, board = parts()
    closing(buffer), closing(board)
    allowed = [20]
    learner = ProcessLearner(agent, buffer, board, 32, 100, publish_every=2,
                             budget=lambda: allowed[0])  # fmt: skip
    closing(learner)
    untrained = board.latest
    learner.start(threads=1)
    wait_until(learner, lambda: learner.updates >= 20)
    time.sleep(0.2)
    learner.check()
    assert learner.updates == 20  # the budget, sent by check(), holds the child there
    snapshot = board.latest
    assert snapshot.version == 10  # a snapshot every 2 updates
    noise = np.random.default_rng(derive_seed(0, "snapshot", 10))
    assert snapshot.policy.rng.bit_generator.state == noise.bit_generator.state
    action = SnapshotPolicy(board)(env.observation_space.sample())
    assert action.shape == (1,)
    assert np.isfinite(action).all()

    state = learner.agent_state()  # between two updates: the agent at version 10
    child = RTAC.from_env(TINY, env, seed=1)
    child.load_state_dict(state)
    assert same_layers(snapshot.policy, child.numpy_policy())
    assert not same_layers(snapshot.policy, untrained.policy)
    assert state["optimizer"]["state"]  # Adam's moments came along
    sums, count = learner.take_metrics()  # agent_state flushed them first
    assert count == 20
    assert "train/loss_critic" in sums
    assert set(sums) <= set(RTAC.metric_keys)
    assert all(isinstance(v, float) and math.isfinite(v) for v in sums.values())
    assert learner.finite()
    assert learner.take_metrics() == ({}, 0)

    allowed[0] = 30
    wait_until(learner, lambda: learner.updates >= 30)
    started = time.perf_counter()
    learner.stop(timeout=30)
    assert time.perf_counter() - started < 30
    assert not learner.running
    assert multiprocessing.active_children() == []
    assert board.latest.version == 15
    assert same_layers(board.latest.policy, agent.numpy_policy())  # stop synced the agent

    allowed[0] = 34  # a restart continues the updates, the versions and the training
    ours = os.environ.get("OMP_NUM_THREADS")
    learner.start(threads=2)
    assert os.environ.get("OMP_NUM_THREADS") == ours
    wait_until(learner, lambda: learner.updates >= 34)
    environ = Path(f"/proc/{learner.pid}/environ")
    if environ.exists():  # Linux: the child was started with its thread counts
        variables = environ.read_bytes().split(b"\0")
        assert b"OMP_NUM_THREADS=2" in variables
        assert b"MKL_NUM_THREADS=2" in variables
    assert learner.sync_agent() == SyncPoint(34, 17)
    assert same_layers(board.latest.policy, agent.numpy_policy())
    learner.stop(timeout=30)


def test_a_nan_loss_and_then_the_childs_traceback_come_back(closing):
    _, agent, buffer, board = parts(FlakyRTAC, nan_from=3, fail_at=6)
    closing(buffer), closing(board)
    learner = ProcessLearner(agent, buffer, board, 32, 100)
    closing(learner)
    learner.start()
    with pytest.raises(RuntimeError, match="the learner failed: ValueError: boom at update 6") as e:
        wait_until(learner, lambda: False)
    child_traceback = str(e.value.__cause__)
    assert "Traceback" in child_traceback
    assert "in update" in child_traceback
    assert not learner.finite()  # updates 3 to 5 reported NaN
    sums, count = learner.take_metrics()
    assert count == 5
    assert math.isnan(sums["train/loss_critic"])
    assert learner.updates == 5
    with pytest.raises(RuntimeError, match="boom at update 6"):
        learner.stop(timeout=10)  # as the thread learner's stop: the error again
    assert not learner.running
    assert multiprocessing.active_children() == []


def test_stop_ends_a_hung_child_within_its_timeout(closing, tmp_path):
    flag = tmp_path / "hung"
    _, agent, buffer, board = parts(FlakyRTAC, hang_at=3, hang_flag=str(flag))
    closing(buffer), closing(board)
    learner = ProcessLearner(agent, buffer, board, 32, 100)
    closing(learner)
    learner.start()
    wait_until(learner, flag.exists)  # inside the hanging update (a loaded machine is slow)
    started = time.perf_counter()
    with pytest.raises(RuntimeError, match=r"did not stop within 1\.0 s and was killed"):
        learner.stop(timeout=1.0)
    assert time.perf_counter() - started < 6  # 1 s, then terminate (then kill after 2 s)
    assert not learner.running
    assert multiprocessing.active_children() == []


KILLED_PARENT = """
import json, sys, time
sys.path.insert(0, {root!r})
from multiprocessing import resource_tracker
from rtrl.realtime.process_learner import ProcessLearner
from tests.realtime.test_process_learner import parts
_, agent, buffer, board = parts()
learner = ProcessLearner(agent, buffer, board, 32, 100)
learner.start()
while learner.updates == 0:
    learner.check()
    time.sleep(0.01)
names = [buffer.handle.name, board.handle.name]
tracker = getattr(resource_tracker._resource_tracker, "_pid", None)
print(json.dumps({{"child": learner.pid, "tracker": tracker, "names": names}}), flush=True)
time.sleep(600)
"""


def gone(pid):
    """The process ``pid`` has exited (a zombie waiting for a reaper counts as exited)."""
    try:
        os.kill(pid, 0)
        return Path(f"/proc/{pid}/stat").read_text().split(")")[-1].split()[0] == "Z"
    except (ProcessLookupError, FileNotFoundError):
        return True


@pytest.mark.skipif(not Path(shared.SHM_DIR).is_dir(), reason="needs /dev/shm")
def test_a_killed_parent_leaves_no_process_and_no_shared_memory():
    script = KILLED_PARENT.format(root=str(ROOT))
    parent = subprocess.Popen([sys.executable, "-c", script], stdout=subprocess.PIPE, cwd=ROOT)
    try:
        ready, _, _ = select.select([parent.stdout], [], [], 120)
        assert ready, "the parent did not start its learner"
        line = parent.stdout.readline()
        assert line, "the parent failed"
        started = json.loads(line)
        assert all((Path(shared.SHM_DIR) / name).exists() for name in started["names"])
    finally:
        parent.send_signal(signal.SIGKILL)
        parent.wait()
        parent.stdout.close()
    others = [pid for pid in (started["child"], started["tracker"]) if pid is not None]
    deadline = time.monotonic() + 30
    while not all(gone(pid) for pid in others) and time.monotonic() < deadline:
        time.sleep(0.05)
    assert gone(started["child"]), "the learner's process outlived its parent"
    assert all(gone(pid) for pid in others), "the resource tracker outlived them"
    left = [name for name in started["names"] if (Path(shared.SHM_DIR) / name).exists()]
    assert left == []


def small_board(values=(0.0, 0.0)):
    """A board of a 2 → 2 policy, its weights and biases all ``values[0]`` / ``values[1]``."""
    layers = [(np.full((2, 2), values[0], np.float32), np.full(2, values[1], np.float32))]
    return SharedSnapshotBoard(NumpyPolicy(layers, seed=0), seed=3)


def test_a_reader_keeps_the_previous_snapshot_while_a_write_is_under_way(closing):
    board = small_board()
    closing(board)
    writer = SnapshotBlock.attach(board.handle)
    closing(writer)
    before = board.latest
    seen = []

    class Spying:  # the last array of a write: the reader looks while the others are new
        def __array__(self, dtype=None, copy=None):
            seen.append((writer.seq, board.latest))
            return np.full(2, 7.0, np.float32)

    writer.write([np.full((2, 2), 7.0, np.float32), Spying()], version=1)
    (seq, snapshot) = seen[0]
    assert seq % 2 == 1
    assert snapshot is before
    after = board.latest
    assert after.version == 1
    assert writer.seq == seq + 1
    assert all((array == 7.0).all() for array in after.policy.layers[0])
    assert board.latest is after  # built once per version
    assert after.policy.rng.bit_generator.state == (
        np.random.default_rng(derive_seed(3, "snapshot", 1)).bit_generator.state
    )


def hammer(handle, seconds):
    """Write versions 1, 2, ... into the block of ``handle`` for ``seconds`` (a writer
    process: every array of version ``v`` is full of ``v``)."""
    block = SnapshotBlock.attach(handle)
    arrays = [np.empty(spec.shape, spec.dtype) for spec in handle.specs]
    version, end = 0, time.monotonic() + seconds
    while time.monotonic() < end:
        version += 1
        for array in arrays:
            array.fill(version)
        block.write(arrays, version)
    block.close()


def of_one_write(arrays):
    """The ends of every array hold one value (a copy made while no write overlapped it)."""
    return len({float(a.flat[end]) for a in arrays for end in (0, -1)}) == 1


def test_a_writer_process_never_hands_a_reader_a_torn_snapshot(closing):
    layers = [(np.zeros((64, 512), np.float32), np.zeros(512, np.float32))] * 2
    layers[1] = (np.zeros((512, 2), np.float32), np.zeros(2, np.float32))
    board = SharedSnapshotBoard(NumpyPolicy(layers), seed=0)
    closing(board)
    reader = SnapshotBlock.attach(board.handle)
    closing(reader)
    writer = multiprocessing.get_context("spawn").Process(target=hammer, args=(board.handle, 2.0))
    writer.start()
    torn = accepted = refused = 0
    try:
        deadline = time.monotonic() + 60
        while reader.version == 0:  # the writer is up
            assert time.monotonic() < deadline, "the writer did not start"
            time.sleep(0.01)
        while writer.is_alive():
            # the control: a copy without the seqlock, torn if a write overlapped it
            torn += not of_one_write([np.array(view) for view in reader._views])
            read = reader.read()
            if read is None:
                refused += 1
                continue
            _, version, arrays = read
            assert all((array == version).all() for array in arrays), "a torn snapshot"
            accepted += 1
            latest = board.latest
            assert all((a == latest.version).all() for a in latest.policy.layers[0])
    finally:
        writer.join()
    print(f"unchecked copies torn {torn}, reads accepted {accepted}, refused {refused}")
    assert writer.exitcode == 0
    assert accepted > 0
    assert torn > 0, "no unchecked copy was torn: the race never happened"
    assert refused > 0


def test_closing_a_board_unlinks_its_block_and_keeps_the_last_snapshot():
    board = small_board()
    name = board.handle.name
    assert (Path(shared.SHM_DIR) / name).exists()
    latest = board.latest
    board.close()
    assert not (Path(shared.SHM_DIR) / name).exists()
    assert board.latest is latest
    with pytest.raises(ValueError, match="closed"):
        board.publish(latest.policy)


def test_the_thread_learner_and_a_restored_run_write_a_shared_board(closing):
    _, agent, buffer, board = parts()
    closing(buffer), closing(board)
    learner = Learner(agent, buffer, board, 32, 100, publish_every=2)
    assert learner.run(4) == 4
    assert board.latest.version == 2
    assert same_layers(board.latest.policy, agent.numpy_policy())
    restored = Snapshot(7, agent.numpy_policy(seed=1))
    board.latest = restored  # a resumed run's snapshot, under its version
    assert board.latest == restored  # the very policy given
    reader = SnapshotBlock.attach(board.handle)  # what a learner process maps
    closing(reader)
    assert reader.version == 7
    assert reader.read()[1] == 7


def test_the_process_learner_refuses_what_it_cannot_run(closing):
    env, agent, buffer, board = parts()
    closing(buffer), closing(board)
    plain = ReplayBuffer(env.observation_space, env.action_space, 10)
    with pytest.raises(TypeError, match="SharedReplayBuffer"):
        ProcessLearner(agent, plain, board, 32, 1)
    with pytest.raises(TypeError, match="SharedSnapshotBoard"):
        ProcessLearner(agent, buffer, SnapshotBoard(None), 32, 1)
    with pytest.raises(ValueError, match="publish_every"):
        ProcessLearner(agent, buffer, board, 32, 1, publish_every=0)
    with pytest.raises(ValueError, match="numpy policies: conv networks"):
        ProcessLearner(NoNumpyPolicy(), buffer, board, 32, 1)
    with pytest.raises(NotImplementedError, match="thread Learner"):
        ProcessLearner(agent, buffer, board, 32, 1).run(1)


class NoNumpyPolicy:
    def numpy_policy(self, seed=None):
        raise ValueError("conv networks have no numpy form")


def test_make_learner_falls_back_to_a_thread_saying_why(monkeypatch, closing):
    env = make_env(EnvConfig(id="Pendulum-v1"))
    agent = RTAC.from_env(TINY, env, seed=0)
    first = Snapshot(0, agent.numpy_policy(seed=0))

    def new_buffer(cls):
        return cls(env.observation_space, env.action_space, 10_000, seed=0)

    learner, note = make_learner("process", agent, new_buffer, first, 32, 100, seed=0)
    closing(learner.buffer), closing(learner.board)
    assert isinstance(learner, ProcessLearner)
    assert note is None
    assert isinstance(learner.buffer, SharedReplayBuffer)

    monkeypatch.setattr(shared, "shm_available_bytes", lambda: 100_000)  # Docker's is 64 MB
    learner, note = make_learner("process", agent, new_buffer, first, 32, 100, seed=0)
    assert isinstance(learner, Learner)
    assert type(learner.buffer) is ReplayBuffer
    assert isinstance(learner.board, SnapshotBoard)
    assert learner.board.latest == first
    assert note.startswith("a learner thread, not a process: ")
    assert "/dev/shm" in note
    assert "\n" not in note
    assert learner.seed == derive_seed(0, "snapshot")  # the thread learner's seeds, as before

    learner, note = make_learner("process", NoNumpyPolicy(), new_buffer, first, 32, 100)
    assert isinstance(learner, Learner)
    assert "conv networks" in note
    learner, note = make_learner("thread", agent, new_buffer, first, 32, 100)
    assert isinstance(learner, Learner)
    assert note is None
    with pytest.raises(ValueError, match="'thread', 'process' or 'ray'"):
        make_learner("fork", agent, new_buffer, first, 32, 100)
