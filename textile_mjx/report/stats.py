"""Statistics of the report: means with Student-t 95% intervals across seeds, Welch differences,
bands over curves, smoothing and the env steps a curve needs to converge.

Seeds are the unit of replication: a value per seed (its mean over held-out episodes, or one
number read off its training curve), and the interval is ``mean +- t_{0.975, n-1} s / sqrt(n)``
with ``s`` the sample standard deviation (``ddof=1``). NaNs (a seed without the value) are left
out and ``n`` counts the rest; with fewer than two values there is no interval (NaN half width).

Example:
    >>> from textile_mjx.report import stats
    >>> m = stats.mean_ci([1.0, 2.0, 3.0])
    >>> m.mean, round(m.half, 4), m.n      # t_{0.975,2} = 4.3027, s = 1, sqrt(3)
    (2.0, 2.4841, 3)
    >>> d = stats.welch_diff([2.0, 3.0, 4.0], [1.0, 2.0, 3.0])
    >>> d.diff, d.lo < 0 < d.hi
    (1.0, True)
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np
from scipy import stats as _sp

__all__ = [
    "CONFIDENCE",
    "Diff",
    "MeanCI",
    "band",
    "default_window",
    "finite",
    "mean_ci",
    "smooth",
    "steps_to_level",
    "t_quantile",
    "welch_diff",
]

#: Two-sided confidence level of every interval in the report.
CONFIDENCE = 0.95


class MeanCI(NamedTuple):
    """A mean over seeds with its 95% half width (NaN when ``n < 2``)."""

    mean: float
    half: float
    n: int

    @property
    def lo(self) -> float:
        return self.mean - self.half

    @property
    def hi(self) -> float:
        return self.mean + self.half

    def fmt(self, digits: int = 3) -> str:
        """``"0.512 ± 0.031 (n=5)"``; ``"-"`` with no value, no interval with one."""
        if self.n == 0:
            return "-"
        if not math.isfinite(self.half):
            return f"{self.mean:.{digits}g} (n={self.n})"
        return f"{self.mean:.{digits}g} ± {self.half:.{digits - 1}g} (n={self.n})"


class Diff(NamedTuple):
    """Difference of two means ``a - b`` with its Welch 95% interval ``[lo, hi]``."""

    diff: float
    lo: float
    hi: float
    n_a: int
    n_b: int


def finite(values) -> np.ndarray:
    """The finite entries of ``values`` as a float64 vector."""
    v = np.asarray(values, dtype=np.float64).ravel()
    return v[np.isfinite(v)]


def t_quantile(df: float, confidence: float = CONFIDENCE) -> float:
    """Two-sided Student-t quantile ``t_{(1+confidence)/2, df}``."""
    return float(_sp.t.ppf(0.5 + confidence / 2.0, df))


def mean_ci(values, confidence: float = CONFIDENCE) -> MeanCI:
    """Mean of the finite ``values`` and its Student-t half width (see the module docstring)."""
    v = finite(values)
    n = int(v.size)
    if n == 0:
        return MeanCI(math.nan, math.nan, 0)
    mean = float(np.mean(v))
    if n < 2:
        return MeanCI(mean, math.nan, 1)
    half = t_quantile(n - 1, confidence) * float(np.std(v, ddof=1)) / math.sqrt(n)
    return MeanCI(mean, half, n)


def welch_diff(a, b, confidence: float = CONFIDENCE) -> Diff:
    """``mean(a) - mean(b)`` and its Welch-Satterthwaite interval (NaN bounds if a side < 2).

    With zero variance on both sides the interval collapses onto the difference.
    """
    a, b = finite(a), finite(b)
    na, nb = int(a.size), int(b.size)
    if na == 0 or nb == 0:
        return Diff(math.nan, math.nan, math.nan, na, nb)
    diff = float(np.mean(a) - np.mean(b))
    if na < 2 or nb < 2:
        return Diff(diff, math.nan, math.nan, na, nb)
    va, vb = float(np.var(a, ddof=1)) / na, float(np.var(b, ddof=1)) / nb
    se2 = va + vb
    if se2 == 0.0:
        return Diff(diff, diff, diff, na, nb)
    df = se2 ** 2 / (va ** 2 / (na - 1) + vb ** 2 / (nb - 1))
    half = t_quantile(df, confidence) * math.sqrt(se2)
    return Diff(diff, diff - half, diff + half, na, nb)


def band(curves: np.ndarray, confidence: float = CONFIDENCE) -> tuple[np.ndarray, np.ndarray,
                                                                      np.ndarray]:
    """Pointwise ``(mean, half width, n)`` over the rows of ``curves`` ``(n_curves, T)``.

    NaN entries are left out per point; the half width is NaN where fewer than two remain.
    """
    c = np.asarray(curves, dtype=np.float64)
    if c.ndim != 2:
        raise ValueError(f"curves must be (n_curves, T), got shape {c.shape}")
    ok = np.isfinite(c)
    n = ok.sum(axis=0)
    safe = np.where(ok, c, 0.0)
    with np.errstate(invalid="ignore", divide="ignore"):
        mean = safe.sum(axis=0) / n
        var = (np.where(ok, (c - mean) ** 2, 0.0)).sum(axis=0) / (n - 1)
        tq = np.array([t_quantile(k - 1, confidence) if k >= 2 else np.nan for k in n])
        half = tq * np.sqrt(var) / np.sqrt(n)
    mean = np.where(n > 0, mean, np.nan)
    return mean, np.where(n >= 2, half, np.nan), n


def smooth(y, window: int) -> np.ndarray:
    """Trailing mean over the last ``window`` finite points (NaNs skipped, NaN where none)."""
    y = np.asarray(y, dtype=np.float64)
    if window < 1:
        raise ValueError(f"window must be >= 1, got {window}")
    ok = np.isfinite(y)
    csum = np.concatenate([[0.0], np.cumsum(np.where(ok, y, 0.0))])
    ccount = np.concatenate([[0], np.cumsum(ok)])
    idx = np.arange(y.size)
    start = np.maximum(idx + 1 - window, 0)
    total = csum[idx + 1] - csum[start]
    count = ccount[idx + 1] - ccount[start]
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(count > 0, total / np.maximum(count, 1), np.nan)


def steps_to_level(x, y, level: float) -> float:
    """The first ``x`` at which ``y`` reaches ``level`` (NaN if it never does).

    Example:
        >>> steps_to_level([0, 10, 20, 30], [0.0, 0.2, 0.6, 0.4], 0.5)
        20.0
    """
    x = np.asarray(x, dtype=np.float64)
    y = np.asarray(y, dtype=np.float64)
    hit = np.flatnonzero(np.isfinite(y) & (y >= level))
    return float(x[hit[0]]) if hit.size else math.nan


def default_window(n_points: int) -> int:
    """Trailing-mean window of the training curves: 1/25 of the points (at least 1).

    Example:
        >>> default_window(500), default_window(10)
        (20, 1)
    """
    return max(1, n_points // 25)
