"""Telemetry of the loop: exact values on the virtual clock, files, bounded quantiles."""

from __future__ import annotations

import collections
import csv
import json
import math

import numpy as np
import pytest

from rtrl.realtime import LoopConfig, RealTimeLoop, SteppedWorld, VirtualActor, VirtualClock
from rtrl.realtime.telemetry import COLUMNS, Quantiles, Telemetry, format_summary
from tests.realtime.test_loop import COMPUTE, Counter, state_policy, times


def test_quantiles_match_numpy_within_a_bin():
    rng = np.random.default_rng(0)
    values = rng.lognormal(-6, 1.0, 20_000)
    q = Quantiles()
    for v in values:
        q.add(float(v))
    q.add(math.nan)
    for p in (0.5, 0.99):
        assert q.quantile(p) == pytest.approx(np.quantile(values, p), rel=0.025)
    assert q.n == 20_000
    assert q.max == values.max()
    assert q.summary()["mean"] == pytest.approx(values.mean())
    assert math.isnan(Quantiles().quantile(0.5))
    constant = Quantiles()
    for _ in range(10):
        constant.add(0.05)
    assert constant.quantile(0.5) == constant.quantile(0.99) == 0.05


def test_the_period_is_measured_where_the_world_receives_the_action():
    from rtrl.realtime.loop import Step, Timing

    telemetry = Telemetry(None)
    for k, error in enumerate((0.001, 0.003, 0.0)):
        timing = Timing(0.05 * (k + 1), error, 0.0, 0.0, 0.0, 0, 1)
        telemetry.record(Step(k, None, None, 0.0, None, False, False, True, True, timing, {}))
    period = telemetry.summary()["period"]
    assert period["n"] == 2
    assert period["max"] == pytest.approx(0.052)
    assert period["mean"] == pytest.approx(0.05 - 0.0005)


def test_telemetry_of_a_virtual_run_is_exact(tmp_path):
    clock = VirtualClock()
    loop = RealTimeLoop(
        SteppedWorld(Counter(), clock),
        VirtualActor(state_policy, times(*COMPUTE)),
        clock,
        LoopConfig(dt=1.0),
    )
    telemetry = Telemetry(tmp_path / "realtime" / "0", flush_every=3)
    for step in loop.episode(seed=0):
        values = telemetry.record(step)
        if step.index == 6:
            break
    assert values["period"] == 1.0
    summary = telemetry.close()
    assert summary["steps"] == 7
    assert summary["late_steps"] == 3
    assert summary["late_share"] == pytest.approx(3 / 7)
    assert summary["compute_s"]["n"] == 4  # the 4 decisions applied: 0.5, 0.5, 0.5, 0.2
    assert summary["compute_s"]["max"] == 0.5
    assert summary["compute_s"]["median"] == pytest.approx(0.5, rel=0.012)
    assert summary["period"]["n"] == 6
    assert summary["period"]["max"] == 1.0
    assert summary["period"]["median"] == 1.0
    with (tmp_path / "realtime" / "0" / "steps.csv").open() as handle:
        rows = list(csv.DictReader(handle))
    assert list(rows[0]) == list(COLUMNS)
    assert [int(r["on_time"]) for r in rows] == [1, 0, 1, 1, 0, 0, 1]
    assert [float(r["boundary"]) for r in rows] == [1, 2, 3, 4, 5, 6, 7]
    assert [int(r["version"]) for r in rows] == [0, -1, 0, 0, -1, -1, 0]
    saved = json.loads((tmp_path / "realtime" / "0" / "summary.json").read_text())
    assert saved["late_steps"] == 3
    assert "late 3 (42.86 %)" in format_summary(summary)


def test_timing_plot_needs_steps(tmp_path):
    from rtrl.realtime.plot import plot_timing, read_steps

    assert plot_timing(tmp_path) is None  # no steps.csv
    Telemetry(tmp_path).close()
    assert plot_timing(tmp_path) is None  # a header only
    (tmp_path / "steps.csv").write_text(
        "index,boundary,period,boundary_error,obs_age,compute_s,lateness,on_time,version,"
        "ticks,reward\n0,0.05,,0.0001,0.0,0.002,0.0,1,3,1,-1.0\n1,0.1,0.05,0.0002,0.0,,,0,-1,1,-1.0\n"
    )
    columns = read_steps(tmp_path / "steps.csv")
    assert np.isnan(columns["period"][0])
    assert columns["version"].tolist() == [3.0, -1.0]
    assert plot_timing(tmp_path) == tmp_path / "timing.png"
    assert (tmp_path / "timing.png").stat().st_size > 0


def test_measured_delays_are_recorded_summarised_and_plotted(tmp_path, monkeypatch):
    """A loop with measured delays: the steps.csv columns, the summary's counts, the terminal
    line and a timing panel of their shares."""
    import gymnasium as gym

    from rtrl.realtime import plot
    from rtrl.realtime.link import DelayedLink
    from rtrl.wrappers import DelayDistribution

    clock = VirtualClock()
    alpha, kappa = DelayDistribution.uniform(0, 2), DelayDistribution.constant(1)
    world = DelayedLink(SteppedWorld(gym.make("Pendulum-v1"), clock), alpha, kappa, clock)
    loop = RealTimeLoop(
        world,
        VirtualActor(lambda x: np.zeros(1, np.float32), 0.0),
        clock,
        LoopConfig(dt=0.05, delays=(2, 1)),
    )
    telemetry = Telemetry(tmp_path)
    for step in loop.episode(seed=0):
        telemetry.record(step)
    summary = telemetry.close()
    with (tmp_path / "steps.csv").open() as handle:
        rows = list(csv.DictReader(handle))
    measured = [(int(r["alpha"]), int(r["kappa"]), int(r["beta"])) for r in rows]
    for i, name in enumerate(("alpha", "kappa", "beta")):
        counts = collections.Counter(m[i] for m in measured)
        assert summary["delays"][name] == dict(sorted(counts.items()))
    # the constant transfer from s_1 on (κ = 0 only while the reset's state is received)
    assert summary["delays"]["kappa"][1] >= len(rows) - 2
    assert {a for a, _, _ in measured} == {0, 1, 2}
    assert "measured delays" in format_summary(summary)
    panels = []
    original = plot._delays_panel
    monkeypatch.setattr(plot, "_delays_panel", lambda ax, s: (panels.append(s), original(ax, s)))
    assert plot.plot_timing(tmp_path) == tmp_path / "timing.png"
    assert len(panels) == 1
