"""rtrl report: per-env statistics and claim verdicts with known answers, and a real sweep."""

from __future__ import annotations

import csv
import json
from pathlib import Path

import pytest

from rtrl.experiments.claims import CLAIMS, WelchTest, verdict, welch
from rtrl.experiments.curves import read_sweep
from rtrl.experiments.report import build_report
from tests.cli_runner import run_rtrl
from tests.experiments.test_curves import write_run, write_sweep

CLAIM = {claim.key: claim for claim in CLAIMS}
NOISE = (-1.0, 0.5, 1.5, -1.0)  # per seed: a small spread, the same for every setting


def synthetic(root: Path, envs: list[str], means: dict[tuple[str, str], float]) -> Path:
    """A sweep whose run (setting, env, seed) returns ``mean + NOISE[seed]`` at 2 steps."""
    settings = list(dict.fromkeys(setting for setting, _ in means))
    write_sweep(root, settings, envs, list(range(len(NOISE))))
    for (setting, env), mean in means.items():
        for seed, noise in enumerate(NOISE):
            value = mean + noise
            write_run(root / setting / env / f"s{seed}", {100: value, 200: value})
    return root


def verdicts(root: Path) -> dict[str, dict[str, str]]:
    return {r.claim.key: r.verdicts for r in build_report(read_sweep(root)).claims}


def test_clear_win_is_supported(tmp_path: Path) -> None:
    envs = ["Hopper-v5", "Ant-v5"]
    means = {(s, e): m for e in envs for s, m in [("rtac", 100.0), ("sac-rtmdp", 0.0)]}
    result = verdicts(synthetic(tmp_path, envs, means))
    assert result == {"b": {"final": "supported (2 of 2 envs)", "auc": "supported (2 of 2 envs)"}}


def test_clear_loss_is_contradicted(tmp_path: Path) -> None:
    envs = ["Hopper-v5", "Ant-v5"]
    # SAC in E better on Hopper (as claimed), much worse on Ant: contradicted
    means = {
        ("sac-e", "Hopper-v5"): 100.0,
        ("sac-rtmdp", "Hopper-v5"): 0.0,
        ("sac-e", "Ant-v5"): 0.0,
        ("sac-rtmdp", "Ant-v5"): 100.0,
    }
    assert verdicts(synthetic(tmp_path, envs, means))["a"]["final"] == "contradicted (2 of 2 envs)"


def test_a_tie_is_inconclusive(tmp_path: Path) -> None:
    means = {("rtac", "Hopper-v5"): 5.0, ("rtac-separate", "Hopper-v5"): 5.0}
    result = verdicts(synthetic(tmp_path, ["Hopper-v5"], means))
    assert result["d"]["final"] == "inconclusive at 4 seeds (1 of 1 envs)"


def test_partial_coverage_is_counted_over_the_sweeps_envs(tmp_path: Path) -> None:
    envs = ["Hopper-v5", "Ant-v5", "Reacher-v5"]
    means = {("rtac", e): 100.0 for e in envs} | {("rtac-no-popart", "Ant-v5"): 0.0}
    report = build_report(read_sweep(synthetic(tmp_path, envs, means)))
    (result,) = report.claims  # (e-rtac) only: nothing else has both settings anywhere
    assert result.claim.key == "e-rtac"
    assert [t.env for t in result.tests["final"]] == ["Ant-v5"]
    assert result.verdicts["final"] == "supported (1 of 3 envs)"


def test_welch_is_one_sided_in_the_claimed_direction() -> None:
    better, worse = [10.0, 11.0, 12.0], [1.0, 2.0, 3.0]
    test = welch("E", better, worse)
    assert test.difference == pytest.approx(9.0)
    assert test.p_greater < 0.001 < 0.999 < test.p_less
    assert test.p_greater + test.p_less == pytest.approx(1.0)
    assert (test.holds, test.significant, test.opposite) == (True, True, False)
    swapped = welch("E", worse, better)
    assert (swapped.holds, swapped.significant, swapped.opposite) == (False, False, True)
    one_seed = welch("E", [5.0], [1.0])  # undefined: never significant
    assert (one_seed.holds, one_seed.significant, one_seed.opposite) == (True, False, False)


def _tests(envs_and_p: dict[str, float]) -> list[WelchTest]:
    """One test per env: p < 0.5 holds (p its one-sided p), p > 0.5 is the other way."""
    return [WelchTest(e, 4, 4, 0.5 - p, p, 1 - p) for e, p in envs_and_p.items()]


SIX = ["Hopper-v5", "Walker2d-v5", "HalfCheetah-v5", "Ant-v5", "Humanoid-v5", "Reacher-v5"]


def test_four_of_six_including_ant_and_humanoid() -> None:
    claim = CLAIM["c"]
    # 4 of 6 significant wins incl. Ant and Humanoid, two significant losses: supported
    p = dict(zip(SIX, [0.01, 0.01, 0.99, 0.01, 0.01, 0.99], strict=True))
    assert verdict(claim, _tests(p), 6) == "supported (6 of 6 envs)"
    assert verdict(CLAIM["b"], _tests(p), 6) == "contradicted (6 of 6 envs)"  # "all six"
    # a significant loss on Humanoid cannot be one of the two allowed
    p_humanoid = p | {"Humanoid-v5": 0.99, "Walker2d-v5": 0.01, "HalfCheetah-v5": 0.01}
    assert verdict(claim, _tests(p_humanoid), 6) == "contradicted (6 of 6 envs)"
    # three significant losses: 4 of 6 cannot hold
    p_three = p | {"Hopper-v5": 0.99}
    assert verdict(claim, _tests(p_three), 6) == "contradicted (6 of 6 envs)"
    # Humanoid not significantly lost but lost in the mean: not supported, not contradicted
    p_weak = p | {"Humanoid-v5": 0.7, "HalfCheetah-v5": 0.01}
    assert verdict(claim, _tests(p_weak), 6) == "inconclusive at 4 seeds (6 of 6 envs)"


def test_supported_needs_significance_on_half_the_envs() -> None:
    claim = CLAIM["b"]
    p = {"Hopper-v5": 0.01, "Ant-v5": 0.2, "Reacher-v5": 0.3}
    assert verdict(claim, _tests(p), 6) == "inconclusive at 4 seeds (3 of 6 envs)"
    p["Ant-v5"] = 0.04
    assert verdict(claim, _tests(p), 6) == "supported (3 of 6 envs)"
    assert verdict(claim, [], 6) == "not covered (0 of 6 envs)"


def test_report_of_a_real_sweep(tiny_sweep: Path, tmp_path: Path) -> None:
    result = run_rtrl("report", str(tiny_sweep), "--out", str(tmp_path))
    assert result.returncode == 0, result.stderr
    assert "### (c) RTAC (real time) outperforms SAC in E" in result.stdout
    data = json.loads((tmp_path / "report.json").read_text())
    assert [c["key"] for c in data["claims"]] == ["c"]
    assert data["claims"][0]["verdicts"]["final"].endswith("(1 of 1 envs)")
    assert {(c["setting"], len(c["seeds"])) for c in data["cells"]} == {("rtac", 2), ("sac-e", 2)}
    rows = list(csv.DictReader((tmp_path / "report.csv").open()))
    assert [(r["env"], r["setting"], r["n"]) for r in rows] == [
        ("Pendulum-v1", "rtac", "2"),
        ("Pendulum-v1", "sac-e", "2"),
    ]
    cell = next(c for c in data["cells"] if c["setting"] == "rtac")
    assert float(rows[0]["final_mean"]) == pytest.approx(cell["summary"]["final"]["mean"], 1e-5)


def test_report_errors_are_one_line(tmp_path: Path) -> None:
    result = run_rtrl("report", str(tmp_path))
    assert result.returncode == 2
    assert "is not a sweep folder" in result.stderr
    write_sweep(tmp_path, ["rtac"], ["Pendulum-v1"], [0])
    result = run_rtrl("report", str(tmp_path))
    assert "no run of the sweep has an evaluation" in result.stderr
    assert len(result.stderr.strip().splitlines()) == 1


def test_welch_without_variance_is_never_significant() -> None:
    test = welch("Hopper-v5", [-150.0] * 3, [-160.0] * 3)
    assert test.difference == 10.0
    assert not test.significant
    assert verdict(CLAIM["b"], [test], 1) == "inconclusive at 3 seeds (1 of 1 envs)"


def test_the_report_judges_finished_runs_only(tmp_path: Path) -> None:
    envs = ["Hopper-v5"]
    means = {("rtac", "Hopper-v5"): 100.0, ("sac-rtmdp", "Hopper-v5"): 0.0}
    root = synthetic(tmp_path / "sweep", envs, means)
    for folder in (root / "sac-rtmdp" / "Hopper-v5").iterdir():
        (folder / "finished.json").unlink()  # still training
    curves = read_sweep(root, finished_only=True)
    assert curves.unfinished == 4
    assert list(curves.runs) == [("rtac", "Hopper-v5")]
    result = run_rtrl("report", str(root), "--out", str(tmp_path / "report"))
    assert result.returncode == 0, result.stderr
    assert "4 runs that have not reached their steps yet are left out" in result.stderr
    assert "(b)" not in result.stdout  # the claim needs both settings: not covered now
