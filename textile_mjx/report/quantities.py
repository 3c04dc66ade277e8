"""The per-seed quantities the report's claims compare (:mod:`textile_mjx.report.rules`), with
their equivalence margins (:data:`MARGINS`): held-out metrics of ``eval.json``
(:class:`EvalMetric`; path properties as ``<name>_success`` means over the successful
episodes), env steps to :data:`LEARNED` training success (right-censored at the budget), the
change of S over training and the across-seed error band of the training success.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np

from textile_mjx.report import evals, stats
from textile_mjx.report.runs import ExperimentRuns

__all__ = ["LEARNED", "MARGINS", "TRAINING_SUCCESS", "EvalMetric", "Margin", "Values",
           "band_width", "band_widths", "s_change", "s_quarters", "smoothed_success",
           "steps_to_learn"]

#: Training success rate at which a seed counts as having found suitable paths.
LEARNED = 0.5


class Values(NamedTuple):
    """Values per seed of one quantity of one experiment, and how to say them."""

    v: np.ndarray
    note: str = ""  # e.g. "2 censored at the budget"
    censored: np.ndarray | None = None  # (n,) bool: the value is a lower bound (right-censored)


class Margin(NamedTuple):
    """An equivalence margin: ``+-value`` in ``unit`` (``"absolute"``), ``+-value`` times the
    reference experiment's mean (``"relative"``), or ``|log(a / b)| <= log(1 + value)``
    (``"log"``)."""

    value: float
    unit: str
    kind: str = "absolute"

    def width(self, ref_mean: float = math.nan) -> float:
        """The margin on the scale of the test: absolute, ``value |ref_mean|`` or
        ``log(1 + value)``."""
        if self.kind == "relative":
            return self.value * abs(ref_mean)
        if self.kind == "log":
            return math.log1p(self.value)
        return self.value

    def text(self) -> str:
        """E.g. ``"±0.05 m"``, ``"±10% of the reference mean (s)"``."""
        if self.kind == "relative":
            return f"±{self.value:.0%} of the reference mean ({self.unit})"
        if self.kind == "log":
            return f"±{self.value:.0%} of {self.unit} (|log ratio| <= log {1 + self.value:g})"
        return f"±{self.value:g} {self.unit}"


#: Equivalence margins per quantity (the reference is the compared-against experiment, e.g. the
#: base algorithm of an EA-vs-base claim; for the change of S, the first quarter's mean S).
MARGINS: dict[str, Margin] = {
    "success": Margin(0.05, "(success rate, absolute)"),
    "path_length_success": Margin(0.05, "m"),
    "f1_success": Margin(0.10, "s, motion time", "relative"),
    "steps_success": Margin(0.10, "steps per episode", "relative"),
    "joint_speed_success": Margin(0.10, "rad/s", "relative"),
    "stability_success": Margin(0.10, "S, dimensionless", "relative"),
    "f2_success": Margin(0.10, "rad, joint mileage", "relative"),
    "min_clearance_success": Margin(0.01, "m"),
    "q_jitter_success": Margin(0.10, "rad", "relative"),
    "steps_to_learn": Margin(0.10, "env steps", "log"),
    "s_change": Margin(0.10, "S, of the first quarter's mean S", "relative"),
}


#: Training success: of the episodes that started near A where logged (the exploring starts
#: next to B left out), else of all episodes.
TRAINING_SUCCESS = ("success_from_a", "success")


def steps_to_learn(er: ExperimentRuns) -> Values:
    """Env steps per seed until the trailing-mean training success reaches :data:`LEARNED`;
    a seed that never does gets its budget, flagged in ``censored``."""
    _, cs = er.first_curves(*TRAINING_SUCCESS)
    if cs is None:
        return Values(np.zeros(0), censored=np.zeros(0, dtype=bool))
    window = stats.default_window(cs.x.size)
    out, censored = [], []
    for row in cs.y:
        t = stats.steps_to_level(cs.x, stats.smooth(row, window), LEARNED)
        censored.append(math.isnan(t))
        out.append(float(cs.x[-1]) if math.isnan(t) else t)
    k = sum(censored)
    return Values(np.array(out), f"{k} censored at the budget" if k else "",
                  np.array(censored, dtype=bool))


def s_quarters(er: ExperimentRuns) -> tuple[np.ndarray, np.ndarray]:
    """Per stability curve over training: the means of its first and last quarters."""
    cs = er.curves("eval/stability")
    first, last = [], []
    for row in [] if cs is None else cs.y:
        y = row[np.isfinite(row)]
        if y.size < 2:
            continue
        k = max(1, y.size // 4)
        first.append(float(np.mean(y[:k])))
        last.append(float(np.mean(y[-k:])))
    return np.array(first), np.array(last)


def s_change(er: ExperimentRuns) -> Values:
    """Per stability curve over training: mean of its last quarter minus mean of its first
    quarter."""
    first, last = s_quarters(er)
    return Values(last - first)


def smoothed_success(er: ExperimentRuns) -> np.ndarray | None:
    """The trailing-mean training success curves ``(n, T)``, None if never logged."""
    _, cs = er.first_curves(*TRAINING_SUCCESS)
    if cs is None:
        return None
    window = stats.default_window(cs.x.size)
    return np.vstack([stats.smooth(r, window) for r in cs.y])


def band_widths(curves: np.ndarray, counts: np.ndarray) -> np.ndarray:
    """Band width of ``curves`` ``(n, T)`` with seed ``i`` drawn ``counts[..., i]`` times:
    the mean over the points with >= 2 values of the across-seed std (ddof 1) ``(...,)``."""
    ok = np.isfinite(curves)
    x = np.where(ok, curves, 0.0)
    cnt = counts @ ok.astype(np.float64)
    s1, s2 = counts @ x, counts @ (x * x)
    with np.errstate(invalid="ignore", divide="ignore"):
        var = np.maximum(s2 - s1 * s1 / cnt, 0.0) / (cnt - 1)
        std = np.where(cnt >= 2, np.sqrt(var), np.nan)
        use = np.isfinite(std)
        return np.where(use.any(-1), np.where(use, std, 0).sum(-1) / use.sum(-1), np.nan)


def band_width(er: ExperimentRuns) -> tuple[float, int]:
    """Mean over training of the across-seed std of the training success (and the seeds)."""
    sm = smoothed_success(er)
    if sm is None or sm.shape[0] < 2:
        return math.nan, 0 if sm is None else sm.shape[0]
    return float(band_widths(sm, np.ones(sm.shape[0]))), sm.shape[0]


class EvalMetric(NamedTuple):
    """Source: a held-out evaluation metric per seed."""

    metric: str

    def __call__(self, er: ExperimentRuns) -> Values:
        return Values(evals.values(er, self.metric))
