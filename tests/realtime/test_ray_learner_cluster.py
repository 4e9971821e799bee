"""Training while acting with the learner on another node of a two-node Ray cluster: the
node dies, the loop keeps acting with the last snapshot and says so once, a new learner on
a node that joins continues from the last checkpoint's agent with every transition, and
the same command resumes the run.

The cluster is Ray's test cluster on this machine: a "robot" node (the head, where this
process acts) and a "gpu" node (custom resources stand in for the machines). Slow: about
a minute and three quarters (the nodes, actor processes that import torch, 80 s of
acting).
"""

from __future__ import annotations

import csv
import json
import logging
import re
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

from rtrl.realtime.live import LiveConfig, train_live
from rtrl.training.checkpoint import latest_checkpoint, load_state
from tests.experiments.test_ray_cluster import deadline, two_node_cluster
from tests.realtime.test_live import spec

ray = pytest.importorskip("ray")

DT, STEPS = 0.02, 4000  # 80 s of acting, 100-step episodes
GPU = (("gpu", 1.0),)
HEALTH_CHECKS = {"health_check_period_ms": 1000, "health_check_failure_threshold": 3}


def join_node(address: str) -> subprocess.Popen:
    """A gpu node joining ``address``, as a new machine would (``ray start``)."""
    ray_cli = Path(sys.executable).with_name("ray")
    command = [str(ray_cli), "start", "--address", address, "--num-cpus", "1"]
    command += ["--resources", json.dumps({"gpu": 1}), "--block", "--disable-usage-stats"]
    return subprocess.Popen(command, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)


class LearnerKiller(threading.Thread):
    """Kills the gpu node once a checkpoint holds updates, then lets a new gpu node join."""

    def __init__(self, cluster, node, run: Path) -> None:
        super().__init__(daemon=True)
        self.cluster, self.node, self.folder = cluster, node, run
        self.killed_at: tuple[float, int] | None = None  # time, the checkpoint's updates
        self.joined_at: float | None = None
        self.joined: subprocess.Popen | None = None  # the new node: ``ray start --block``
        self.error: str | None = None

    def run(self) -> None:
        try:
            while self.killed_at is None:
                time.sleep(0.2)
                latest = latest_checkpoint(self.folder / "checkpoint")
                if latest is None:
                    continue
                updates = load_state(latest)["loop"]["updates"]
                if updates > 0:
                    self.cluster.remove_node(self.node, allow_graceful=False)
                    self.killed_at = (time.monotonic(), updates)
            dead = self.node.node_id
            while any(n["NodeID"] == dead and n["Alive"] for n in ray.nodes()):
                time.sleep(0.2)  # the loop acts on alone meanwhile
            time.sleep(2.0)
            self.joined = join_node(self.cluster.address)  # add_node needs the main thread
            self.joined_at = time.monotonic()
        except Exception as error:  # seen by the test
            self.error = repr(error)


@pytest.mark.slow
def test_a_lost_learner_node_never_stalls_the_loop_and_a_new_one_continues(tmp_path, capfd):
    config = LiveConfig(dt=DT, learner="ray", learner_resources=GPU, rt_priority="off")
    train = dict(
        steps=STEPS, start_training=100, eval_every=10**6, eval_at_start=False,
        checkpoint_every=300, buffer_capacity=10_000,
    )  # fmt: skip
    run = tmp_path / "run"
    cluster = two_node_cluster()
    try:
        killer = None
        cluster.add_node(  # the head, where this process acts; a dead node is seen in ~3 s
            num_cpus=1, resources={"robot": 1}, _system_config=HEALTH_CHECKS
        )
        gpu = cluster.add_node(num_cpus=1, resources={"gpu": 1})
        ray.init(address=cluster.address, log_to_driver=False, logging_level=logging.WARNING)
        killer = LearnerKiller(cluster, gpu, run)
        killer.start()
        with deadline(600):
            result = train_live(spec(tmp_path, **train), config)
        killer.join(timeout=30)
        assert killer.error is None, killer.error
        assert killer.joined_at is not None, (killer.killed_at, capfd.readouterr().err)
        final = load_state(latest_checkpoint(run / "checkpoint"))
        with deadline(300):  # the same command resumes: a new actor, from the checkpoint
            longer = train_live(spec(tmp_path, **{**train, "steps": STEPS + 200}), config)
    finally:
        ray.shutdown()
        if killer is not None and killer.joined is not None:
            killer.joined.terminate()  # ray start --block stops its node's processes
            killer.joined.wait(60)
        cluster.shutdown()
    err = capfd.readouterr().err
    assert killer.error is None, killer.error
    assert killer.killed_at is not None
    assert killer.joined_at is not None
    assert result.status == "finished"
    assert result.step == STEPS

    lost = [line for line in err.splitlines() if "the learner is lost" in line]
    took = [line for line in err.splitlines() if "a new learner took over" in line]
    assert len(lost) == 1, err  # said once
    assert len(took) == 1, err
    synced = int(re.search(r"from the agent of update (\d+)", took[0]).group(1))
    assert 0 < synced <= killer.killed_at[1] + 50, (synced, killer.killed_at)  # not scratch

    steps = list(csv.DictReader((result_folder(run) / "steps.csv").open()))
    assert len(steps) == STEPS
    periods = [float(r["period"]) for r in steps if r["period"] != "nan"]
    assert max(periods) < 0.5, (max(periods), err)  # never stalled, the outage included
    late = sum(r["on_time"] == "0" for r in steps)
    assert late / STEPS < 0.02, (late, err)

    train_rows = [r for r in csv.DictReader((run / "metrics.csv").open()) if r["phase"] == "train"]
    updates = [int(r["updates"]) for r in train_rows if r["updates"]]
    versions = [int(r["version"]) for r in train_rows if r["version"]]
    assert updates == sorted(updates)
    assert versions[-1] > versions[len(versions) // 2], versions  # the successor published
    assert any(r["time_snapshot_age_s"] for r in train_rows)

    assert final["loop"]["updates"] == result.updates
    assert final["loop"]["version"] > 0
    assert longer.status == "finished"
    again = load_state(latest_checkpoint(run / "checkpoint"))
    assert again["loop"]["version"] >= final["loop"]["version"]
    assert again["loop"]["updates"] >= final["loop"]["updates"]


def result_folder(run: Path) -> Path:
    return run / "realtime" / "0"
