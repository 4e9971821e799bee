"""The replay buffer in checkpoints: only the new rows are written, resumes are exact (a
wrapped ring, a MuJoCo task), a finished run may drop its buffer."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import pytest

from rtrl.buffers import BufferStore, SlotLayout
from rtrl.envs import make_env
from rtrl.training.checkpoint import CHUNK_FOLDER, latest_checkpoint
from rtrl.training.evaluate_run import load_run_agent
from rtrl.training.loop import train
from rtrl.training.run_dir import RunDirError
from rtrl.training.spec import buffer_bytes
from tests.training.runlib import checkpoint_steps, metrics_without_time, tiny_spec, with_train


def chunks(run_dir: Path) -> list[str]:
    return sorted(p.name for p in (run_dir / "checkpoint" / CHUNK_FOLDER).iterdir())


def test_each_checkpoint_writes_the_rows_added_since_the_previous_one(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    written: list[tuple[int, int]] = []
    save = BufferStore.save

    def recording(self: BufferStore, buffer: Any, manifest: Any) -> int:
        size = save(self, buffer, manifest)
        written.append((buffer.added, size))
        return size

    monkeypatch.setattr(BufferStore, "save", recording)
    spec = tiny_spec(tmp_path / "run", steps=800)  # checkpoints at 170, 340, 510, 680, 800
    train(spec)
    env = make_env(spec.env)
    per_slot = SlotLayout.of(env.observation_space, env.action_space).slot_bytes()
    assert per_slot == 4 * 4 + 4 + 4 + 3  # Pendulum in real time: 3 + 1 floats
    added = [head for head, _ in written]
    # one slot per step, and one per episode started (200-step episodes)
    assert added == [171, 342, 513, 684, 804]
    rows = [b - a for a, b in zip([0, *added], added, strict=False)]
    for new_rows, (_, size) in zip(rows, written, strict=True):
        # the rows, plus a few KB of metadata and manifest: not the 5 000-slot buffer
        assert new_rows * per_slot < size < new_rows * per_slot + 5_000
    assert chunks(spec.run_dir) == [
        "chunk-000000000000-000000000171.npz",
        "chunk-000000000171-000000000342.npz",
        "chunk-000000000342-000000000513.npz",
        "chunk-000000000513-000000000684.npz",
        "chunk-000000000684-000000000804.npz",
    ]


def test_a_wrapped_ring_resumes_exactly_and_keeps_only_live_chunks(tmp_path: Path) -> None:
    small = {"buffer_capacity": 300, "steps": 1200}  # evaluations at 400, 800, 1200
    reference = tiny_spec(tmp_path / "reference", **small)
    train(reference)
    spec = tiny_spec(tmp_path / "run", **{**small, "steps": 800})
    train(spec)
    # At 800 the 301-slot ring holds slots 503-803: the chunks up to 342 were overwritten.
    assert chunks(spec.run_dir) == [
        "chunk-000000000342-000000000513.npz",
        "chunk-000000000513-000000000684.npz",
        "chunk-000000000684-000000000804.npz",
    ]
    train(with_train(spec, steps=1200))
    got = metrics_without_time(spec.run_dir / "metrics.csv")
    assert got == metrics_without_time(reference.run_dir / "metrics.csv")


def test_a_mujoco_run_resumed_from_incremental_checkpoints_is_the_uninterrupted_run(
    tmp_path: Path,
) -> None:
    mujoco = {"env": "HalfCheetah-v5", "steps": 600, "eval_every": 200}
    reference = tiny_spec(tmp_path / "reference", **mujoco)
    train(reference)
    spec = tiny_spec(tmp_path / "run", **{**mujoco, "steps": 400})
    train(spec)  # checkpoints at 170, 340 and 400, mid-episode (1 000-step episodes)
    assert len(chunks(spec.run_dir)) == 3
    train(with_train(spec, steps=600))
    got = metrics_without_time(spec.run_dir / "metrics.csv")
    assert got == metrics_without_time(reference.run_dir / "metrics.csv")
    assert any(row["loss_critic"] for row in got)  # updates before and after the resume
    final = load_run_agent(spec.run_dir).agent.state_dict()
    expected = load_run_agent(reference.run_dir).agent.state_dict()
    assert json.dumps(str(final)) == json.dumps(str(expected))


def test_a_finished_run_can_drop_its_buffer(tmp_path: Path) -> None:
    spec = tiny_spec(tmp_path / "run", steps=400, drop_buffer=True)
    train(spec)
    assert checkpoint_steps(spec.run_dir) == [400]
    assert chunks(spec.run_dir) == []
    checkpoint = latest_checkpoint(spec.run_dir / "checkpoint")
    assert checkpoint is not None
    manifest = json.loads((checkpoint / "buffer.json").read_text())
    assert (manifest["dropped"], manifest["chunks"]) == (True, [])
    assert load_run_agent(spec.run_dir).step == 400  # eval and export still work
    with pytest.raises(RunDirError, match=r"dropped its replay buffer .* pass --force"):
        train(with_train(spec, steps=500))
    result = train(with_train(spec, steps=500, force=True, drop_buffer=False))
    assert (result.status, result.step) == ("finished", 500)
    assert chunks(spec.run_dir) == ["chunk-000000000000-000000000101.npz"]  # 100 new steps


def test_only_the_final_checkpoint_drops_the_buffer(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    calls: list[str] = []
    save, save_dropped = BufferStore.save, BufferStore.save_dropped

    def recording(name: str, method: Any) -> Any:
        def call(self: BufferStore, buffer: Any, manifest: Any) -> int:
            calls.append(f"{name} {buffer.added}")
            return method(self, buffer, manifest)

        return call

    monkeypatch.setattr(BufferStore, "save", recording("save", save))
    monkeypatch.setattr(BufferStore, "save_dropped", recording("drop", save_dropped))
    train(tiny_spec(tmp_path / "run", steps=400, drop_buffer=True))
    assert calls == ["save 171", "save 342", "drop 402"]


def test_the_buffer_of_a_run_is_sized_without_allocating_it(tmp_path: Path) -> None:
    spec = tiny_spec(tmp_path / "run", env="HalfCheetah-v5", buffer_capacity=1_000_000)
    # 17 state + 6 pending-action floats, 6 action floats, reward, 3 flags; capacity + 1 slots
    assert buffer_bytes(spec) == 1_000_001 * (23 * 4 + 6 * 4 + 4 + 3)
    assert not spec.run_dir.exists()
