"""The claims report of a sweep folder: per-env statistics and a verdict on each claim.

``rtrl report SWEEP_DIR`` (docs/report.md) prints :func:`markdown` and writes
``report.json`` (:meth:`Report.to_dict`) and ``report.csv`` (:func:`stats_csv`, one row per
env × setting). Per env × setting: the number of seeds, the final return and the AUC of
each run (:mod:`rtrl.experiments.curves`) as mean ± 95 % Student-t CI over seeds; per claim
of :data:`rtrl.experiments.claims.CLAIMS` that the sweep covers, the per-env Welch tests
and the verdict on each metric (:func:`rtrl.experiments.claims.verdict`).
"""

from __future__ import annotations

import csv
import io
import math
from dataclasses import asdict, dataclass, field
from typing import Any

from rtrl.experiments.claims import ALPHA, CLAIMS, Claim, WelchTest, verdict, welch
from rtrl.experiments.curves import Summary, SweepCurves, auc, final_return, summarise

#: What a run is judged on: name -> the number of one run.
METRICS = {"final": final_return, "auc": auc}


@dataclass(frozen=True)
class CellStats:
    """One setting on one env: each metric's values per seed and their summary."""

    env: str
    setting: str
    seeds: list[int]
    values: dict[str, list[float]]  # metric -> one value per seed

    def summary(self, metric: str) -> Summary:
        return summarise(self.values[metric])


@dataclass(frozen=True)
class ClaimResult:
    """A claim's tests (metric -> one per covered env) and verdicts (metric -> text)."""

    claim: Claim
    envs_total: int
    tests: dict[str, list[WelchTest]]
    verdicts: dict[str, str]


@dataclass
class Report:
    """Everything ``rtrl report`` shows; ``aggregate`` is
    :func:`rtrl.experiments.scores.aggregate`'s result."""

    sweep: str
    envs: list[str]
    settings: list[str]
    cells: list[CellStats]
    claims: list[ClaimResult]
    aggregate: dict[str, Any] = field(default_factory=dict)

    def cell(self, setting: str, env: str) -> CellStats | None:
        return next((c for c in self.cells if (c.setting, c.env) == (setting, env)), None)

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready: the cells with their summaries, the claims with every test."""
        cells = []
        for c in self.cells:
            summaries = {m: c.summary(m)._asdict() for m in METRICS}
            cells.append({**asdict(c), "summary": summaries})
        claims = [
            {
                **asdict(r.claim),
                "envs_total": r.envs_total,
                "verdicts": r.verdicts,
                "tests": {
                    m: [{**asdict(t), "holds": t.holds, "significant": t.significant,
                         "opposite": t.opposite} for t in tests]
                    for m, tests in r.tests.items()
                },
            }
            for r in self.claims
        ]  # fmt: skip
        return _finite(
            {
                "sweep": self.sweep,
                "alpha": ALPHA,
                "envs": self.envs,
                "settings": self.settings,
                "cells": cells,
                "claims": claims,
                "aggregate": self.aggregate,
            }
        )


def _finite(value: Any) -> Any:
    """``value`` with every NaN (an undefined p-value) as None: strict JSON."""
    if isinstance(value, float) and math.isnan(value):
        return None
    if isinstance(value, dict):
        return {k: _finite(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_finite(v) for v in value]
    return value


def build_report(curves: SweepCurves) -> Report:
    """Per-cell statistics and every covered claim's tests and verdicts."""
    cells = [
        CellStats(
            env,
            setting,
            [run.seed for run in runs],
            {name: [metric(run) for run in runs] for name, metric in METRICS.items()},
        )
        for setting in curves.settings
        for env in curves.envs
        if (runs := curves.of(setting, env))
    ]
    report = Report(curves.name, curves.envs, curves.settings, cells, [])
    for claim in CLAIMS:
        result = judge(report, claim)
        if any(result.tests.values()):
            report.claims.append(result)
    from rtrl.experiments.scores import aggregate

    pairs = [(r.claim.better, r.claim.worse) for r in report.claims]
    report.aggregate = aggregate(curves, list(dict.fromkeys(pairs)))
    return report


def judge(report: Report, claim: Claim) -> ClaimResult:
    """Tests on each env with both settings' runs, and the verdict per metric."""
    tests: dict[str, list[WelchTest]] = {m: [] for m in METRICS}
    for env in report.envs:
        better, worse = report.cell(claim.better, env), report.cell(claim.worse, env)
        if better is None or worse is None:
            continue
        for metric in METRICS:
            tests[metric].append(welch(env, better.values[metric], worse.values[metric]))
    total = len(report.envs)
    verdicts = {m: verdict(claim, t, total) for m, t in tests.items()}
    return ClaimResult(claim, total, tests, verdicts)


def stats_csv(report: Report) -> str:
    """One row per env × setting: seeds, and each metric's mean and CI half-width."""
    out = io.StringIO()
    writer = csv.writer(out, lineterminator="\n")
    columns = [f"{m}_{part}" for m in METRICS for part in ("mean", "ci95")]
    writer.writerow(["env", "setting", "n", *columns])
    for c in report.cells:
        numbers = [x for m in METRICS for x in (c.summary(m).mean, c.summary(m).ci95)]
        writer.writerow([c.env, c.setting, len(c.seeds), *(f"{x:.6g}" for x in numbers)])
    return out.getvalue()


def _cell_text(summary: Summary) -> str:
    return f"{summary.mean:.1f} ± {summary.ci95:.1f}"


def markdown(report: Report) -> str:
    """The report as Markdown: statistics, then claims (and the aggregate if computed)."""
    lines = [f"# Claims report: {report.sweep}", "", "## Per env and setting", ""]
    lines += [
        "Final return: mean of the last 10 % of a run's evaluations; AUC: area under the "
        "eval curve over env steps divided by the step span. Mean ± 95 % CI over seeds "
        "(Student t).",
        "",
        "| env | setting | seeds | final return | AUC |",
        "|---|---|---|---|---|",
    ]
    for c in report.cells:
        final, area = c.summary("final"), c.summary("auc")
        lines.append(
            f"| {c.env} | {c.setting} | {final.n} | {_cell_text(final)} | {_cell_text(area)} |"
        )
    lines += ["", "## Claims", ""]
    if not report.claims:
        lines.append("The sweep covers no claim: no env has runs of both settings of one.")
    for r in report.claims:
        lines += _claim_lines(r)
    from rtrl.experiments.scores import aggregate_markdown

    lines += aggregate_markdown(report.aggregate)
    return "\n".join(lines) + "\n"


def _claim_lines(result: ClaimResult) -> list[str]:
    claim = result.claim
    lines = [
        f"### ({claim.key}) {claim.text}: {claim.better} > {claim.worse}",
        "",
        f"- final return: **{result.verdicts['final']}**",
        f"- AUC: **{result.verdicts['auc']}**",
        "",
        "| env | metric | seeds | difference | p (one-sided Welch) |",
        "|---|---|---|---|---|",
    ]
    for metric, tests in result.tests.items():
        for t in tests:
            mark = " *" if t.significant else (" (opposite *)" if t.opposite else "")
            seeds = f"{t.n_better} vs {t.n_worse}"
            lines.append(
                f"| {t.env} | {metric} | {seeds} | {t.difference:+.1f} | {t.p_greater:.3g}{mark} |"
            )
    return [*lines, ""]
