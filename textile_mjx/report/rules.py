"""The quantities and decision rules of the report's claims (:mod:`textile_mjx.report.claims`).

Every claim compares values per seed (the unit of replication):

* held-out evaluation metrics of ``eval.json`` (a seed's mean over its held-out episodes; for
  the properties of the planned paths the ``<name>_success`` means over the successful
  episodes, so a seed without a success gives no value);
* ``steps to 50% success``: the first env step at which a seed's training success rate (the
  trailing mean of Figure 10) reaches :data:`LEARNED`; a seed that never does counts as its
  budget (censored, so the number is a lower bound);
* ``change of S``: on a stability curve over training (Figure 11), the mean of its last
  quarter minus the mean of its first quarter;
* ``error band``: the mean over training of the across-seed standard deviation of the training
  success rate (one number per experiment).

Decision rules (95% intervals, Student t / Welch):

* *greater* / *less*: reproduced when the interval of the difference excludes 0 on the claimed
  side; otherwise not reproduced (not significant, or significant the other way).
* *similar*: reproduced when the interval of the difference lies inside +-``margin``.
* *at least*: reproduced when every interval's lower end is >= the threshold.
* *not lower*: reproduced unless the interval of the difference lies entirely below 0.
* *decreases*: reproduced when the interval of the mean change lies below 0.
* *wider band*: reproduced when the band is wider (a direction, no test), with >= 3 seeds each.

Fewer than two seeds on a side (three for the band) or a missing experiment: ``not enough
runs``; a metric the evaluation did not record: ``not measured``.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import NamedTuple

import numpy as np

from textile_mjx.report import evals, stats
from textile_mjx.report.runs import ExperimentRuns
from textile_mjx.report.tables import display

__all__ = [
    "LEARNED",
    "NOT_ENOUGH",
    "NOT_MEASURED",
    "NOT_REPRODUCED",
    "REPRODUCED",
    "RULES",
    "SIMILAR_MARGIN",
    "Claim",
    "EvalMetric",
    "Values",
    "at_least",
    "band_width",
    "compare",
    "decreases",
    "not_lower",
    "s_change",
    "similar",
    "steps_to_learn",
    "wider_band",
]

REPRODUCED = "reproduced"
NOT_REPRODUCED = "not reproduced"
NOT_ENOUGH = "not enough runs"
NOT_MEASURED = "not measured"

#: Training success rate at which a seed counts as having found suitable paths.
LEARNED = 0.5
#: Margin of a *similar* claim on the success rate.
SIMILAR_MARGIN = 0.1

Groups = dict[str, ExperimentRuns]


class Values(NamedTuple):
    """Values per seed of one quantity of one experiment, and how to say them."""

    v: np.ndarray
    note: str = ""  # e.g. "2 censored"


# ----------------------------------------------------------------------------- quantities
#: Training success: of the episodes that started near A where logged (the exploring starts
#: next to B left out), else of all episodes.
TRAINING_SUCCESS = ("success_from_a", "success")


def steps_to_learn(er: ExperimentRuns) -> Values:
    """Env steps per seed until the trailing-mean training success reaches :data:`LEARNED`."""
    _, cs = er.first_curves(*TRAINING_SUCCESS)
    if cs is None:
        return Values(np.zeros(0))
    window = stats.default_window(cs.x.size)
    out, censored = [], 0
    for row in cs.y:
        t = stats.steps_to_level(cs.x, stats.smooth(row, window), LEARNED)
        if math.isnan(t):
            t, censored = float(cs.x[-1]), censored + 1
        out.append(t)
    return Values(np.array(out), f"{censored} censored at the budget" if censored else "")


def s_change(er: ExperimentRuns) -> Values:
    """Per stability curve over training: mean of its last quarter minus mean of its first
    quarter."""
    cs = er.curves("eval/stability")
    if cs is None:
        return Values(np.zeros(0))
    out = []
    for row in cs.y:
        y = row[np.isfinite(row)]
        if y.size < 2:
            continue
        k = max(1, y.size // 4)
        out.append(float(np.mean(y[-k:]) - np.mean(y[:k])))
    return Values(np.array(out))


def band_width(er: ExperimentRuns) -> tuple[float, int]:
    """Mean over training of the across-seed std of the training success (and the seeds)."""
    _, cs = er.first_curves(*TRAINING_SUCCESS)
    if cs is None or cs.y.shape[0] < 2:
        return math.nan, 0 if cs is None else cs.y.shape[0]
    window = stats.default_window(cs.x.size)
    sm = np.vstack([stats.smooth(r, window) for r in cs.y])
    ok = np.isfinite(sm).sum(axis=0) >= 2
    if not ok.any():
        return math.nan, cs.y.shape[0]
    return float(np.mean(np.nanstd(sm[:, ok], axis=0, ddof=1))), cs.y.shape[0]


# ----------------------------------------------------------------------------- formatting
def _g(x: float) -> str:
    if not math.isfinite(x):
        return "nan"
    if abs(x) >= 1e3:
        return f"{x:,.0f}"
    return f"{x:.3g}"


def _side(name: str, val: Values) -> str:
    m = stats.mean_ci(val.v)
    if m.n == 0:
        return f"{display(name)}: no values"
    ci = "" if not math.isfinite(m.half) else f" ± {_g(m.half)}"
    note = f", {val.note}" if val.note else ""
    return f"{display(name)} {_g(m.mean)}{ci} (n={m.n}{note})"


def _diff(d: stats.Diff) -> str:
    if not math.isfinite(d.lo):
        return f"diff {_g(d.diff)}"
    return f"diff {_g(d.diff)} [{_g(d.lo)}, {_g(d.hi)}]"


# ----------------------------------------------------------------------------- rules
Source = Callable[[ExperimentRuns], Values]


class EvalMetric(NamedTuple):
    """Source: a held-out evaluation metric per seed."""

    metric: str

    def __call__(self, er: ExperimentRuns) -> Values:
        return Values(evals.values(er, self.metric))


def _gather(groups: Groups, names: tuple[str, ...], source: Source,
            need: int = 2) -> tuple[dict[str, Values] | None, str, str]:
    """Values of each experiment, or why there are not enough (status, numbers)."""
    missing = [n for n in names if n not in groups or not groups[n].used]
    if missing:
        return None, NOT_ENOUGH, "no finished runs of " + ", ".join(missing)
    vals = {n: source(groups[n]) for n in names}
    if isinstance(source, EvalMetric):
        metric = source.metric
        unevaluated = [n for n in names if not groups[n].evaluated]
        if unevaluated:
            return None, NOT_ENOUGH, "not evaluated: " + ", ".join(unevaluated)
        recorded = {n for n in names for run in groups[n].evaluated
                    for seed in run.eval["seeds"] if metric in seed["metrics"]}
        if metric != "q_jitter_success" and not recorded:
            return None, NOT_MEASURED, f"eval.json records no {metric!r}"
    short = [n for n in names if np.isfinite(vals[n].v).sum() < need]
    if short:
        text = "; ".join(_side(n, vals[n]) for n in names)
        if isinstance(source, EvalMetric) and source.metric.endswith("_success"):
            text += " (a seed without a successful episode has no value)"
        return None, NOT_ENOUGH, f"{text}; need >= {need} seeds each"
    return vals, "", ""


class Claim(NamedTuple):
    """A claim of Section 6.3 and how it is tested."""

    id: str
    figure: str
    claim: str
    test: str
    check: Callable[[Groups], tuple[str, str]]


def _pairwise(a: str, b: str, source: Source, decide: Callable, suffix: str = "") -> Callable:
    """A check of ``a`` against ``b``: the Welch interval ``d`` of ``a - b`` over seeds and the
    text naming both sides, handed to ``decide(d, text) -> (status, text)``."""

    def check(groups: Groups) -> tuple[str, str]:
        vals, status, text = _gather(groups, (a, b), source)
        if vals is None:
            return status, text
        d = stats.welch_diff(vals[a].v, vals[b].v)
        return decide(d, f"{_side(a, vals[a])} vs {_side(b, vals[b])}; {_diff(d)}{suffix}")

    return check


def compare(a: str, b: str, source: Source, sign: int) -> Callable[[Groups], tuple[str, str]]:
    """a > b (``sign`` +1) or a < b (-1), by the Welch interval of ``a - b``."""

    def decide(d, text):
        if (sign > 0 and d.lo > 0) or (sign < 0 and d.hi < 0):
            return REPRODUCED, text
        wrong = (sign > 0 and d.hi < 0) or (sign < 0 and d.lo > 0)
        return NOT_REPRODUCED, text + ("; significant the other way" if wrong
                                       else "; not significant")

    return _pairwise(a, b, source, decide)


def similar(a: str, b: str, source: Source, margin: float) -> Callable:
    def decide(d, text):
        if -margin <= d.lo and d.hi <= margin:
            return REPRODUCED, text
        return NOT_REPRODUCED, text + "; the interval leaves the margin"

    return _pairwise(a, b, source, decide, f", margin ±{margin:g}")


def not_lower(a: str, b: str, source: Source) -> Callable:
    def decide(d, text):
        if d.hi < 0:
            return NOT_REPRODUCED, text + f"; {display(a)} significantly lower"
        return REPRODUCED, text

    return _pairwise(a, b, source, decide)


def at_least(names: tuple[str, ...], source: Source, threshold: float) -> Callable:
    def check(groups: Groups) -> tuple[str, str]:
        vals, status, text = _gather(groups, names, source)
        if vals is None:
            return status, text
        lows = {n: stats.mean_ci(vals[n].v).lo for n in names}
        text = "; ".join(f"{_side(n, vals[n])}, lower end {_g(lows[n])}" for n in names)
        if all(lo >= threshold for lo in lows.values()):
            return REPRODUCED, text
        return NOT_REPRODUCED, text + f"; a lower end is below {threshold:g}"

    return check


def decreases(name: str) -> Callable:
    def check(groups: Groups) -> tuple[str, str]:
        vals, status, text = _gather(groups, (name,), s_change)
        if vals is None:
            return status, text.replace("no values", "no stability curve over training")
        m = stats.mean_ci(vals[name].v)
        text = (f"change of S, last minus first quarter of training: "
                f"{_side(name, vals[name])}, interval [{_g(m.lo)}, {_g(m.hi)}]")
        if m.hi < 0:
            return REPRODUCED, text
        return NOT_REPRODUCED, text + ("; S rose" if m.lo > 0 else "; not significant")

    return check


def wider_band(a: str, b: str) -> Callable:
    def check(groups: Groups) -> tuple[str, str]:
        missing = [n for n in (a, b) if n not in groups or not groups[n].used]
        if missing:
            return NOT_ENOUGH, "no finished runs of " + ", ".join(missing)
        (wa, na), (wb, nb) = band_width(groups[a]), band_width(groups[b])
        text = (f"mean across-seed std of the training success: {display(a)} {_g(wa)} "
                f"(n={na}) vs {display(b)} {_g(wb)} (n={nb})")
        if na < 3 or nb < 3 or not (math.isfinite(wa) and math.isfinite(wb)):
            return NOT_ENOUGH, text + "; need >= 3 seeds each with per-seed curves"
        return (REPRODUCED if wa > wb else NOT_REPRODUCED), text + "; direction only, no test"

    return check


#: The decision rules, as the claims page states them.
RULES = (
    "*greater* / *less*: reproduced when the interval of the difference excludes 0 on the "
    "claimed side; otherwise not reproduced (not significant, or significant the other way)",
    f"*similar*: reproduced when the interval of the difference lies within ±{SIMILAR_MARGIN:g}",
    "*at least*: reproduced when every 95% CI lower end reaches the threshold",
    "*not lower*: reproduced unless the interval of the difference lies entirely below 0",
    "*decreases*: reproduced when the 95% CI of the mean change lies below 0",
    "*wider band*: reproduced when the band is wider (direction only, no test; >= 3 seeds each)",
    f"steps to {LEARNED:.0%} training success: first env step at which a seed's trailing-mean "
    "training success rate reaches it; a seed that never does counts as its budget (censored)",
    "path properties (length, time, steps, joint speed, S, mileage, clearance, jitter) are "
    "each seed's means over its successful held-out episodes (the `_success` metrics)",
    "not enough runs: an experiment has no finished or no evaluated runs, or fewer than 2 "
    "seeds (3 for the band) give the value; not measured: eval.json does not record the metric",
)
