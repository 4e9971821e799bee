"""The paper's claims as comparisons of sweep settings, and their per-env verdicts.

Ramstedt & Pal 2019 claim (§5 and appendix A): (a) SAC does worse in RTMDP(E) than in E;
(b) RTAC outperforms SAC in RTMDP(E) on all six tasks; (c) RTAC in real time outperforms
SAC in E on 4 of 6, including Ant and Humanoid; (d) merged networks beat separate ones;
(e) output normalisation is critical for merged RTAC and helps SAC. Each is one or two
"``better`` > ``worse``" comparisons of settings (:data:`CLAIMS`); (e) is two claims.

Per env that has runs of both settings, a one-sided Welch t-test at α = 0.05 on one number
per run (final return or AUC, :mod:`rtrl.experiments.curves`). The verdict
(:func:`verdict`, docs/report.md):

- **supported**: the claimed direction (a higher mean) holds on every covered env and is
  significant on at least half of them;
- **contradicted**: significant in the opposite direction on any covered env;
- otherwise **inconclusive at n seeds**;

always with the coverage, "2 of 6 envs". Claim (c) asks for a share of the envs: it is
supported when the direction holds on at least ⌈4/6 · covered⌉ covered envs including
each of Ant and Humanoid that is covered, significant on at least half; contradicted
when an opposite significant result makes that impossible (more than covered − ⌈4/6 ·
covered⌉ envs, or Ant or Humanoid).
"""

from __future__ import annotations

import math
import warnings
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from scipy import stats

ALPHA = 0.05


@dataclass(frozen=True)
class Claim:
    """``better`` beats ``worse`` (setting labels) on ``share`` of the envs, ``required``
    among them (env ids, matched on the name before ``-v``)."""

    key: str
    text: str
    better: str
    worse: str
    share: float = 1.0
    required: tuple[str, ...] = ()


CLAIMS = (
    Claim("a", "SAC does worse in RTMDP(E) than in E", "sac-e", "sac-rtmdp"),
    Claim("b", "RTAC outperforms SAC in RTMDP(E) on all tasks", "rtac", "sac-rtmdp"),
    Claim(
        "c",
        "RTAC (real time) outperforms SAC in E on 4 of 6 tasks, including Ant and Humanoid",
        "rtac",
        "sac-e",
        share=4 / 6,
        required=("Ant", "Humanoid"),
    ),
    Claim("d", "merged networks beat separate ones (RTAC)", "rtac", "rtac-separate"),
    Claim("e-rtac", "output normalisation is critical for merged RTAC", "rtac", "rtac-no-popart"),
    Claim("e-sac", "output normalisation helps SAC (in E)", "sac-e", "sac-e-no-popart"),
)


@dataclass(frozen=True)
class WelchTest:
    """One env's one-sided Welch t-test of ``better > worse`` on one metric."""

    env: str
    n_better: int
    n_worse: int
    difference: float  # mean(better) - mean(worse)
    p_greater: float  # H1: better > worse (nan when undefined: one seed, no variance)
    p_less: float  # H1: better < worse

    @property
    def holds(self) -> bool:
        return self.difference > 0

    @property
    def significant(self) -> bool:
        return self.p_greater < ALPHA  # False for nan

    @property
    def opposite(self) -> bool:
        return self.p_less < ALPHA


def welch(env: str, better: Sequence[float], worse: Sequence[float]) -> WelchTest:
    """:class:`WelchTest` of ``better > worse`` with ``scipy.stats.ttest_ind(equal_var=False)``."""
    with warnings.catch_warnings(), np.errstate(all="ignore"):
        warnings.simplefilter("ignore", RuntimeWarning)
        p = {
            side: float(stats.ttest_ind(better, worse, equal_var=False, alternative=side).pvalue)
            for side in ("greater", "less")
        }
    if np.var(better) == 0 and np.var(worse) == 0:  # no variance: undefined, never significant
        p = {"greater": math.nan, "less": math.nan}
    difference = float(np.mean(better) - np.mean(worse))
    return WelchTest(env, len(better), len(worse), difference, p["greater"], p["less"])


def is_required(claim: Claim, env: str) -> bool:
    """``Ant-v5`` is ``Ant``: the name before the version."""
    return env.rsplit("-v", 1)[0].split(":")[-1] in claim.required


def verdict(claim: Claim, tests: Sequence[WelchTest], envs_total: int) -> str:
    """The verdict on ``claim`` from its covered envs' tests (see the module docstring)."""
    coverage = f"{len(tests)} of {envs_total} envs"
    if not tests:
        return f"not covered (0 of {envs_total} envs)"
    needed = math.ceil(claim.share * len(tests) - 1e-9)
    required = [t for t in tests if is_required(claim, t.env)]
    holds = [t for t in tests if t.holds]
    significant = sum(t.significant for t in tests)
    opposite = [t for t in tests if t.opposite]
    if len(opposite) > len(tests) - needed or any(t.opposite for t in required):
        return f"contradicted ({coverage})"
    if len(holds) >= needed and all(t.holds for t in required) and significant >= len(tests) / 2:
        return f"supported ({coverage})"
    return f"inconclusive at {_seeds(tests)} ({coverage})"


def _seeds(tests: Sequence[WelchTest]) -> str:
    counts = sorted({n for t in tests for n in (t.n_better, t.n_worse)})
    if len(counts) == 1:
        return f"{counts[0]} seed" + ("s" if counts[0] != 1 else "")
    return f"{counts[0]}–{counts[-1]} seeds"
