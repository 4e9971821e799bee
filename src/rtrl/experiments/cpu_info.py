"""Which CPU a measurement ran on, and which matrix units it has for bf16.

Development machines differ: AMD with AVX2 only, AMD Zen 4 with AVX-512 BF16 (no AMX),
Intel with AMX (bf16 matrix products about 5 times fp32). A speed number means little
without them, so ``rtrl bench`` prints :func:`describe_cpu` in its header. Linux only
(``/proc/cpuinfo``); elsewhere the platform's processor name, units unknown.
"""

from __future__ import annotations

import platform
from pathlib import Path
from typing import NamedTuple

CPUINFO = Path("/proc/cpuinfo")

#: The ``flags`` that name each unit, widest vectors first.
VECTOR_UNITS = (("avx512f", "AVX-512"), ("avx2", "AVX2"), ("avx", "AVX"))
BF16_UNITS = (("amx_bf16", "AMX-BF16"), ("avx512_bf16", "AVX-512 BF16"))


class CpuInfo(NamedTuple):
    model: str
    vector: str | None
    """The widest vector unit (None: unknown)."""
    bf16: tuple[str, ...] | None
    """Units with bf16 instructions, matrix units first (empty: none; None: unknown)."""
    generation: str | None = None
    """An AMD core's generation (``Zen 5``), read from its family: a virtual machine often
    names only ``AMD EPYC``; None where unknown (and for Intel, whose model name says it)."""

    def describe(self) -> str:
        """e.g. ``AMD EPYC (Zen 5; AVX-512; bf16: AVX-512 BF16, no AMX)``."""
        if self.bf16 is None:
            return f"{self.model} (vector and bf16 units unknown)"
        amx = "AMX-BF16" in self.bf16
        units = ", ".join(self.bf16) if self.bf16 else "none"
        generation = f"{self.generation}; " if self.generation else ""
        vector = self.vector or "no AVX"
        return f"{self.model} ({generation}{vector}; bf16: {units}{'' if amx else ', no AMX'})"


def amd_generation(family: int, vector: str | None) -> str | None:
    """The Zen generation of AMD CPU family ``family`` (Zen 3 and 4 share family 25: only
    Zen 4 has AVX-512); None for families before Zen or not known here."""
    if family == 23:
        return "Zen, Zen+ or Zen 2"
    if family == 25:
        return "Zen 4" if vector == "AVX-512" else "Zen 3"
    if family == 26:
        return "Zen 5"
    return None


def parse_cpuinfo(text: str) -> CpuInfo:
    """The first processor's model name and units in ``/proc/cpuinfo``'s ``text``."""
    fields: dict[str, str] = {}
    for line in text.splitlines():
        key, _, value = line.partition(":")
        if not line.strip():
            break  # the first processor's block ends at its blank line
        fields.setdefault(key.strip(), value.strip())
    flags = set(fields.get("flags", "").split())
    vector = next((name for flag, name in VECTOR_UNITS if flag in flags), None)
    bf16 = tuple(name for flag, name in BF16_UNITS if flag in flags)
    generation = None
    family = fields.get("cpu family", "")
    if fields.get("vendor_id") == "AuthenticAMD" and family.isdigit():
        generation = amd_generation(int(family), vector)
    model = fields.get("model name") or platform.processor() or platform.machine()
    return CpuInfo(model, vector, bf16, generation)


def cpu_info(path: Path = CPUINFO) -> CpuInfo:
    """This machine's CPU (units unknown where ``path`` cannot be read)."""
    try:
        return parse_cpuinfo(path.read_text())
    except OSError:
        return CpuInfo(platform.processor() or platform.machine(), None, None)


def describe_cpu() -> str:
    """This machine's CPU model and units, in words."""
    return cpu_info().describe()
