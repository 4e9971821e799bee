"""Evaluation curves of a sweep folder: reading, the paper's smoothing and summary numbers.

A sweep folder (docs/sweeps.md) holds ``sweep.json`` and one run folder per
``<setting>/<env>/s<seed>``; each run's ``metrics.csv`` has an ``eval`` row per test. This
module reads those rows into :class:`RunCurve` s and computes what the figures and the
report show (docs/report.md):

- :func:`smooth`: the paper's smoothing (Ramstedt & Pal 2019, §5: "a centred moving average
  over 10 % of the test returns"), a centred window of ``max(1, round(0.1·n))`` evaluations
  of one run that shrinks at the edges;
- :func:`band`: mean and Student-t 95 % confidence band over seeds, per step, of the
  smoothed runs;
- :func:`final_return` (the mean of the last 10 % of a run's evaluations) and :func:`auc`
  (the trapezoid over env steps divided by the step span);
- :func:`cut`: a run's evaluations at steps ≤ N (``rtrl report --step N``, whose runs
  :func:`rtrl.experiments.run_status.read_judged` reads).
"""

from __future__ import annotations

import csv
import io
import json
from collections.abc import Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import TYPE_CHECKING, NamedTuple

import numpy as np
from scipy import stats

from rtrl.experiments.claims import Claim, declared_claims
from rtrl.experiments.sweep import env_folder_name

if TYPE_CHECKING:
    from rtrl.experiments.run_status import RunCounts


class CurveError(ValueError):
    """A folder that is not a readable sweep (one line for the CLI)."""


@dataclass(frozen=True)
class RunCurve:
    """The eval rows of one run: ``steps`` and ``returns``, both ``(n,)``, steps ascending."""

    steps: np.ndarray
    returns: np.ndarray
    seed: int = 0
    start_training: int | None = None
    """The run's ``start_training`` (from its config), if known: evaluations before it are
    of the untrained policy."""
    imputed_after: int | None = None
    """For a diverged run the report judges (:mod:`rtrl.experiments.run_status`): the step
    of its last measured evaluation; the returns after it are imputed. None: all measured."""


@dataclass
class SweepCurves:
    """Every run of a sweep folder that has at least one evaluation.

    ``runs[(setting, env)]`` lists the runs of a setting on an env (env ids as in
    sweep.json), seeds ascending; ``settings`` and ``envs`` keep sweep.json's order.
    """

    name: str
    settings: list[str]
    envs: list[str]
    runs: dict[tuple[str, str], list[RunCurve]] = field(default_factory=dict)
    unfinished: int = 0
    """Runs left out because they had not reached their steps yet (``finished_only``)."""
    steps: int | None = None
    """The sweep's steps (sweep.json), if recorded."""
    step: int | None = None
    """The step the runs were cut at (``rtrl report --step``); None: their whole curves."""
    counts: dict[tuple[str, str], RunCounts] = field(default_factory=dict)
    """Per (setting, env), the runs by status (:func:`rtrl.experiments.run_status.read_judged`;
    empty from :func:`read_sweep`)."""
    claims: tuple[Claim, ...] = ()
    """The sweep's declared claims (sweep.json's ``claims``); empty: the paper's are judged."""

    def of(self, setting: str, env: str) -> list[RunCurve]:
        """The runs of ``setting`` on ``env`` (empty if none)."""
        return self.runs.get((setting, env), [])


def is_sweep_dir(path: str | Path) -> bool:
    """True for a folder holding ``sweep.json``."""
    return Path(path, "sweep.json").is_file()


def read_run(run_dir: Path) -> RunCurve:
    """The eval rows of ``run_dir/metrics.csv`` (no rows: empty arrays); a last line
    without its newline is a row still being written and is left out."""
    text = (run_dir / "metrics.csv").read_text()
    text = text[: text.rfind("\n") + 1]
    rows = [r for r in csv.DictReader(io.StringIO(text)) if r["phase"] == "eval"]
    rows = [r for r in rows if r["return_mean"]]
    by_step = {int(r["step"]): float(r["return_mean"]) for r in rows}  # a resumed duplicate
    steps = np.array(sorted(by_step), dtype=np.int64)
    returns = np.array([by_step[s] for s in steps.tolist()], dtype=np.float64)
    seed = int(run_dir.name[1:]) if run_dir.name[1:].isdigit() else 0
    return RunCurve(steps, returns, seed, _start_training(run_dir))


def _start_training(run_dir: Path) -> int | None:
    try:
        config = json.loads((run_dir / "config.json").read_text())
        return int(config["train"]["start_training"])
    except (OSError, ValueError, KeyError, TypeError):
        return None


class SweepInfo(NamedTuple):
    """What sweep.json says about the sweep's runs."""

    name: str
    settings: list[str]
    envs: list[str]
    seeds: list[int]
    steps: int | None
    claims: tuple[Claim, ...] = ()
    """The declared claims (none in a sweep.json written before they existed)."""


def read_sweep_json(sweep_dir: str | Path) -> SweepInfo:
    """The settings, envs, seeds, steps and declared claims of ``sweep_dir/sweep.json``.

    Raises:
        CurveError: no or unreadable sweep.json, or a claim that is not one of its
            settings' (:func:`rtrl.experiments.claims.declared_claims`).
    """
    path = Path(sweep_dir, "sweep.json")
    try:
        data = json.loads(path.read_text())
        settings = [s["label"] for s in data["settings"]]
        envs, seeds = list(data["envs"]), [int(s) for s in data["seeds"]]
        steps = int(data["steps"]) if data.get("steps") is not None else None
        claims = declared_claims(data.get("claims", ()), settings)
    except (OSError, ValueError, KeyError, TypeError) as error:
        raise CurveError(f"{str(path)!r} is not a readable sweep.json ({error})") from None
    return SweepInfo(str(data.get("name", "")), settings, envs, seeds, steps, claims)


def run_folder(sweep_dir: str | Path, setting: str, env: str, seed: int) -> Path:
    """The folder of one run: ``<setting>/<env folder>/s<seed>``."""
    return Path(sweep_dir, setting, env_folder_name(env), f"s{seed}")


def read_sweep(sweep_dir: str | Path, finished_only: bool = False) -> SweepCurves:
    """The curves of every run folder of ``sweep_dir`` listed in its sweep.json; with
    ``finished_only``, of the runs that reached their steps (``finished.json``), so that
    statistics never compare runs trained for different lengths (the others are counted
    in ``SweepCurves.unfinished``). ``rtrl report`` reads a sweep with
    :func:`rtrl.experiments.run_status.read_judged` instead.

    Raises:
        CurveError: no or unreadable sweep.json, or no run with an evaluation yet.
    """
    info = read_sweep_json(sweep_dir)
    curves = SweepCurves(info.name, info.settings, info.envs, steps=info.steps, claims=info.claims)
    for setting in info.settings:
        for env in info.envs:
            folders = [run_folder(sweep_dir, setting, env, s) for s in info.seeds]
            started = [f for f in folders if (f / "metrics.csv").is_file()]
            if finished_only:
                done = [f for f in started if (f / "finished.json").is_file()]
                curves.unfinished += len(started) - len(done)
                started = done
            found = [read_run(f) for f in started]
            found = [run for run in found if len(run.steps)]
            if found:
                curves.runs[(setting, env)] = found
    if not curves.runs:
        raise CurveError(f"{str(sweep_dir)!r}: no run of the sweep has an evaluation yet")
    return curves


def cut(run: RunCurve, step: int) -> RunCurve:
    """``run`` with its evaluations at steps ``<= step`` only."""
    keep = run.steps <= step
    return replace(run, steps=run.steps[keep], returns=run.returns[keep])


def window_size(n: int) -> int:
    """The smoothing window for a run of ``n`` evaluations: ``max(1, round(0.1·n))``."""
    return max(1, round(0.1 * n))


def smooth(values: Sequence[float] | np.ndarray) -> np.ndarray:
    """Centred moving average over :func:`window_size` values, shrinking at the edges.

    Entry ``i`` is the mean of ``values[i - w//2 : i - w//2 + w]`` clipped to the array, so
    an even window reaches one further back than forward and the first and last entries
    average fewer values.
    """
    x = np.asarray(values, dtype=np.float64)
    w = window_size(len(x))
    lo = np.clip(np.arange(len(x)) - w // 2, 0, len(x))
    hi = np.clip(np.arange(len(x)) - w // 2 + w, 0, len(x))
    cumsum = np.concatenate([[0.0], np.cumsum(x)])
    return (cumsum[hi] - cumsum[lo]) / (hi - lo)


def t_halfwidth(values: Sequence[float] | np.ndarray, confidence: float = 0.95) -> float:
    """Half-width of the Student-t confidence interval of the mean (0 for one value)."""
    x = np.asarray(values, dtype=np.float64)
    if len(x) < 2:
        return 0.0
    quantile = float(stats.t.ppf(0.5 + confidence / 2, df=len(x) - 1))
    return quantile * float(np.std(x, ddof=1)) / len(x) ** 0.5


class Band(NamedTuple):
    """Per step ``(k,)``: the mean over seeds, its 95 % band and the number of seeds."""

    steps: np.ndarray
    mean: np.ndarray
    low: np.ndarray
    high: np.ndarray
    seeds: np.ndarray


def evaluation_steps(runs: Sequence[RunCurve]) -> list[np.ndarray]:
    """Each run's evaluation steps, those of one evaluation made equal where the runs took
    it a few steps apart: a run trained against a clock evaluates at the first episode end
    at or after each due step, which differs between seeds (random delays stretch episodes).
    The ``i``-th evaluations of the runs are one when they lie closer together than half
    the smallest gap between two evaluations of a run; they are then all put at the
    earliest of them. Runs evaluated at the same steps are returned as they are."""
    steps = [run.steps.astype(np.int64) for run in runs]
    gaps = [np.diff(s) for s in steps if len(s) > 1]
    if len(steps) < 2 or not gaps:
        return steps
    tolerance = min(int(g.min()) for g in gaps) / 2
    longest = max(len(s) for s in steps)
    firsts = []
    for i in range(longest):
        at = [int(s[i]) for s in steps if len(s) > i]
        if max(at) - min(at) >= tolerance:
            return steps  # different schedules: keep each run's own steps
        firsts.append(min(at))
    return [np.array(firsts[: len(s)], dtype=np.int64) for s in steps]


def band(runs: Sequence[RunCurve]) -> Band:
    """Smooth each run, then take mean ± t-CI over the runs that evaluated at each step
    (the steps of :func:`evaluation_steps`)."""
    by_step: dict[int, list[float]] = {}
    for run, steps in zip(runs, evaluation_steps(runs), strict=True):
        for step, value in zip(steps.tolist(), smooth(run.returns).tolist(), strict=True):
            by_step.setdefault(step, []).append(value)
    steps = np.array(sorted(by_step), dtype=np.int64)
    values = [by_step[s] for s in steps.tolist()]
    mean = np.array([np.mean(v) for v in values])
    width = np.array([t_halfwidth(v) for v in values])
    return Band(steps, mean, mean - width, mean + width, np.array([len(v) for v in values]))


def final_return(run: RunCurve) -> float:
    """The mean of the last ``max(1, round(0.1·n))`` of a run's ``n`` eval returns."""
    return float(np.mean(run.returns[-window_size(len(run.returns)) :]))


def auc(run: RunCurve) -> float:
    """Area under the (unsmoothed) eval curve over env steps divided by the step span: a
    step-weighted mean return; a run with one evaluation gives that return."""
    if len(run.steps) < 2:
        return float(run.returns[0])
    span = float(run.steps[-1] - run.steps[0])
    heights = (run.returns[1:] + run.returns[:-1]) / 2  # np.trapezoid needs numpy >= 2
    return float(np.sum(heights * np.diff(run.steps).astype(np.float64))) / span


class Summary(NamedTuple):
    """Mean and 95 % t-CI half-width over seeds of one number per run."""

    n: int
    mean: float
    ci95: float


def summarise(values: Sequence[float]) -> Summary:
    """:class:`Summary` of ``values`` (one per seed)."""
    return Summary(len(values), float(np.mean(values)), t_halfwidth(values))
