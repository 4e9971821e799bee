"""The aggregate: R_random, normalised scores, IQM, probability of improvement, their CIs."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from rtrl.experiments.curves import read_sweep
from rtrl.experiments.scores import (
    aggregate,
    improvement,
    iqm,
    normalised_scores,
    pooled_iqm,
    random_returns,
    stratified_ci,
)
from tests.cli_runner import run_rtrl
from tests.experiments.test_curves import write_run, write_sweep


def test_iqm_is_the_mean_of_the_middle_half() -> None:
    assert float(iqm(np.arange(1.0, 9.0))) == pytest.approx((3 + 4 + 5 + 6) / 4)
    assert float(iqm(np.array([0.0, 0.0, 0.0, 1.0, 100.0]))) == pytest.approx(1 / 3)


def test_probability_of_improvement_counts_ties_half() -> None:
    env1 = [np.array([1.0, 3.0]), np.array([2.0, 2.0])]  # 2 of 4 pairs: 0.5
    env2 = [np.array([2.0]), np.array([2.0])]  # a tie: 0.5
    env3 = [np.array([5.0, 6.0]), np.array([1.0])]  # 1.0
    assert float(improvement([*env1, *env2, *env3])) == pytest.approx(2 / 3)
    assert float(improvement(env3[::-1])) == 0.0


def test_bootstrap_resamples_within_each_env() -> None:
    strata = [np.zeros(3), np.ones(2)]  # every stratified resample: three 0s and two 1s
    assert stratified_ci(strata, pooled_iqm) == pytest.approx((1 / 3, 1 / 3))
    low, high = stratified_ci([np.array([0.0, 1.0, 2.0, 3.0])], pooled_iqm)
    assert 0.0 <= low < 1.5 < high <= 3.0
    assert np.isnan(stratified_ci([np.ones(1)], pooled_iqm)).all()  # nothing to resample


def demo(root: Path, first_step: int = 50) -> Path:
    """Pendulum: every run starts at -10 (untrained); sac-e ends at 10 ± 1, rtac at 20 ± 1,
    Ant: sac-e only (no other setting there)."""
    write_sweep(root, ["rtac", "sac-e"], ["Pendulum-v1", "Ant-v5"], [0, 1, 2])
    for seed, noise in enumerate((-1.0, 0.0, 1.0)):
        for setting, end in (("rtac", 20.0), ("sac-e", 10.0)):
            evals = {first_step: -10.0, 200: end + noise, 300: end + noise}
            write_run(root / setting / "Pendulum-v1" / f"s{seed}", evals, start_training=100)
        write_run(root / "sac-e" / "Ant-v5" / f"s{seed}", {50: 0.0, 300: 5.0 + noise})
    return root


def test_random_return_is_measured_before_training(tmp_path: Path) -> None:
    curves = read_sweep(demo(tmp_path / "before"))
    assert random_returns(curves, "Pendulum-v1")[0] == pytest.approx(-10.0)
    late = read_sweep(demo(tmp_path / "at", first_step=100))  # after the first update
    r_random, why = random_returns(late, "Pendulum-v1")
    assert r_random is None
    assert "no evaluation before training starts" in why


def test_scores_are_normalised_by_untrained_and_sac_in_e(tmp_path: Path) -> None:
    curves = read_sweep(demo(tmp_path))
    scores, normalisation = normalised_scores(curves)
    # (R - (-10)) / (10 - (-10)): sac-e 9, 10, 11 -> 0.95, 1, 1.05; rtac 19..21 -> 1.45..1.55
    assert scores["sac-e"]["Pendulum-v1"].tolist() == pytest.approx([0.95, 1.0, 1.05])
    assert scores["rtac"]["Pendulum-v1"].tolist() == pytest.approx([1.45, 1.5, 1.55])
    assert normalisation["Pendulum-v1"]["r_ref"] == pytest.approx(10.0)
    result = aggregate(curves, [("rtac", "sac-e")])
    assert result["iqm"]["rtac"]["envs"] == ["Pendulum-v1"]  # Ant has no rtac: left out
    assert result["iqm"]["rtac"]["iqm"] == pytest.approx(1.5)
    assert 1.45 <= result["iqm"]["rtac"]["low"] <= 1.5 <= result["iqm"]["rtac"]["high"]
    (poi,) = result["improvement"]
    assert (poi["p"], poi["low"], poi["high"]) == (1.0, 1.0, 1.0)


def test_an_env_where_sac_in_e_did_not_learn_is_not_normalised(tmp_path: Path) -> None:
    root = demo(tmp_path)
    for seed in range(3):  # Ant's untrained return (0) is now above SAC in E's (-16..-14)
        path = root / "sac-e" / "Ant-v5" / f"s{seed}" / "metrics.csv"
        path.write_text(path.read_text().replace("\n300,eval,", "\n300,eval,-1"))
    scores, normalisation = normalised_scores(read_sweep(root))
    assert "Ant-v5" not in scores["sac-e"]
    assert "not above the untrained policy" in normalisation["Ant-v5"]["note"]
    assert "Pendulum-v1" in scores["sac-e"]


def test_report_shows_the_aggregate_and_its_figures(tmp_path: Path) -> None:
    sweep = demo(tmp_path / "sweep")
    result = run_rtrl("report", str(sweep), "--out", str(tmp_path / "out"))
    assert result.returncode == 0, result.stderr
    assert "- rtac: 1.50 [" in result.stdout
    assert "- P(rtac > sac-e) = 1.00 [1.00, 1.00] over 1 envs" in result.stdout
    data = json.loads((tmp_path / "out" / "report.json").read_text())
    assert data["aggregate"]["iqm"]["sac-e"]["iqm"] == pytest.approx(1.0)
    for name in ("report-claims", "report-aggregate"):
        assert (tmp_path / "out" / f"{name}.png").stat().st_size > 5_000
        assert (tmp_path / "out" / f"{name}.pdf").read_bytes().startswith(b"%PDF")


def test_a_setting_without_any_run_yet_leaves_the_others_iqm(tmp_path: Path) -> None:
    root = demo(tmp_path)
    write_sweep(root, ["rtac", "sac-e", "sac-rtmdp"], ["Pendulum-v1", "Ant-v5"], [0, 1, 2])
    result = aggregate(read_sweep(root), [])
    assert result["iqm"]["rtac"]["iqm"] == pytest.approx(1.5)
    assert result["iqm"]["rtac"]["envs"] == ["Pendulum-v1"]
    assert "sac-rtmdp" not in result["iqm"]
