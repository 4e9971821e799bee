"""rtrl bench names the CPU and its bf16 units from /proc/cpuinfo."""

from __future__ import annotations

from pathlib import Path

from rtrl.experiments.cpu_info import CpuInfo, cpu_info, parse_cpuinfo


def cpuinfo(model: str, flags: str) -> str:
    block = f"processor\t: 0\nvendor_id\t: x\nmodel name\t: {model}\nflags\t\t: fpu {flags}\n"
    return block + "\n" + block.replace("processor\t: 0", "processor\t: 1")


def test_the_three_kinds_of_development_machine_are_told_apart():
    zen4 = parse_cpuinfo(cpuinfo("AMD EPYC 9R14", "avx avx2 avx512f avx512_bf16 avx512_vnni"))
    assert zen4 == CpuInfo("AMD EPYC 9R14", "AVX-512", ("AVX-512 BF16",))
    assert zen4.describe() == "AMD EPYC 9R14 (AVX-512; bf16: AVX-512 BF16, no AMX)"
    amx = parse_cpuinfo(cpuinfo("Intel Xeon", "avx2 avx512f avx512_bf16 amx_bf16 amx_tile"))
    assert amx.bf16 == ("AMX-BF16", "AVX-512 BF16")
    assert amx.describe() == "Intel Xeon (AVX-512; bf16: AMX-BF16, AVX-512 BF16)"
    avx2 = parse_cpuinfo(cpuinfo("AMD EPYC 7B12", "avx avx2 fma"))
    assert avx2.describe() == "AMD EPYC 7B12 (AVX2; bf16: none, no AMX)"


def test_an_unreadable_cpuinfo_says_the_units_are_unknown(tmp_path: Path):
    info = cpu_info(tmp_path / "missing")
    assert info.bf16 is None
    assert info.describe().endswith("(vector and bf16 units unknown)")


def amd(family: int, flags: str) -> str:
    text = cpuinfo("AMD EPYC", flags).replace("vendor_id\t: x", "vendor_id\t: AuthenticAMD")
    return text.replace("model name", f"cpu family\t: {family}\nmodel name")


def test_an_amd_core_is_named_by_its_generation_when_the_model_name_hides_it():
    assert parse_cpuinfo(amd(26, "avx2 avx512f avx512_bf16")).describe() == (
        "AMD EPYC (Zen 5; AVX-512; bf16: AVX-512 BF16, no AMX)"
    )
    assert parse_cpuinfo(amd(25, "avx2 avx512f avx512_bf16")).generation == "Zen 4"
    assert parse_cpuinfo(amd(25, "avx2")).generation == "Zen 3"
    assert parse_cpuinfo(amd(23, "avx2")).generation == "Zen, Zen+ or Zen 2"
    assert parse_cpuinfo(amd(21, "avx")).generation is None
    intel = cpuinfo("Intel Xeon", "avx2").replace(
        "x\nmodel", "GenuineIntel\ncpu family\t: 6\nmodel"
    )
    assert parse_cpuinfo(intel).generation is None
