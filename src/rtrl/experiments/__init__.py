"""Experiments: named presets (sweeps, aggregation and paper plots come later)."""

from __future__ import annotations

from rtrl.experiments.presets import PRESETS, Preset

__all__ = ["PRESETS", "Preset"]
