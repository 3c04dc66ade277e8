"""Aggregate statistics of the held-out evaluation across seeds with rliable (Agarwal et al.,
"Deep Reinforcement Learning at the Edge of the Statistical Precipice", NeurIPS 2021): the
interquartile mean (IQM) with a bootstrap interval, the probability of improvement
P(X > Y) of the EA and EM versions over the base version, performance profiles, and IQM
sample-efficiency curves (Figure 19).

The per-seed values are the held-out ``eval.json`` means (:func:`textile_mjx.report.evals.values`);
seeds without a finite value are left out. Every interval is a 95% percentile interval of
rliable's stratified bootstrap over seeds (one task, so it resamples the seeds), seeded: the same
inputs and ``seed`` give the same numbers, and the caller's global NumPy random state is left as
it was.
"""

from __future__ import annotations

import contextlib
from collections.abc import Iterator, Sequence
from pathlib import Path
from typing import NamedTuple

import numpy as np
import scipy.stats
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure
from matplotlib.ticker import FuncFormatter
from rliable import library as rly
from rliable import metrics as rly_metrics
from rliable import plot_utils

from textile_mjx.report import evals
from textile_mjx.report.figures import ALGOS, VARIANTS, FigureOut, source_line
from textile_mjx.report.runs import ExperimentRuns
from textile_mjx.report.tables import display, label

__all__ = [
    "ALGO_COLORS",
    "ORDER",
    "PAIRS",
    "REFERENCE",
    "VERSION_STYLES",
    "EfficiencyCurve",
    "Estimate",
    "ImprovementRow",
    "ImprovementTable",
    "IqmRow",
    "Profile",
    "efficiency_curves",
    "fig_aggregate",
    "improvement",
    "improvement_table",
    "iqm_estimate",
    "iqm_table",
    "markdown",
    "performance_profiles",
    "seed_scores",
]

Groups = dict[str, ExperimentRuns]

#: The twelve experiments, algorithm by algorithm: ppo, ea_ppo, em_ppo, sac, ...
ORDER = tuple(p + a for a in ALGOS for p in VARIANTS)
#: (X, Y) pairs of P(X > Y): the EA and the EM version against the base version.
PAIRS = tuple((p + a, a) for a in ALGOS for p in ("ea_", "em_"))
ALGO_COLORS = {"ppo": "tab:blue", "sac": "tab:red", "ddpg": "tab:purple", "td3": "tab:brown"}
VERSION_STYLES = {"": "-", "ea_": "--", "em_": ":"}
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


def _prefix(name: str) -> str:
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
    for prefix, (version, _) in VARIANTS.items():
        names = tuple(prefix + a for a in ALGOS if prefix + a in groups
                      and seed_scores(groups[prefix + a], metric).size)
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


# ----------------------------------------------------------------------------- figure
def _note(ax, text: str) -> None:
    ax.text(0.5, 0.5, text, transform=ax.transAxes, ha="center", va="center", fontsize=10,
            color="0.4", wrap=True)
    ax.set_xticks([])
    ax.set_yticks([])


def _panel_iqm(ax, rows: list[IqmRow]) -> None:
    for i, r in enumerate(rows):
        color = VARIANTS.get(_prefix(r.experiment), ("", "0.3"))[1]
        ax.barh(i, r.iqm.hi - r.iqm.lo, left=r.iqm.lo, height=0.6, color=color, alpha=0.75)
        ax.vlines(r.iqm.point, i - 0.3, i + 0.3, color="k")
    ax.set_yticks(range(len(rows)), [f"{display(r.experiment)} (n={r.n})" for r in rows])
    ax.set_ylim(max(len(rows), 4) - 0.5, -0.5)  # top to bottom; a lone bar stays thin
    ax.set_xlim(-0.03, 1.03)
    ax.set_xlabel("IQM of the held-out success rate")
    ax.grid(axis="x", alpha=0.3)
    ax.set_title("(a) IQM with 95% bootstrap interval", loc="left")


def _panel_improvement(ax, table: ImprovementTable) -> None:
    if not table.rows:
        _note(ax, "no pair with evaluated seeds on both sides")
    else:
        sep = ","
        rows = table.rows[::-1]  # rliable draws the first pair at the bottom
        est = {f"{display(r.x)}{sep}{display(r.y)}": r.p.point for r in rows}
        ci = {f"{display(r.x)}{sep}{display(r.y)}": np.array([r.p.lo, r.p.hi]) for r in rows}
        colors = [VARIANTS.get(_prefix(r.x), ("", "0.3"))[1] for r in rows]
        plot_utils.plot_probability_of_improvement(
            est, ci, pair_separator=sep, ax=ax, colors=colors, xticks=[0, 0.25, 0.5, 0.75, 1],
            xlabel="P(X > Y), held-out success", left_ylabel="", right_ylabel="",
            labelsize="medium", ticklabelsize="medium")
        ax.axvline(0.5, color="0.4", lw=1, ls="--")
    ax.set_title("(b) P(X > Y): X (left) over the base version Y (right)", loc="left")


def _panel_profiles(ax, profiles: list[Profile]) -> None:
    if not profiles:
        _note(ax, "no evaluated seeds")
    else:
        plot_utils.plot_performance_profiles(
            {f"{p.version} (n={p.n})": p.fraction for p in profiles}, profiles[0].tau,
            performance_profile_cis={f"{p.version} (n={p.n})": (p.lo, p.hi) for p in profiles},
            ax=ax,
            colors={f"{p.version} (n={p.n})": _version_color(p.version) for p in profiles},
            xlabel=r"held-out success rate $\tau$",
            ylabel=r"fraction of seeds with success > $\tau$",
            labelsize="medium", ticklabelsize="medium", legend=True, legendsize="small")
    ax.set_title("(c) performance profiles, seeds pooled over the algorithms", loc="left")


def _version_color(version: str) -> str:
    return next(c for v, c in VARIANTS.values() if v == version)


def _steps(v: float, _pos=None) -> str:
    """Tick label of an env-step axis: ``250k``, ``1.5M``."""
    for scale, suffix in ((1e6, "M"), (1e3, "k")):
        if abs(v) >= scale:
            return f"{v / scale:g}{suffix}"
    return f"{v:g}"


def _panel_efficiency(ax, curves: list[EfficiencyCurve]) -> None:
    ax.set_title("(d) IQM of the validation success over training", loc="left")
    if not curves:
        _note(ax, "no eval/success logged during training")
        return
    for c in curves:
        color = ALGO_COLORS.get(c.experiment.split("_")[-1], "0.3")
        ls = VERSION_STYLES.get(_prefix(c.experiment), "-")
        ax.plot(c.x, c.iqm, color=color, ls=ls, lw=1.8,
                marker="o", ms=3, label=f"{display(c.experiment)} (n={c.n})")
        ax.fill_between(c.x, c.lo, c.hi, color=color, alpha=0.12, lw=0)
    ax.set_ylim(-0.03, 1.03)
    ax.xaxis.set_major_formatter(FuncFormatter(_steps))
    ax.set_xlabel("env steps per seed")
    ax.set_ylabel("IQM of eval/success")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7, ncol=3, loc="best")


def fig_aggregate(groups: Groups, out: Path, *, reps: int = 2000,
                  seed: int = 0) -> FigureOut | None:
    """Figure 19 (``out/fig19_aggregate.png``): (a) IQM of the held-out success per experiment,
    (b) P(X > Y) of EA and EM over base, (c) performance profiles per version, (d) IQM of the
    validation success over env steps; None when no experiment has evaluated seeds."""
    rows = iqm_table(groups, "success", reps, seed)
    if not rows:
        return None
    table = improvement_table(groups, "success", reps, seed)
    profiles = performance_profiles(groups, "success", reps=reps, seed=seed)
    curves = efficiency_curves(groups, "eval/success", reps=reps, seed=seed)
    fig = Figure(figsize=(16, 11), layout="constrained")
    axes = fig.subplots(2, 2)
    _panel_iqm(axes[0][0], rows)
    _panel_improvement(axes[0][1], table)
    _panel_profiles(axes[1][0], profiles)
    _panel_efficiency(axes[1][1], curves)
    fig.suptitle("Aggregate statistics across seeds (rliable; Agarwal et al., NeurIPS 2021)")
    FigureCanvasAgg(fig)
    path = Path(out) / "fig19_aggregate.png"
    fig.savefig(path, dpi=110)
    sources = "; ".join(source_line(groups[r.experiment], seeds=r.n) for r in rows)
    skipped = ("" if not table.skipped else " Pairs not compared: " + "; ".join(
        f"{display(x)} vs {display(y)} ({why})" for x, y, why in table.skipped) + ".")
    kinds = {c.per_seed for c in curves}
    unit = ("one curve per seed" if kinds == {True} else
            "some curves are a run's mean over its seeds (no per-seed log)" if curves else "")
    caption = (
        "Aggregate statistics of the held-out success rate (eval.json, one value per seed). "
        "(a) interquartile mean (mean of the middle 50% of the seeds) with its 95% stratified "
        "bootstrap interval over seeds; (b) probability that a seed of the EA or EM version "
        "scores above a seed of the base version (ties count half; 0.5 = no difference), with "
        "its 95% bootstrap interval; (c) fraction of seeds (pooled over the four algorithms) "
        "whose success exceeds τ, with 95% bands; (d) IQM of the success on the evaluation "
        "spools during training (eval/success) over env steps, curves interpolated onto a "
        f"common grid, with 95% pointwise bootstrap bands{'; ' + unit if unit else ''}; "
        "colour: algorithm, line style: base (solid), EA (dashed), EM (dotted). "
        f"{reps:,} bootstrap resamples, seed {seed}. Reference: {REFERENCE}.{skipped} "
        f"Runs: {sources}.")
    return FigureOut(path, caption)
