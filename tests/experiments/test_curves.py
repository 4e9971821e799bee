"""Sweep curves: reading run folders, the paper's smoothing, final return and AUC."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from scipy import stats

from rtrl.experiments.curves import (
    CurveError,
    RunCurve,
    auc,
    band,
    cut,
    final_return,
    read_run,
    read_sweep,
    smooth,
    t_halfwidth,
    window_size,
)


def write_run(
    folder: Path,
    evals: dict[int, float],
    start_training: int = 100,
    marker: str | None = "finished",
    eval_every: int | None = None,
    steps: int | None = None,
    diverged_step: int | None = None,
) -> None:
    """A run folder with eval rows (and train rows, which must be ignored) and its marker:
    ``finished`` (finished.json), ``diverged`` (diverged.json at ``diverged_step``),
    ``failed`` or None (unfinished). Its config's schedule: ``eval_every`` (default: the
    first eval step after 0) and ``steps`` (default: the last eval step); an eval at step
    0 sets ``eval_at_start``."""
    folder.mkdir(parents=True)
    steps = steps if steps is not None else max(evals, default=0)
    if marker == "finished":
        (folder / "finished.json").write_text(json.dumps({"steps": steps}))
    elif marker == "diverged":
        reason = {"step": diverged_step, "reason": "non-finite loss"}
        (folder / "diverged.json").write_text(json.dumps(reason))
    elif marker == "failed":
        (folder / "failed.json").write_text(json.dumps({"error": "RuntimeError: boom"}))
    lines = ["step,phase,return_mean,return_std,episodes,length_mean"]
    for step, value in evals.items():
        lines += [f"{step},train,999.0,0.0,1,200.0", f"{step},eval,{value},0.0,1,200.0"]
    (folder / "metrics.csv").write_text("\n".join(lines) + "\n")
    every = eval_every or min((s for s in evals if s > 0), default=1)
    train = {"start_training": start_training, "steps": steps, "eval_every": every}
    (folder / "config.json").write_text(
        json.dumps({"train": {**train, "eval_at_start": 0 in evals}})
    )


def write_sweep(
    root: Path, settings: list[str], envs: list[str], seeds: list[int], steps: int = 200
) -> None:
    root.mkdir(parents=True, exist_ok=True)
    labels = [{"label": s, "agent": "sac"} for s in settings]
    data = {"name": "synthetic", "settings": labels, "envs": envs, "seeds": seeds, "runs": {}}
    data["steps"] = steps
    (root / "sweep.json").write_text(json.dumps(data))


def curve(*returns: float, steps: list[int] | None = None) -> RunCurve:
    steps = steps or [100 * (i + 1) for i in range(len(returns))]
    return RunCurve(np.array(steps), np.array(returns, dtype=float))


@pytest.mark.parametrize(("n", "w"), [(1, 1), (4, 1), (5, 1), (14, 1), (15, 2), (20, 2), (50, 5)])
def test_window_is_a_tenth_of_the_evaluations(n: int, w: int) -> None:
    assert window_size(n) == w


def test_smoothing_is_a_centred_window_shrinking_at_the_edges() -> None:
    x = np.arange(30, dtype=float) ** 2  # 30 evaluations: a window of 3
    y = smooth(x)
    assert y[0] == pytest.approx((0 + 1) / 2)  # the edge: two values
    assert y[1] == pytest.approx((0 + 1 + 4) / 3)
    assert y[10] == pytest.approx((81 + 100 + 121) / 3)  # centred, not trailing
    assert y[29] == pytest.approx((28**2 + 29**2) / 2)
    assert smooth([3.0, -1.0]).tolist() == [3.0, -1.0]  # window 1: unchanged


def test_even_window_reaches_one_further_back() -> None:
    y = smooth(np.arange(20, dtype=float))  # window 2: entries i-1, i
    assert y[0] == 0.0
    assert y[5] == pytest.approx(4.5)


def test_final_return_and_auc_by_hand() -> None:
    run = curve(*range(1, 21))  # 20 evaluations 1..20 at steps 100..2000
    assert final_return(run) == pytest.approx((19 + 20) / 2)  # the last 10 %: two
    assert final_return(curve(-5.0, 7.0)) == 7.0  # at least one
    # trapezoid of 0, 10, 10 over steps 0, 100, 300: (5·100 + 10·200) / 300
    assert auc(curve(0.0, 10.0, 10.0, steps=[0, 100, 300])) == pytest.approx(2500 / 300)
    assert auc(curve(4.0)) == 4.0


def test_band_is_the_student_t_interval_of_the_smoothed_runs() -> None:
    runs = [curve(1.0, 2.0), curve(3.0, 6.0), curve(2.0, 7.0)]
    b = band(runs)
    assert b.steps.tolist() == [100, 200]
    assert b.mean.tolist() == pytest.approx([2.0, 5.0])
    half = stats.t.ppf(0.975, 2) * np.std([2.0, 6.0, 7.0], ddof=1) / 3**0.5
    assert b.high[1] - b.mean[1] == pytest.approx(half)
    assert half == pytest.approx(t_halfwidth([2.0, 6.0, 7.0]))
    assert 4.303 * np.std([1.0, 3.0, 2.0], ddof=1) / 3**0.5 == pytest.approx(
        b.high[0] - b.mean[0], rel=1e-3
    )
    assert b.seeds.tolist() == [3, 3]


def test_band_smooths_each_run_before_averaging() -> None:
    up = curve(*range(30))
    b = band([up])
    assert b.mean.tolist() == pytest.approx(smooth(np.arange(30.0)).tolist())


def test_read_sweep_keeps_its_order_and_skips_missing_runs(tmp_path: Path) -> None:
    write_sweep(tmp_path, ["b", "a"], ["Pendulum-v1", "ALE/Pong-v5"], [0, 1])
    write_run(tmp_path / "b" / "ALE-Pong-v5" / "s1", {50: -3.0, 100: -1.0}, start_training=80)
    write_run(tmp_path / "a" / "Pendulum-v1" / "s0", {100: 2.0})
    (tmp_path / "a" / "Pendulum-v1" / "s1").mkdir()  # started, nothing written yet
    curves = read_sweep(tmp_path)
    assert curves.settings == ["b", "a"]
    assert sorted(curves.runs) == [("a", "Pendulum-v1"), ("b", "ALE/Pong-v5")]
    (run,) = curves.of("b", "ALE/Pong-v5")
    assert (run.seed, run.start_training) == (1, 80)
    assert run.steps.tolist() == [50, 100]
    assert run.returns.tolist() == [-3.0, -1.0]  # eval rows only
    assert curves.of("a", "ALE/Pong-v5") == []


def test_a_folder_without_runs_is_refused(tmp_path: Path) -> None:
    write_sweep(tmp_path, ["a"], ["Pendulum-v1"], [0])
    with pytest.raises(CurveError, match="no run of the sweep has an evaluation"):
        read_sweep(tmp_path)
    (tmp_path / "sweep.json").write_text("{")
    with pytest.raises(CurveError, match=r"not a readable sweep\.json"):
        read_sweep(tmp_path)


def test_a_row_still_being_written_is_left_out(tmp_path: Path) -> None:
    write_run(tmp_path / "s0", {100: -5.0, 200: -3.0})
    metrics = tmp_path / "s0" / "metrics.csv"
    metrics.write_text(metrics.read_text() + "300,eval,-1")  # no newline yet
    assert read_run(tmp_path / "s0").steps.tolist() == [100, 200]


def test_cut_keeps_the_evaluations_at_or_before_the_step() -> None:
    run = curve(1.0, 2.0, 3.0)  # steps 100, 200, 300
    assert cut(run, 200).steps.tolist() == [100, 200]  # 200 itself is kept
    assert cut(run, 200).returns.tolist() == [1.0, 2.0]
    assert cut(run, 199).steps.tolist() == [100]
    assert cut(run, 300).steps.tolist() == [100, 200, 300]


def test_the_band_aligns_the_same_evaluation_of_seeds_a_few_steps_apart() -> None:
    """Runs on a clock evaluate at the first episode end after each due step, a few steps
    apart between seeds: the band puts each evaluation at its earliest step (not a zigzag of
    one-seed points); runs on other schedules keep their own steps."""
    from rtrl.experiments.curves import evaluation_steps

    a = RunCurve(np.array([0, 2005, 4010]), np.array([-10.0, -5.0, -1.0]))
    b = RunCurve(np.array([0, 2001, 4002]), np.array([-12.0, -7.0, -3.0]))
    short = RunCurve(np.array([0, 2003]), np.array([-11.0, -6.0]))
    got = band([a, b, short])
    assert got.steps.tolist() == [0, 2001, 4002]
    assert got.seeds.tolist() == [3, 3, 2]
    assert got.mean[2] == pytest.approx(np.mean([smooth(a.returns)[2], smooth(b.returns)[2]]))
    other = RunCurve(np.array([0, 1000, 2000]), np.array([1.0, 2.0, 3.0]))
    assert [s.tolist() for s in evaluation_steps([a, other])] == [[0, 2005, 4010], [0, 1000, 2000]]
    same = RunCurve(np.array([0, 2005, 4010]), np.array([0.0, 0.0, 0.0]))
    assert band([a, same]).steps.tolist() == [0, 2005, 4010]
