"""Random delays against a clock: DCAC and the augmented baselines train while acting behind
a link, on observations whose delays are measured (docs/delays.md, "On a clock"); rtrl run
of such a policy on the virtual clock is RandomDelayMDP evaluation."""

from __future__ import annotations

import csv
import dataclasses
import json
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from rtrl.buffers import BufferStore, ReplayBuffer
from rtrl.envs import EnvConfig, make_env
from rtrl.realtime import live
from rtrl.realtime.live import LiveConfig, train_live
from rtrl.training.checkpoint import latest_checkpoint
from rtrl.training.evaluate_run import load_run_agent
from rtrl.training.spec import RunSpec
from tests.cli.test_run import stepped_returns
from tests.cli_runner import run_rtrl
from tests.realtime.test_live import spec as live_spec

DELAYED = EnvConfig(
    "Pendulum-v1", max_episode_steps=100, observation_delay="0-2", action_transfer="0-1"
)
VIRTUAL = LiveConfig(dt=0.05, clock="virtual")


def spec(tmp_path: Path, agent: str = "dcac", env: EnvConfig = DELAYED, **train: Any) -> RunSpec:
    fields = dict(steps=300, eval_every=300, checkpoint_every=300, log_every=100)
    return live_spec(tmp_path, agent, env, **{**fields, **train})


def steps_csv(run: Path) -> list[dict[str, str]]:
    with (run / "realtime" / "0" / "steps.csv").open() as handle:
        return list(csv.DictReader(handle))


def stored(run: Path, env: Any) -> ReplayBuffer:
    buffer = ReplayBuffer(env.observation_space, env.action_space, 1000, extras=live.LIVE_EXTRAS)
    checkpoint = latest_checkpoint(run / "checkpoint")
    BufferStore(run / "checkpoint" / "buffer").load(buffer, checkpoint / "buffer.json")
    return buffer


def test_dcac_trains_behind_a_link_on_the_measured_delays(tmp_path):
    result = train_live(spec(tmp_path), VIRTUAL)
    run = Path(result.run_dir)
    assert result.status == "finished"
    env = make_env(DELAYED)
    layout = env.get_wrapper_attr("observation_layout")
    rows = steps_csv(run)
    assert len(rows) == 300
    measured = [(int(r["alpha"]), int(r["kappa"]), int(r["beta"])) for r in rows]
    assert {a for a, _, _ in measured} == {0, 1, 2}
    assert {k for _, k, _ in measured} == {0, 1}
    # the stored observations carry the measured codes: x_{k+1} of row k
    buffer = stored(run, env)
    obs, valid = buffer._columns[buffer._obs_columns[""]], buffer._columns["valid"]
    slots = [g for g in range(len(valid)) if valid[g]][: len(rows)]  # transitions, in order
    codes = [
        tuple(int(obs[g + 1][part].argmax()) for part in (layout.alpha, layout.kappa, layout.beta))
        for g in slots
    ]
    assert codes == [(a, k, b - 1) for a, k, b in measured]
    with (run / "metrics.csv").open() as handle:
        train = [r for r in csv.DictReader(handle) if r["phase"] == "train"]
    backups = [float(r["backup_steps"]) for r in train if r["backup_steps"]]
    assert backups
    assert max(backups) > 1.0  # multi-step backups, cut by the measured α + β
    summary = json.loads((run / "realtime" / "0" / "summary.json").read_text())
    assert sum(summary["delays"]["alpha"].values()) == 300


def test_late_steps_are_action_delays_in_the_same_columns(tmp_path):
    """A 75 ms policy at 50 ms: every step is late (repeat), so the applied action ages until
    κ is clipped at the layout's largest (1)."""
    slow = LiveConfig(dt=0.05, clock="virtual", compute_ms=75)
    env = dataclasses.replace(DELAYED, observation_delay="0")
    train_live(spec(tmp_path, env=env, steps=120), slow)
    rows = steps_csv(tmp_path / "run")
    assert all(r["on_time"] == "0" for r in rows)
    assert {int(r["kappa"]) for r in rows[5:]} == {1}


def test_sac_on_the_measured_state_alone_trains_too(tmp_path):
    env = dataclasses.replace(DELAYED, delay_observe="state")
    result = train_live(spec(tmp_path, agent="sac", env=env), VIRTUAL)
    assert result.status == "finished"
    assert load_run_agent(Path(result.run_dir)).agent.obs_dim == 3


def test_dcac_on_a_clock_needs_the_random_delay_observation(tmp_path):
    plain = dataclasses.replace(DELAYED, observation_delay=None, action_transfer=None)
    with pytest.raises(live.SpecError, match="observation-delay"):
        train_live(spec(tmp_path, env=plain), VIRTUAL)
    assert not (tmp_path / "run").exists()


def test_rtrl_run_of_a_delayed_policy_on_the_virtual_clock_is_random_delay_mdp(tmp_path):
    out = tmp_path / "dcac"
    trained = run_rtrl(
        "train", "dcac", "--env", "Pendulum-v1", "--hidden-sizes", "16", "16",
        "--batch-size", "32", "--start-training", "100", "--steps", "200",
        "--eval-every", "400", "--observation-delay", "0-2", "--action-transfer", "wifi",
        "--out", str(out), "--no-progress",
    )  # fmt: skip
    assert trained.returncode == 0, trained.stderr
    result = run_rtrl(
        "run", str(out), "--dt", "0.05", "--clock", "virtual", "--episodes", "2",
        "--seed", "3", "--json",
    )  # fmt: skip
    assert result.returncode == 0, result.stderr
    got = json.loads(result.stdout)
    returns = stepped_returns(out, (3, 4))  # in the stepped RandomDelayMDP
    assert got["returns"] == returns
    assert np.isfinite(returns).all()
    kappa = got["timing"]["delays"]["kappa"]  # WiFi transfers take 1-6 steps
    assert kappa.get("0", 0) <= 6  # only s_0's own code (0), until s_1 arrives
    assert max(int(k) for k in kappa) > 1


def test_virtual_runs_behind_a_link_are_deterministic(tmp_path):
    """The link draws from the episode's seed (each live episode resets with one), so two
    runs of one spec store the same transitions and delays."""
    short = dict(steps=150, eval_at_start=False)
    a = train_live(spec(tmp_path / "a", **short), VIRTUAL)
    b = train_live(spec(tmp_path / "b", **short), VIRTUAL)
    assert steps_csv(Path(a.run_dir)) != []
    columns = ("alpha", "kappa", "beta", "reward", "version")
    rows_a, rows_b = steps_csv(Path(a.run_dir)), steps_csv(Path(b.run_dir))
    assert [[r[c] for c in columns] for r in rows_a] == [[r[c] for c in columns] for r in rows_b]
    env = make_env(DELAYED)
    obs_a = stored(Path(a.run_dir), env)._columns["obs"]
    obs_b = stored(Path(b.run_dir), env)._columns["obs"]
    np.testing.assert_array_equal(obs_a, obs_b)
