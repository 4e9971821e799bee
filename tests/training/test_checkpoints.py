"""Checkpoints at any step: when they are taken, replay of the episode in progress and its
fallback, format versions, and durability (fsync, a full disk)."""

from __future__ import annotations

import errno
import json
import os
import shutil
import warnings
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
import pytest
import torch
from gymnasium import spaces

from rtrl.buffers import BufferStore, ReplayBuffer, persistence
from rtrl.durable import write_json_atomic
from rtrl.envs import make_env
from rtrl.training import checkpoint as checkpoint_module
from rtrl.training.checkpoint import (
    CHUNK_FOLDER,
    CheckpointError,
    latest_checkpoint,
    load_state,
    save_checkpoint,
)
from rtrl.training.loop import ReplayWarning, train
from tests.training.runlib import checkpoint_steps, metrics_without_time, tiny_spec, with_train


def saved_steps(monkeypatch: pytest.MonkeyPatch) -> list[int]:
    """Record the step of every checkpoint the loop writes from now on."""
    steps: list[int] = []
    save = checkpoint_module.save_checkpoint

    def recording(folder: Path, step: int, *args: Any) -> Path:
        steps.append(step)
        return save(folder, step, *args)

    monkeypatch.setattr("rtrl.training.lifecycle.save_checkpoint", recording)
    return steps


def test_checkpoints_at_multiples_of_the_interval_and_at_the_end(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    steps = saved_steps(monkeypatch)
    spec = tiny_spec(tmp_path / "run", steps=500)  # 500 is mid-episode (200-step episodes)
    with warnings.catch_warnings():
        warnings.simplefilter("error", ReplayWarning)  # Pendulum replays exactly
        train(spec)
    assert steps == [170, 340, 500]
    checkpoint = latest_checkpoint(spec.run_dir / "checkpoint")
    assert checkpoint is not None
    assert checkpoint.name == "step-0000000500"
    loop = load_state(checkpoint)["loop"]
    assert loop["step"] == 500
    assert loop["episode"] == 2
    current = loop["current"]
    assert current["length"] == 100
    assert current["actions"].shape == (100, 1)
    assert current["seed"] != 0

    steps.clear()  # extended, the schedule stays on the multiples of the interval
    train(with_train(spec, steps=900))
    assert steps == [510, 680, 850, 900]


def test_a_signal_checkpoints_at_the_step_it_arrived_and_resumes_exactly(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    import signal

    from rtrl.training.loop import Trainer

    reference = tiny_spec(tmp_path / "reference", steps=500)
    train(reference)
    spec = with_train(reference, out=str(tmp_path / "run"), checkpoint_every=100_000)
    update = Trainer._update

    def update_then_signal(self: Trainer) -> None:
        update(self)
        if self.state.step == 237:
            os.kill(os.getpid(), signal.SIGTERM)

    with monkeypatch.context() as patch:
        patch.setattr(Trainer, "_update", update_then_signal)
        result = train(spec)
    assert (result.status, result.step) == ("interrupted", 237)
    assert checkpoint_steps(spec.run_dir) == [237]
    assert train(spec).status == "finished"
    expected = metrics_without_time(reference.run_dir / "metrics.csv")
    assert metrics_without_time(spec.run_dir / "metrics.csv") == expected


class Unreplayable(gym.Env[np.ndarray, np.ndarray]):
    """Its observations count the resets this instance has had: state kept across resets,
    so a fresh instance given the same seed and actions does not reproduce an episode."""

    observation_space = spaces.Box(-np.inf, np.inf, (2,), np.float32)
    action_space = spaces.Box(-1.0, 1.0, (1,), np.float32)

    def __init__(self) -> None:
        self.resets = 0

    def reset(self, *, seed: int | None = None, options: Any = None) -> tuple[np.ndarray, dict]:
        super().reset(seed=seed)
        self.resets, self.t = self.resets + 1, 0
        return self._obs(), {}

    def step(self, action: np.ndarray) -> tuple[np.ndarray, float, bool, bool, dict]:
        self.t += 1
        return self._obs(), float(action[0]), False, False, {}

    def _obs(self) -> np.ndarray:
        return np.array([self.resets, self.t], np.float32)


gym.register("rtrl-test/Unreplayable-v0", entry_point=Unreplayable, max_episode_steps=50)


def test_an_unreplayable_env_warns_once_and_checkpoints_at_episode_boundaries(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    steps = saved_steps(monkeypatch)
    spec = tiny_spec(
        tmp_path / "run", env="rtrl-test/Unreplayable-v0", steps=190, checkpoint_every=30
    )
    with pytest.warns(ReplayWarning, match="rtrl-test/Unreplayable-v0 is not replayable") as w:
        train(spec)
    assert len(w) == 1
    # The first episode replays (a fresh instance also counts one reset), so 30 is kept;
    # from 60 on replays fail: 60, 120, 180 wait for the episode ends; the end is kept.
    assert steps == [30, 100, 150, 190]
    assert load_state(latest_checkpoint(spec.run_dir / "checkpoint"))["loop"]["replayable"] is False

    extended = with_train(spec, steps=260)
    with pytest.warns(ReplayWarning, match="continues from a new episode"):
        assert train(extended).status == "finished"
    loop = load_state(latest_checkpoint(spec.run_dir / "checkpoint"))["loop"]
    # Episodes 0–2 ended; 3 (40 steps at 190) was dropped at the resume; 4 ran 190–240.
    assert loop["episode"] == 5
    assert loop["current"]["length"] == 20


def rewrite_state(checkpoint: Path, change: Any) -> None:
    state = torch.load(checkpoint / "state.pt", weights_only=True)
    torch.save(change(state), checkpoint / "state.pt")


def test_resume_checks_the_replayed_observation(tmp_path: Path) -> None:
    spec = tiny_spec(tmp_path / "run", steps=300)
    train(spec)
    checkpoint = latest_checkpoint(spec.run_dir / "checkpoint")
    assert checkpoint is not None

    def tamper(state: dict[str, Any]) -> dict[str, Any]:
        state["loop"]["current"]["observation"][0] += 1e-6
        return state

    rewrite_state(checkpoint, tamper)
    with pytest.warns(ReplayWarning, match="did not reproduce the observation after 100 steps"):
        train(with_train(spec, steps=350))
    loop = load_state(latest_checkpoint(spec.run_dir / "checkpoint"))["loop"]
    assert (loop["episode"], loop["current"]["length"]) == (2, 50)


def as_format_1(state: dict[str, Any]) -> dict[str, Any]:
    """What rtrl 0.1.0 wrote at the same episode boundary."""
    del state["rtrl_version"], state["loop"]["current"], state["loop"]["replayable"]
    return {**state, "format_version": 1}


def as_format_1_buffer(spec: Any, checkpoint: Path) -> None:
    """Replace the checkpoint's buffer by the ``buffer.npz`` rtrl 0.1 wrote: obs and
    next_obs stored apart, float32 flags (buffer file format 1)."""
    env = make_env(spec.env)
    buffer = ReplayBuffer(env.observation_space, env.action_space, spec.train.buffer_capacity)
    BufferStore(checkpoint.parent / CHUNK_FOLDER).load(buffer, checkpoint / "buffer.json")
    (checkpoint / "buffer.json").unlink()
    shutil.rmtree(checkpoint.parent / CHUNK_FOLDER)
    held = buffer.contents()
    columns = {
        "obs": held["obs"],
        "next_obs": held["next_obs"],
        "action": held["action"],
        "reward": held["reward"],
        "terminated": held["terminated"].astype(np.float32),
        "truncated": held["truncated"].astype(np.float32),
    }
    header = {
        "format_version": 1,
        "capacity": buffer.capacity,
        "size": len(buffer),
        "pos": len(buffer),
        "rng_state": buffer._rng.bit_generator.state,
        "fields": [[k, list(v.shape[1:]), v.dtype.str] for k, v in columns.items()],
    }
    members = {str(i): rows for i, rows in enumerate(columns.values())}
    with open(checkpoint / "buffer.npz", "wb") as file:
        np.savez(file, meta=np.array(json.dumps(header)), **members)


def test_a_format_1_checkpoint_resumes_exactly(tmp_path: Path) -> None:
    reference = tiny_spec(tmp_path / "reference", steps=800, checkpoint_every=200)
    train(reference)
    spec = with_train(reference, out=str(tmp_path / "run"), steps=400)  # ends at a boundary
    train(spec)
    checkpoint = latest_checkpoint(spec.run_dir / "checkpoint")
    assert checkpoint is not None
    assert checkpoint.name == "step-0000000400"
    rewrite_state(checkpoint, as_format_1)
    as_format_1_buffer(spec, checkpoint)
    (spec.run_dir / "finished.json").unlink()
    with warnings.catch_warnings():
        warnings.simplefilter("error", ReplayWarning)
        assert train(with_train(spec, steps=800)).status == "finished"
    got = metrics_without_time(spec.run_dir / "metrics.csv")
    assert got == metrics_without_time(reference.run_dir / "metrics.csv")


def test_an_unknown_format_is_refused_naming_the_rtrl_that_wrote_it(tmp_path: Path) -> None:
    spec = tiny_spec(tmp_path / "run", steps=200)
    train(spec)
    checkpoint = latest_checkpoint(spec.run_dir / "checkpoint")
    assert checkpoint is not None
    rewrite_state(checkpoint, lambda s: {**s, "format_version": 7, "rtrl_version": "9.1.0"})
    with pytest.raises(CheckpointError, match=r"format version 7 \(written by rtrl 9\.1\.0\)"):
        train(with_train(spec, steps=400))


def test_a_full_disk_keeps_the_previous_checkpoint(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    from rtrl.cli import main
    from tests.training.runlib import TINY_FLAGS

    write_rows = persistence.write_rows

    def full_after_170(file: Any, buffer: ReplayBuffer, *args: Any, **kwargs: Any) -> None:
        if len(buffer) > 170:
            file.write(b"partial")
            raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC), file.name)
        write_rows(file, buffer, *args, **kwargs)

    run_dir = tmp_path / "run"
    args = ["train", "sac", *TINY_FLAGS, "--threads", "1", "--steps", "400", "--out", str(run_dir)]
    with monkeypatch.context() as patch:
        patch.setattr(persistence, "write_rows", full_after_170)
        assert main(args) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1
    assert "No space left on device" in err
    assert "the checkpoint at step 170 is kept" in err
    checkpoint = run_dir / "checkpoint"
    assert sorted(p.name for p in checkpoint.iterdir()) == ["buffer", "step-0000000170"]
    # no partial chunk is left: only the rows of the checkpoint at 170
    assert [p.name for p in (checkpoint / "buffer").iterdir()] == [
        "chunk-000000000000-000000000171.npz"
    ]
    assert main(args) == 0  # space again: it resumes from 170 and finishes


def fsync_recorder(monkeypatch: pytest.MonkeyPatch) -> list[str]:
    """Record the path of everything fsynced from now on (and still fsync it)."""
    paths: list[str] = []
    fsync = os.fsync

    def recording(fd: int) -> None:
        paths.append(os.readlink(f"/proc/self/fd/{fd}"))
        fsync(fd)

    monkeypatch.setattr(os, "fsync", recording)
    return paths


def test_a_checkpoint_is_durable_before_the_previous_one_goes(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    folder = tmp_path / "checkpoint"
    box = spaces.Box(-1.0, 1.0, (2,), np.float32)
    buffer, store = ReplayBuffer(box, box, capacity=100), BufferStore(folder / CHUNK_FOLDER)
    x = np.zeros(2, np.float32)
    buffer.add(x, x, 0.0, x + 0.5, False, False)
    save_checkpoint(folder, 10, {"x": 1}, lambda path: store.save(buffer, path))
    buffer.add(x + 0.5, x, 0.0, x + 0.25, False, False)
    paths = fsync_recorder(monkeypatch)
    seen_during_save: list[Path | None] = []

    def save_buffer(path: Path) -> None:
        seen_during_save.append(latest_checkpoint(folder))
        store.save(buffer, path)

    final = save_checkpoint(folder, 20, {"x": 2}, save_buffer)
    assert seen_during_save == [folder / "step-0000000010"]  # the old one is valid meanwhile
    tmp, chunks = str(folder / ".tmp-20"), str(folder / CHUNK_FOLDER)
    chunk = f"{chunks}/chunk-000000000002-000000000003.npz.tmp"
    # the new chunk, then the manifest, then the checkpoint folder, before the one rename
    assert paths == [
        f"{tmp}/state.pt",
        chunk,
        chunks,
        f"{tmp}/buffer.json.tmp",
        tmp,
        tmp,
        str(folder),
    ]
    assert sorted(p.name for p in folder.iterdir()) == [CHUNK_FOLDER, final.name]
    assert load_state(final)["x"] == 2


def test_a_second_checkpoint_at_the_same_step_replaces_the_first_safely(tmp_path: Path) -> None:
    folder = tmp_path / "checkpoint"
    save_checkpoint(folder, 10, {"x": 1}, lambda path: path.write_bytes(b"1"))
    second = save_checkpoint(folder, 10, {"x": 2}, lambda path: path.write_bytes(b"2"))
    assert latest_checkpoint(folder) == second
    assert [p.name for p in folder.iterdir()] == [second.name]
    assert load_state(second)["x"] == 2

    def fail(path: Path) -> None:
        raise OSError(errno.ENOSPC, "No space left on device")

    with pytest.raises(CheckpointError, match="the checkpoint at step 10 is kept"):
        save_checkpoint(folder, 10, {"x": 3}, fail)
    assert latest_checkpoint(folder) == second


def test_json_files_are_written_durably(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    paths = fsync_recorder(monkeypatch)
    write_json_atomic(tmp_path / "config.json", {"a": 1})
    assert paths == [str(tmp_path / "config.json.tmp"), str(tmp_path)]
    assert (tmp_path / "config.json").read_text() == '{\n  "a": 1\n}\n'


def test_an_unreplayable_env_resumes_between_episodes_without_losing_one(tmp_path: Path) -> None:
    spec = tiny_spec(
        tmp_path / "run", env="rtrl-test/Unreplayable-v0", steps=170, checkpoint_every=1000
    )
    with pytest.warns(ReplayWarning, match="is not replayable"):
        train(with_train(spec, steps=120))  # the final checkpoint checks its replay too
    loop = load_state(latest_checkpoint(spec.run_dir / "checkpoint"))["loop"]
    assert (loop["replayable"], loop["current"]["length"]) == (False, 20)
    with pytest.warns(ReplayWarning, match="not replayable; the run continues from a new"):
        train(spec)  # 120 → 170: episode 2 is dropped, 3 runs 120–170 and ends
    with warnings.catch_warnings():
        warnings.simplefilter("error", ReplayWarning)
        train(with_train(spec, steps=190))  # from the boundary at 170: a reset, no warning
    loop = load_state(latest_checkpoint(spec.run_dir / "checkpoint"))["loop"]
    assert (loop["episode"], loop["current"]["length"]) == (4, 20)
