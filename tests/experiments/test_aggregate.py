"""rtrl plot / aggregate: per-step mean ± std over seeds, t-based 95 % bands."""

from __future__ import annotations

import statistics
from pathlib import Path

import pytest

from rtrl.experiments.aggregate import band_halfwidth, load_groups, markdown_table
from tests.cli_runner import run_rtrl


def fake_run(folder: Path, evals: dict[int, float]) -> None:
    folder.mkdir(parents=True)
    lines = ["step,phase,return_mean,return_std,episodes,length_mean"]
    lines += [f"{step},train,-1.0,0.0,1,200.0" for step in evals]
    lines += [f"{step},eval,{value},0.0,10,200.0" for step, value in evals.items()]
    (folder / "metrics.csv").write_text("\n".join(lines) + "\n")


def test_table_is_mean_and_std_over_seeds(tmp_path: Path) -> None:
    fake_run(tmp_path / "a-s0", {100: -10.0, 200: -4.0})
    fake_run(tmp_path / "a-s1", {100: -20.0, 200: -6.0})
    fake_run(tmp_path / "b-s0", {100: 1.0})
    curves = load_groups([f"A={tmp_path}/a-s*", f"B={tmp_path}/b-s*"])
    assert curves == {"A": {100: [-10.0, -20.0], 200: [-4.0, -6.0]}, "B": {100: [1.0]}}
    assert markdown_table(curves).splitlines() == [
        "| steps | A | B |",
        "|---|---|---|",
        "| 100 | -15 ± 5 (n=2) | 1 ± 0 (n=1) |",
        "| 200 | -5 ± 1 (n=2) |  |",
    ]


def test_ci95_uses_student_t() -> None:
    values = [1.0, 2.0, 4.0]
    expected = 4.303 * statistics.stdev(values) / 3**0.5
    assert band_halfwidth(values, "ci95") == pytest.approx(expected)
    assert band_halfwidth(values, "std") == pytest.approx(statistics.pstdev(values))
    assert band_halfwidth([5.0], "ci95") == 0.0


def test_cli_writes_plot_and_table(tmp_path: Path) -> None:
    fake_run(tmp_path / "r-s0", {100: -3.0, 200: -1.0})
    fake_run(tmp_path / "r-s1", {100: -5.0, 200: -2.0})
    out, table = tmp_path / "fig.png", tmp_path / "table.md"
    result = run_rtrl("plot", f"R={tmp_path}/r-s*", "--out", str(out), "--markdown", str(table))
    assert result.returncode == 0, result.stderr
    assert "| 200 | -2 ± 0 (n=2) |" in result.stdout
    assert out.stat().st_size > 1000
    assert table.read_text() in result.stdout
    missing = run_rtrl("plot", f"X={tmp_path}/nothing-*")
    assert missing.returncode == 2
    assert "no run folders" in missing.stderr
    assert "Traceback" not in missing.stderr
