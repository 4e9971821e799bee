"""rtrl plot SWEEP_DIR: one panel per env, one line per setting, PNG plus PDF/SVG."""

from __future__ import annotations

from pathlib import Path

import pytest

from tests.cli_runner import run_rtrl
from tests.experiments.test_curves import write_run, write_sweep


def test_plot_of_a_real_sweep(tiny_sweep: Path, tmp_path: Path) -> None:
    result = run_rtrl("plot", str(tiny_sweep), "--out", str(tmp_path / "fig.png"))
    assert result.returncode == 0, result.stderr
    assert (tmp_path / "fig.png").stat().st_size > 10_000
    assert (tmp_path / "fig.pdf").read_bytes().startswith(b"%PDF")
    lines = result.stdout.splitlines()
    assert "| env | rtac | sac-e |" in lines
    assert any(line.startswith("| Pendulum-v1 | -") and "(n=2)" in line for line in lines)


def test_figure_selects_its_settings(tmp_path: Path) -> None:
    write_sweep(tmp_path, ["sac-e", "rtac", "sac-rtmdp"], ["Pendulum-v1"], [0])
    for setting, value in [("sac-e", 1.0), ("rtac", 2.0), ("sac-rtmdp", 3.0)]:
        write_run(tmp_path / setting / "Pendulum-v1" / "s0", {100: value, 200: value})
    svg = tmp_path / "fig.svg"
    result = run_rtrl("plot", str(tmp_path), "--figure", "fig1", "--out", str(svg))
    assert result.returncode == 0, result.stderr
    assert "| env | sac-e | sac-rtmdp |" in result.stdout  # fig1's settings, fig1's order
    assert "rtac" not in result.stdout.split("wrote")[0]
    assert svg.read_text().lstrip().startswith("<?xml")
    assert (tmp_path / "fig.png").exists()
    assert "fig1: SAC in E vs SAC in RTMDP(E)" in svg.read_text()


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["--figure", "fig5"], "fig5 plots rtac, rtac-no-popart: none has runs"),
        (["--out", "x.jpg"], "a figure ends in .png, .pdf or .svg"),
        (["--band", "std"], "--band std is for groups"),
    ],
)
def test_sweep_errors_are_one_line(tmp_path: Path, args: list[str], message: str) -> None:
    write_sweep(tmp_path, ["sac-e"], ["Pendulum-v1"], [0])
    write_run(tmp_path / "sac-e" / "Pendulum-v1" / "s0", {100: 1.0})
    result = run_rtrl("plot", str(tmp_path), *args)
    assert result.returncode == 2
    assert message in result.stderr
    assert len(result.stderr.strip().splitlines()) == 1


def test_figure_needs_a_sweep(tmp_path: Path) -> None:
    write_run(tmp_path / "r-s0", {100: 1.0})
    result = run_rtrl("plot", f"R={tmp_path}/r-s*", "--figure", "fig1")
    assert result.returncode == 2
    assert "--figure needs a sweep folder" in result.stderr
