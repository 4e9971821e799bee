"""Experiments: ``rtrl train`` presets, sweeps (settings × envs × seeds) and their presets
(aggregation and paper plots come later)."""

from __future__ import annotations

from rtrl.experiments.presets import PRESETS, Preset
from rtrl.experiments.sweep import (
    Setting,
    Sweep,
    SweepError,
    SweepRun,
    check_or_write_sweep_json,
    load_sweep,
)
from rtrl.experiments.sweep_presets import SWEEP_PRESETS

__all__ = [
    "PRESETS",
    "SWEEP_PRESETS",
    "Preset",
    "Setting",
    "Sweep",
    "SweepError",
    "SweepRun",
    "check_or_write_sweep_json",
    "load_sweep",
]
