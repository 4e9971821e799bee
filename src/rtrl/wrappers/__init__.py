"""Gymnasium wrappers for real-time (RTMDP), turn-based (TBMDP) and k-step delayed interaction."""

from __future__ import annotations

from rtrl.wrappers.layout import ObservationLayout

__all__ = ["ObservationLayout"]
