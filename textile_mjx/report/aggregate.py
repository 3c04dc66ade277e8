"""Aggregate statistics of the held-out evaluation across seeds with rliable (Agarwal et al.,
"Deep Reinforcement Learning at the Edge of the Statistical Precipice", NeurIPS 2021): the
interquartile mean (IQM) with a bootstrap interval, the probability of improvement
P(X > Y) of the EA and EM versions over the base version, performance profiles, and IQM
sample-efficiency curves (Figure 19: :mod:`.aggregate_figure`).

The per-seed values are the held-out ``eval.json`` means (:func:`textile_mjx.report.evals.values`);
seeds without a finite value are left out. Every interval is a 95% percentile interval of
rliable's stratified bootstrap over seeds (one task, so it resamples the seeds), seeded: the same
inputs and ``seed`` give the same numbers, and the caller's global NumPy random state is left as
it was.
"""

from __future__ import annotations

import contextlib
from collections.abc import Iterator, Sequence
from typing import NamedTuple

import numpy as np
import scipy.stats
from rliable import library as rly
from rliable import metrics as rly_metrics

from textile_mjx.report import evals
from textile_mjx.report.figures import ALGOS, VARIANTS
from textile_mjx.report.runs import ExperimentRuns
from textile_mjx.report.tables import display, label

__all__ = [
    "ORDER",
    "PAIRS",
    "REFERENCE",
    "EfficiencyCurve",
    "Estimate",
    "ImprovementRow",
    "ImprovementTable",
    "IqmRow",
    "Profile",
    "efficiency_curves",
    "improvement",
    "improvement_table",
    "iqm_estimate",
    "iqm_table",
    "markdown",
    "performance_profiles",
    "prefix",
    "seed_scores",
]

Groups = dict[str, ExperimentRuns]

#: The twelve experiments, algorithm by algorithm: ppo, ea_ppo, em_ppo, sac, ...
ORDER = tuple(p + a for a in ALGOS for p in VARIANTS)
#: (X, Y) pairs of P(X > Y): the EA and the EM version against the base version.
PAIRS = tuple((p + a, a) for a in ALGOS for p in ("ea_", "em_"))
REFERENCE = ('Agarwal et al., "Deep Reinforcement Learning at the Edge of the Statistical '
             'Precipice", NeurIPS 2021 (rliable)')
CONFIDENCE = 0.95


class Estimate(NamedTuple):
    """A point estimate with its 95% bootstrap interval ``[lo, hi]``."""

    point: float
    lo: float
    hi: float

    def fmt(self, digits: int = 3) -> str:
        """``"0.812 [0.7, 0.9]"``."""
        return f"{self.point:.{digits}g} [{self.lo:.{digits}g}, {self.hi:.{digits}g}]"


class IqmRow(NamedTuple):
    """One experiment's held-out metric over its ``n`` seeds."""

    experiment: str
    n: int
    iqm: Estimate
    mean: float
    median: float


class ImprovementRow(NamedTuple):
    """P(X > Y) of experiment ``x`` over ``y`` from ``n_x`` and ``n_y`` seeds."""

    x: str
    y: str
    p: Estimate
    n_x: int
    n_y: int


class ImprovementTable(NamedTuple):
    rows: list[ImprovementRow]
    skipped: list[tuple[str, str, str]]  # (x, y, why not compared)


class Profile(NamedTuple):
    """Performance profile of one version: fraction of seeds scoring above each ``tau``."""

    version: str  # "base", "EA", "EM"
    tau: np.ndarray  # (K,)
    fraction: np.ndarray  # (K,)
    lo: np.ndarray  # (K,) 95% bootstrap interval
    hi: np.ndarray  # (K,)
    n: int  # seeds pooled over the version's algorithms
    experiments: tuple[str, ...]


class EfficiencyCurve(NamedTuple):
    """IQM over the curves of one experiment at each env step of ``x``."""

    experiment: str
    x: np.ndarray  # (T,) env steps per seed
    iqm: np.ndarray  # (T,)
    lo: np.ndarray  # (T,) 95% bootstrap interval
    hi: np.ndarray  # (T,)
    n: int  # curves
    per_seed: bool  # every curve is one seed (else a run's mean over its seeds)


# ----------------------------------------------------------------------------- estimators
@contextlib.contextmanager
def _seeded(seed: int) -> Iterator[None]:
    # rliable's bootstraps draw their resampling indices from NumPy's global random state
    # (its random_state argument does not reach them), so seed it here and restore it after.
    state = np.random.get_state()  # noqa: NPY002
    np.random.seed(seed)  # noqa: NPY002
    try:
        yield
    finally:
        np.random.set_state(state)  # noqa: NPY002


def _column(x) -> np.ndarray:
    """Finite values of ``x`` as rliable's ``(num_runs, num_tasks=1)`` score matrix."""
    x = np.asarray(x, dtype=np.float64).ravel()
    return x[np.isfinite(x)].reshape(-1, 1)


def _estimate(point, interval) -> Estimate:
    lo, hi = np.asarray(interval, dtype=np.float64).reshape(2, -1)[:, 0]
    return Estimate(float(np.asarray(point).ravel()[0]), float(lo), float(hi))


def iqm_estimate(x, reps: int = 2000, seed: int = 0) -> Estimate:
    """Interquartile mean of the values ``x`` ``(n,)`` (the 25% trimmed mean: the mean of the
    middle half) with its 95% bootstrap interval over the values; non-finite ones left out.

    Example:
        >>> e = iqm_estimate([0.0, 1, 2, 3, 4, 5, 6, 100], reps=200)
        >>> e.point, e.lo <= e.point <= e.hi
        (3.5, True)
    """
    scores = _column(x)
    if scores.shape[0] == 0:
        raise ValueError("iqm_estimate needs at least one finite value")
    with _seeded(seed):
        point, interval = rly.get_interval_estimates(
            {"x": scores}, lambda s: np.array([rly_metrics.aggregate_iqm(s)]), reps=reps,
            confidence_interval_size=CONFIDENCE)
    return _estimate(point["x"], interval["x"])


def improvement(x, y, reps: int = 2000, seed: int = 0) -> Estimate:
    """P(X > Y) of the values ``x`` ``(n_x,)`` over ``y`` ``(n_y,)``: the fraction of the pairs
    ``(x_i, y_j)`` with ``x_i > y_j``, ties counting half (0.5: no difference), with its 95%
    bootstrap interval resampling ``x`` and ``y`` independently.

    Example:
        >>> round(improvement([1.0, 2, 3], [0.0, 1, 2], reps=100).point, 4)  # (6 + 2/2) / 9
        0.7778
    """
    sx, sy = _column(x), _column(y)
    if sx.shape[0] == 0 or sy.shape[0] == 0:
        raise ValueError("improvement needs at least one finite value on each side")
    with _seeded(seed):
        point, interval = rly.get_interval_estimates(
            {"xy": [sx, sy]}, rly_metrics.probability_of_improvement, reps=reps,
            confidence_interval_size=CONFIDENCE)
    return _estimate(point["xy"], interval["xy"])


def seed_scores(er: ExperimentRuns | None, metric: str = "success") -> np.ndarray:
    """The finite per-seed held-out values ``(n,)`` of ``metric`` of ``er``'s evaluated runs."""
    v = evals.values(er, metric)
    return v[np.isfinite(v)]


def prefix(name: str) -> str:
    """``"ea_ppo"`` -> ``"ea_"``, ``"ppo"`` -> ``""``."""
    return name[: len(name) - len(name.split("_")[-1])]


def _names(groups: Groups) -> list[str]:
    return [n for n in ORDER if n in groups]


# ----------------------------------------------------------------------------- tables
def iqm_table(groups: Groups, metric: str = "success", reps: int = 2000,
              seed: int = 0) -> list[IqmRow]:
    """Per experiment of :data:`ORDER` with evaluated seeds: the IQM of ``metric`` with its
    interval, the mean and the median over the seeds."""
    rows = []
    for name in _names(groups):
        x = seed_scores(groups[name], metric)
        if x.size:
            rows.append(IqmRow(name, int(x.size), iqm_estimate(x, reps, seed),
                               float(np.mean(x)), float(np.median(x))))
    return rows


def improvement_table(groups: Groups, metric: str = "success", reps: int = 2000,
                      seed: int = 0) -> ImprovementTable:
    """P(X > Y) of ``metric`` for each pair of :data:`PAIRS` (EA and EM vs base); pairs with a
    side without evaluated seeds are listed in ``skipped``."""
    rows, skipped = [], []
    for x_name, y_name in PAIRS:
        if x_name not in groups and y_name not in groups:
            skipped.append((x_name, y_name, "no runs of either"))
            continue
        x = seed_scores(groups.get(x_name), metric)
        y = seed_scores(groups.get(y_name), metric)
        missing = [display(n) for n, v in ((x_name, x), (y_name, y)) if v.size == 0]
        if missing:
            skipped.append((x_name, y_name, f"no evaluated seeds of {' and '.join(missing)}"))
            continue
        rows.append(ImprovementRow(x_name, y_name, improvement(x, y, reps, seed),
                                   int(x.size), int(y.size)))
    return ImprovementTable(rows, skipped)


def markdown(groups: Groups, metric: str = "success", reps: int = 2000, seed: int = 0) -> str:
    """The aggregate-statistics section: the IQM table and the P(X > Y) table of ``metric``."""
    what = label(metric)
    lines = [f"## Aggregate statistics of the held-out {what} (rliable)", ""]
    rows = iqm_table(groups, metric, reps, seed)
    if not rows:
        return "\n".join(lines + ["No evaluated runs yet (no `eval.json` with this metric).",
                                  ""])
    lines += [
        f"Per seed, the held-out {what} of `eval.json`; n seeds per experiment. IQM is the "
        "mean of the middle 50% of the seeds' values (the 25% trimmed mean), and P(X > Y) the "
        "probability that a seed of X scores above a seed of Y (ties count half; 0.5 means no "
        "difference); the intervals [lo, hi] are 95% stratified bootstrap intervals over seeds "
        f"({reps:,} resamples, seed {seed}). Reference: {REFERENCE}.",
        "",
        "| experiment | n | IQM [95% CI] | mean | median |",
        "|---|---:|---|---:|---:|",
    ]
    lines += [f"| {display(r.experiment)} | {r.n} | {r.iqm.fmt()} | {r.mean:.3g} | "
              f"{r.median:.3g} |" for r in rows]
    table = improvement_table(groups, metric, reps, seed)
    lines += ["", "| pair | P(X > Y) [95% CI] | n (X, Y) |", "|---|---|---|"]
    lines += [f"| {display(r.x)} > {display(r.y)} | {r.p.fmt()} | {r.n_x}, {r.n_y} |"
              for r in table.rows]
    if not table.rows:
        lines.append("| - | no pair with evaluated seeds on both sides | - |")
    if table.skipped:
        lines += ["", "Pairs not compared: " + "; ".join(
            f"{display(x)} vs {display(y)} ({why})" for x, y, why in table.skipped) + "."]
    return "\n".join(lines + [""])


# ----------------------------------------------------------------------------- curves
def performance_profiles(groups: Groups, metric: str = "success",
                         tau: Sequence[float] | None = None, reps: int = 2000,
                         seed: int = 0) -> list[Profile]:
    """Per version (base, EA, EM): the fraction of seeds, pooled over the algorithms, whose
    ``metric`` exceeds each threshold of ``tau`` (default 51 points over ``[0, 1]``)."""
    taus = np.linspace(0.0, 1.0, 51) if tau is None else np.asarray(tau, dtype=np.float64)
    out = []
    for pre, (version, _) in VARIANTS.items():
        names = tuple(pre + a for a in ALGOS if pre + a in groups
                      and seed_scores(groups[pre + a], metric).size)
        if not names:
            continue
        scores = np.concatenate([seed_scores(groups[n], metric) for n in names]).reshape(-1, 1)
        with _seeded(seed):
            prof, ci = rly.create_performance_profile({version: scores}, taus, reps=reps,
                                                      confidence_interval_size=CONFIDENCE)
        lo, hi = np.asarray(ci[version], dtype=np.float64)
        out.append(Profile(version, taus, np.asarray(prof[version], dtype=np.float64), lo, hi,
                           int(scores.shape[0]), names))
    return out


def _on_grid(grid: np.ndarray, x: np.ndarray, y: np.ndarray) -> np.ndarray:
    ok = np.isfinite(y)
    out = np.full(grid.shape, np.nan)
    if ok.sum() == 0:
        return out
    inside = (grid >= x[ok][0]) & (grid <= x[ok][-1])
    out[inside] = np.interp(grid[inside], x[ok], y[ok])
    return out


def _iqm_per_step(scores: np.ndarray) -> np.ndarray:
    # rliable_metrics.aggregate_iqm (scipy's 25% trimmed mean) of each column at once
    return scipy.stats.trim_mean(scores, 0.25, axis=0)


def efficiency_curves(groups: Groups, key: str = "eval/success", points: int = 25,
                      reps: int = 2000, seed: int = 0) -> list[EfficiencyCurve]:
    """Per experiment of :data:`ORDER`: the IQM over its ``key`` curves on a grid of ``points``
    env steps common to all experiments, at the steps all its curves reach, with 95%
    bootstrap bands over the curves."""
    found = []
    for name in _names(groups):
        er = groups[name]
        cs = er.curves(key) if er.used else None
        if cs is None:
            continue
        y = cs.y[np.isfinite(cs.y).any(axis=1)]
        if y.size:
            found.append((name, cs.x, y, cs.per_seed))
    if not found:
        return []
    grid = np.linspace(min(f[1][0] for f in found), max(f[1][-1] for f in found), points)
    out = []
    for name, x, y, per_seed in found:
        on = np.vstack([_on_grid(grid, x, row) for row in y])
        keep = np.isfinite(on).all(axis=0)
        if not keep.any():
            continue
        with _seeded(seed):
            point, ci = rly.get_interval_estimates({name: on[:, keep]}, _iqm_per_step,
                                                   reps=reps,
                                                   confidence_interval_size=CONFIDENCE)
        lo, hi = np.asarray(ci[name], dtype=np.float64)
        out.append(EfficiencyCurve(name, grid[keep], np.asarray(point[name], np.float64), lo,
                                   hi, int(on.shape[0]), per_seed))
    return out
