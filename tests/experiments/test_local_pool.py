"""The local pool's stop signals: a scheduler's burst (every process of the job signalled
at once) is one request, and a later second signal still stops the runs at once."""

from __future__ import annotations

import contextlib
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import pytest

from rtrl.experiments import local_pool
from rtrl.experiments.backends import _StopRequests
from tests.training.runlib import checkpoint_steps

ROOT = Path(__file__).resolve().parents[2]
UNREPLAYABLE = "tests.cli.unreplayable_env:Unreplayable-v0"

#: Two long runs: Pendulum (checkpoints at once when asked to stop) and an env whose
#: episodes never end and never replay (after a first signal it waits for an episode end
#: that never comes, so only a second signal stops it, without a checkpoint).
BURST_SCRIPT = f"""
import json, sys
from pathlib import Path
from rtrl.experiments import backends
from rtrl.experiments.sweep import SweepRun
from tests.training.runlib import tiny_spec
root = Path(sys.argv[1])
runs = []
for env, name in (("Pendulum-v1", "Pendulum-v1"), ("{UNREPLAYABLE}", "Unreplayable-v0")):
    folder = root / "sac" / name / "s0"
    spec = tiny_spec(folder, "sac", env=env, steps=10**6, eval_every=10**6, eval_at_start=False)
    runs.append(SweepRun("sac", name, 0, spec, folder))
outcomes = backends.run_local(runs, workers=2, threads=1)
print(json.dumps([[o.key, o.status, o.step, o.error] for o in outcomes]))
"""


def wait_for(condition: Any, what: str, process: subprocess.Popen[str], timeout: float) -> None:
    deadline = time.monotonic() + timeout
    while not condition():
        assert process.poll() is None, process.communicate()
        assert time.monotonic() < deadline, f"{what} never happened"
        time.sleep(0.05)


def log_of(folder: Path) -> str:
    path = folder / "train.log"
    return path.read_text() if path.exists() else ""


def test_a_schedulers_burst_checkpoints_and_a_later_second_signal_stops_at_once(
    tmp_path: Path,
) -> None:
    pendulum, unreplayable = (
        tmp_path / "sac" / name / "s0" for name in ("Pendulum-v1", "Unreplayable-v0")
    )
    pool = subprocess.Popen(
        [sys.executable, "-c", BURST_SCRIPT, str(tmp_path)],
        cwd=ROOT,
        env={**os.environ, "PYTHONPATH": str(ROOT), "OMP_NUM_THREADS": "1"},
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        start_new_session=True,  # the pool's own group: scancel's view of the job
    )
    children: list[int] = []
    try:
        wait_for(lambda: checkpoint_steps(pendulum), "a Pendulum checkpoint", pool, 180)
        wait_for(lambda: "is not replayable" in log_of(unreplayable), "training", pool, 180)
        children += [int((folder / ".lock").read_text()) for folder in (pendulum, unreplayable)]
        # scancel: SIGTERM to every process of the job; the pool gets two (srun and
        # slurmstepd), each run one; each run checkpoints or waits to, none stops now
        os.killpg(pool.pid, signal.SIGTERM)
        os.killpg(pool.pid, signal.SIGTERM)
        for child in children:
            os.killpg(child, signal.SIGTERM)  # each run has a group of its own
        wait_for(lambda: "interrupted at step" in log_of(pendulum), "Pendulum's stop", pool, 60)
        wait_for(lambda: "end of this episode" in log_of(unreplayable), "the ack", pool, 60)
        time.sleep(local_pool.FORWARD_GRACE_S + 2.0)  # well past any forwarding of the burst
        assert "interrupted at step" not in log_of(unreplayable)  # still waiting to checkpoint
        assert pool.poll() is None
        os.kill(pool.pid, signal.SIGINT)  # the user's second request
        out, err = pool.communicate(timeout=60)
    finally:  # on a failure, kill the runs too: they hold the pool's output pipes
        if pool.returncode is None:
            for group in [pool.pid, *children]:
                with contextlib.suppress(ProcessLookupError):
                    os.killpg(group, signal.SIGKILL)
            pool.communicate()
    (_, status, step, error), (_, late_status, _, late_error) = json.loads(out.splitlines()[-1])
    assert (status, error) == ("interrupted", None), err
    # it checkpointed where it stopped: after the periodic one at 170, or at 170 itself when
    # the burst arrived while that step was being checkpointed (a slow, loaded machine)
    assert step == checkpoint_steps(pendulum)[-1] >= 170
    assert log_of(pendulum).count("stopping after this step") == 1
    assert late_status == "interrupted"
    assert late_error.startswith("stopped at step ")
    assert late_error.endswith(" without a checkpoint; the run starts from scratch")
    assert log_of(unreplayable).count("stopping at the end of this episode") == 1
    assert not any((folder / "failed.json").exists() for folder in (pendulum, unreplayable))


def test_one_signal_repeated_in_a_burst_is_one_request() -> None:
    forwarded: list[int] = []
    stop = _StopRequests(forwarded.append, burst_s=0.2)
    stop._on_signal(signal.SIGTERM, None)
    stop._on_signal(signal.SIGTERM, None)  # the same burst
    assert (stop.count, forwarded) == (1, [signal.SIGTERM])
    stop._on_signal(signal.SIGINT, None)  # another signal: another request
    time.sleep(0.25)
    stop._on_signal(signal.SIGINT, None)  # the same one again, after the burst
    assert (stop.count, forwarded) == (3, [signal.SIGTERM, signal.SIGINT, signal.SIGKILL])


class FakeChild:
    """A running child for the forwarder: what it has received, what it was sent."""

    def __init__(self, received: int) -> None:
        self.received, self.forwarded, self.sent = received, 0, []


def test_requests_are_forwarded_after_the_grace_to_runs_that_did_not_receive_them(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    def kill(child: Any, signum: int) -> None:
        child.sent.append(signum)
        child.received += 1  # it receives it (and reports it)

    monkeypatch.setattr(local_pool, "_kill", kill)
    monkeypatch.setattr(local_pool, "_read_signals", lambda child: None)
    signalled, spared = FakeChild(received=1), FakeChild(received=0)  # by the scheduler or not
    running: dict[int, Any] = {0: signalled, 1: spared}
    forwarder = local_pool._Forwarder(running, grace_s=0.2)
    forwarder(signal.SIGTERM)
    forwarder.forward_due()
    assert (signalled.sent, spared.sent) == ([], [])  # within the grace: nothing yet
    time.sleep(0.25)
    forwarder.forward_due()
    forwarder.forward_due()  # each request once
    assert (signalled.sent, spared.sent) == ([], [signal.SIGTERM])
    forwarder(signal.SIGINT)  # a second request: both get it, once
    time.sleep(0.25)
    forwarder.forward_due()
    forwarder.forward_due()
    assert (signalled.sent, spared.sent) == ([signal.SIGINT], [signal.SIGTERM, signal.SIGINT])
    forwarder(signal.SIGKILL)  # the third: at once
    assert (signalled.sent[-1], spared.sent[-1]) == (signal.SIGKILL, signal.SIGKILL)
