"""``rtrl bench``: the quick mode runs every measurement and reports sane numbers."""

from __future__ import annotations

import csv
import dataclasses
import importlib.util
from pathlib import Path

import pytest
import torch

from rtrl.experiments.bench import QUICK, run_bench
from rtrl.experiments.bench_timing import count_flops
from rtrl.nn import EnsembleMLP, fused
from tests.cli_runner import run_rtrl

# One thread: on a busy shared machine two spinning OpenMP threads slow an update 40-fold.
TINY = dataclasses.replace(QUICK, steps=20, updates=3, acts=20, threads=1)
HAS_SB3 = importlib.util.find_spec("stable_baselines3") is not None


@pytest.mark.skipif(not HAS_SB3, reason="needs stable-baselines3 (the bench extra)")
def test_quick_bench_measures_every_contestant() -> None:
    lines: list[str] = []
    threads = torch.get_num_threads()
    rows = run_bench(TINY, echo=lines.append)
    assert [row["agent"] for row in rows] == ["sb3", "sac", "rtac"]
    by_agent = {row["agent"]: row for row in rows}
    assert by_agent["sb3"]["ratio_to_sb3"] == 1.0
    for row in rows:
        assert row["steps_per_s"] > 0
        assert row["ms_per_update"] > 0
        assert 0 < row["floor_fraction"] < 5  # a fraction of the FLOP floor, not a unit slip
        assert 0 < row["act_us_median"] <= row["act_us_p99"]
    for agent in ("sac", "rtac"):
        assert by_agent[agent]["numpy_us_median"] > 0
        assert by_agent[agent]["gflop_per_update"] > 0
    assert any("GFLOP/s" in line for line in lines)  # the machine's measured matmul peak
    assert torch.get_num_threads() == threads  # the thread setting did not leak


def test_cli_quick_bench_writes_csv(tmp_path: Path) -> None:
    out = tmp_path / "bench.csv"
    done = run_rtrl(
        "bench", "--quick", "--agents", "rtac", "--steps", "20", "--updates", "3",
        "--acts", "20", "--threads", "1", "--csv", str(out),
    )  # fmt: skip
    assert done.returncode == 0, done.stderr
    assert "steps/s" in done.stdout
    with open(out, newline="") as file:
        (row,) = list(csv.DictReader(file))
    assert row["agent"] == "rtac"
    assert float(row["steps_per_s"]) > 0


def test_cli_refuses_an_unknown_contestant() -> None:
    done = run_rtrl("bench", "--quick", "--agents", "td3")
    assert done.returncode != 0
    assert "td3" in done.stderr
    assert "Traceback" not in done.stderr


def test_device_reaches_the_rtrl_contestants(monkeypatch: pytest.MonkeyPatch) -> None:
    from rtrl.experiments import bench

    # "cpu:0" rather than the default "cpu": the flag's value, not the default, must arrive.
    trained: list[str] = []
    built: list[torch.device] = []
    real_train, real_make = bench.train, bench.make_model

    def train(spec, *args, **kwargs):  # type: ignore[no-untyped-def]
        trained.append(spec.train.device)
        return real_train(spec, *args, **kwargs)

    def make_model(name, config):  # type: ignore[no-untyped-def]
        model = real_make(name, config)
        built.append(model.device)
        return model

    monkeypatch.setattr(bench, "train", train)
    monkeypatch.setattr(bench, "make_model", make_model)
    lines: list[str] = []
    run_bench(dataclasses.replace(TINY, agents=("sac", "rtac"), device="cpu:0"), lines.append)
    assert trained == ["cpu:0", "cpu:0"]
    assert built == [torch.device("cpu:0")] * 2
    assert any("rtrl on cpu:0" in line for line in lines)


def test_cli_bench_runs_on_the_cpu_device() -> None:
    done = run_rtrl(
        "bench", "--quick", "--agents", "sac", "--steps", "20", "--updates", "3",
        "--acts", "20", "--threads", "1", "--device", "cpu",
    )  # fmt: skip
    assert done.returncode == 0, done.stderr
    assert "rtrl on cpu" in done.stdout


@pytest.mark.skipif(torch.cuda.is_available(), reason="needs a machine without CUDA")
def test_cli_bench_refuses_cuda_without_it_in_one_line() -> None:
    done = run_rtrl("bench", "--quick", "--agents", "sac", "--device", "cuda")
    assert done.returncode == 2
    assert "Traceback" not in done.stderr
    (line,) = done.stderr.strip().splitlines()
    assert "device 'cuda' is not available" in line


def test_cli_bench_refuses_a_bad_device_name() -> None:
    done = run_rtrl("bench", "--quick", "--agents", "sac", "--device", "gpu")
    assert done.returncode == 2
    assert "--device must be a torch device" in done.stderr


@pytest.mark.gpu
@pytest.mark.skipif(not torch.cuda.is_available(), reason="needs a CUDA device")
def test_bench_measures_the_rtrl_contestants_on_cuda() -> None:
    lines: list[str] = []
    rows = run_bench(dataclasses.replace(TINY, agents=("sac", "rtac"), device="cuda"), lines.append)
    assert [row["agent"] for row in rows] == ["sac", "rtac"]
    for row in rows:
        assert row["steps_per_s"] > 0
        assert row["ms_per_update"] > 0
        assert row["act_us_median"] > 0
    assert any("rtrl on cuda" in line for line in lines)


def test_flops_are_counted_on_the_fused_path_too() -> None:
    net = EnsembleMLP(2, 23, (64, 64))
    x = torch.randn(32, 23)

    def update() -> None:
        net(x).sum().backward()

    # forward 2·B·(23·64 + 64·64) per member; backward: ∂W for all, ∂x past layer 1
    forward = 2 * 2 * 32 * (23 * 64 + 64 * 64)
    backward = 2 * forward - 2 * 2 * 32 * 23 * 64
    with fused.fused_kernels(True):
        assert count_flops(update) == forward + backward
