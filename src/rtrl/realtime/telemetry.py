"""Per-step timing of the real-time loop: a CSV per run of the loop and a bounded summary.

:class:`Telemetry` takes each :class:`~rtrl.realtime.loop.Step` and

- appends one row to ``FOLDER/steps.csv`` (written in blocks of ``flush_every`` rows, so
  memory stays bounded however long the loop runs): ``index, boundary, period,
  boundary_error, obs_age, compute_s, lateness, action_age_s, action_interval, on_time,
  version, ticks, reward, action_age, alpha, kappa, beta`` (the last three: the delays
  measured for the random-delay observation, :mod:`rtrl.realtime.delays`; empty without);
- keeps, per quantity, a :class:`Quantiles` sketch (log-spaced histogram: median and p99
  to within 1.2 %, exact count, mean and max) in constant memory;
- writes ``FOLDER/summary.json`` on :meth:`Telemetry.close` (and :meth:`summary` gives
  it): steps, late steps and their share, and per quantity ``median, p99, max, mean, n``.

``period`` is the time between the world's receipts of two consecutive actions (what the
world sees); ``boundary_error`` (the receipt time minus the scheduled boundary) is taken as
its absolute value for the summary. For policies slower than a step (staggered workers,
docs/realtime.md) three more: ``action_age`` (steps from the observation of the applied
decision to its boundary; 0 on a late step) and ``action_age_s`` (seconds, its read to
the world's receipt), and ``action_interval``, the time between the receipts of two new
decisions (its spread is the jitter of the actions the world gets). A late step is
*inaction*; ``inaction_share`` counts the late steps after each episode's first decision
landed (the ones before wait for the pipeline to fill, ``ramp_steps``).
"""

from __future__ import annotations

import csv
import json
import math
from pathlib import Path
from typing import Any

import numpy as np

from rtrl.realtime.loop import Step

QUANTITIES = (
    "period",
    "boundary_error",
    "obs_age",
    "compute_s",
    "lateness",
    "action_age_s",
    "action_interval",
)
COLUMNS = (
    "index",
    "boundary",
    *QUANTITIES,
    "on_time",
    "version",
    "ticks",
    "reward",
    "action_age",
    "alpha",
    "kappa",
    "beta",
)
#: The measured delays of the random-delay observation (empty cells without them).
DELAY_NAMES = ("alpha", "kappa", "beta")


class Quantiles:
    """Median/p99 of non-negative values in constant memory: a histogram with ``per_decade``
    log-spaced bins from ``low`` to ``high`` seconds (values below ``low`` count as ``low``).

    Example:
        >>> q = Quantiles()
        >>> for x in np.linspace(0.001, 0.002, 1001):
        ...     q.add(float(x))
        >>> round(q.quantile(0.5), 4), q.max
        (0.0015, 0.002)
    """

    def __init__(self, low: float = 1e-7, high: float = 1e3, per_decade: int = 100) -> None:
        self.low, self.per_decade = low, per_decade
        self.counts = np.zeros(math.ceil(math.log10(high / low) * per_decade) + 1, np.int64)
        self.n, self.total, self.min, self.max = 0, 0.0, math.inf, -math.inf

    def add(self, x: float) -> None:
        """Count ``x`` (NaN is ignored)."""
        if math.isnan(x):
            return
        x = abs(x)
        i = int(math.log10(max(x, self.low) / self.low) * self.per_decade)
        self.counts[min(i, len(self.counts) - 1)] += 1
        self.n, self.total = self.n + 1, self.total + x
        self.min, self.max = min(self.min, x), max(self.max, x)

    def quantile(self, q: float) -> float:
        """The ``q`` quantile: the geometric middle of its bin, clipped to [min, max] (so a
        constant is exact); NaN if empty."""
        if self.n == 0:
            return math.nan
        i = int(np.searchsorted(np.cumsum(self.counts), q * self.n, side="left"))
        return min(max(self.low * 10 ** ((i + 0.5) / self.per_decade), self.min), self.max)

    def summary(self) -> dict[str, float]:
        """``median, p99, max, mean, n``."""
        nan = math.nan
        return {
            "median": self.quantile(0.5),
            "p99": self.quantile(0.99),
            "max": self.max if self.n else nan,
            "mean": self.total / self.n if self.n else nan,
            "n": self.n,
        }


class Telemetry:
    """Records a loop's steps into ``folder`` (None: the summary only)."""

    def __init__(self, folder: Path | None, flush_every: int = 1000) -> None:
        self.folder, self.flush_every = folder, flush_every
        self.quantiles = {name: Quantiles() for name in QUANTITIES}
        self.steps = self.late = self.ticks = self.ramp = 0
        self.ages = Quantiles()
        self.delays: dict[str, dict[int, int]] = {name: {} for name in DELAY_NAMES}
        self._rows: list[list[Any]] = []
        self._previous: float | None = None
        self._previous_new: float | None = None  # receipt of the last new decision
        self._landed = False  # this episode's first decision has landed
        if folder is not None:
            folder.mkdir(parents=True, exist_ok=True)
            with (folder / "steps.csv").open("w", newline="") as handle:
                csv.writer(handle).writerow(COLUMNS)

    def record(self, step: Step) -> dict[str, float]:
        """Count ``step``; return its row's quantities (for ``info``)."""
        t = step.timing
        received = t.boundary + t.boundary_error  # when the world got the action
        period = math.nan if self._previous is None else received - self._previous
        self._previous = received
        interval = math.nan
        if step.on_time:
            if self._previous_new is not None:
                interval = received - self._previous_new
            self._previous_new, self._landed = received, True
            self.ages.add(t.action_age)
        self.ramp += not self._landed
        values = {
            "period": period,
            "boundary_error": t.boundary_error,
            "obs_age": t.obs_age,
            "compute_s": t.compute_s,
            "lateness": t.lateness,
            "action_age_s": t.action_age_s,
            "action_interval": interval,
        }
        for name, value in values.items():
            self.quantiles[name].add(value)
        self.steps, self.late = self.steps + 1, self.late + (not step.on_time)
        self.ticks += t.ticks
        delays: tuple[Any, ...] = ("", "", "")
        if step.delays is not None:
            delays = tuple(step.delays)
            for name, value in zip(DELAY_NAMES, delays, strict=True):
                self.delays[name][value] = self.delays[name].get(value, 0) + 1
        if self.folder is not None:
            row = [
                step.index,
                t.boundary,
                *values.values(),
                int(step.on_time),
                t.version,
                t.ticks,
                step.reward,
                t.action_age,
                *delays,
            ]
            self._rows.append(row)
            if len(self._rows) >= self.flush_every:
                self.flush()
        return values

    def end_episode(self) -> None:
        """The next step's period starts afresh (a reset is not a step)."""
        self._previous = self._previous_new = None
        self._landed = False

    def flush(self) -> None:
        """Append the rows held so far to steps.csv."""
        if self.folder is None or not self._rows:
            return
        with (self.folder / "steps.csv").open("a", newline="") as handle:
            csv.writer(handle).writerows(self._rows)
        self._rows = []

    def summary(self) -> dict[str, Any]:
        """Steps, late steps and per quantity median, p99, max, mean and count."""
        after = self.steps - self.ramp
        return {
            "steps": self.steps,
            "late_steps": self.late,
            "late_share": self.late / self.steps if self.steps else math.nan,
            "ramp_steps": self.ramp,
            "inaction_share": (self.late - self.ramp) / after if after else math.nan,
            "ticks": self.ticks,
            "action_age_steps": self.ages.summary(),
            **{name: q.summary() for name, q in self.quantiles.items()},
            "delays": {name: dict(sorted(counts.items())) for name, counts in self.delays.items()},
        }

    def close(self) -> dict[str, Any]:
        """Flush, write summary.json, return the summary."""
        self.flush()
        summary = self.summary()
        if self.folder is not None:
            text = json.dumps(summary, indent=2, allow_nan=True)
            (self.folder / "summary.json").write_text(text + "\n")
        return summary


def format_summary(summary: dict[str, Any]) -> str:
    """A few lines for a terminal: late steps, then each quantity in ms."""
    lines = [
        f"steps {summary['steps']}, late {summary['late_steps']} "
        f"({100 * summary['late_share']:.2f} %), world ticks {summary['ticks']}"
    ]
    ages = summary.get("action_age_steps", {})
    if ages.get("n") and ages["max"] > 1:  # decisions older than one step: staggered, or slow
        lines.append(
            f"  action age      median {ages['median']:.0f} steps, max {ages['max']:.0f}; "
            f"inaction {100 * summary['inaction_share']:.2f} % of the steps after the first "
            f"action of each episode ({summary['ramp_steps']} steps before it)"
        )
    delays = summary.get("delays", {})
    if delays.get("alpha"):
        steps = sum(delays["alpha"].values())
        parts = [
            f"{symbol} " + " ".join(f"{k}:{100 * n / steps:.0f}%" for k, n in delays[name].items())
            for symbol, name in zip("ακβ", DELAY_NAMES, strict=True)
        ]
        lines.append("  measured delays (steps: share) " + "; ".join(parts))
    for name in QUANTITIES:
        s = summary[name]
        if s["n"]:
            lines.append(
                f"  {name:<15} median {1e3 * s['median']:8.3f} ms   p99 "
                f"{1e3 * s['p99']:8.3f} ms   max {1e3 * s['max']:8.3f} ms"
            )
    return "\n".join(lines)
