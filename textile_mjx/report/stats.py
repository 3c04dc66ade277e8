"""Statistics of the report: means with Student-t 95% intervals across seeds, Welch differences
and their tests (two-sided, one-sided, TOST), the log-rank test and Kaplan-Meier medians of
right-censored times, Holm's correction, bands over curves, smoothing and the env steps a curve
needs to converge.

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

The tests work on arrays with the seeds on the last axis and any leading axes (bootstrap
resamples); see :func:`welch`, :func:`logrank` and :func:`holm`.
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
    "Welch",
    "band",
    "default_window",
    "finite",
    "holm",
    "km_median",
    "logrank",
    "mean_ci",
    "one_sample",
    "smooth",
    "steps_to_level",
    "t_p",
    "t_quantile",
    "tost_p",
    "welch",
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


# ----------------------------------------------------------------------------- tests
class Welch(NamedTuple):
    """A difference ``d`` with its standard error ``se`` and degrees of freedom ``df``.

    From :func:`welch`: ``d = mean(a) - mean(b)``, ``se^2 = s_a^2/n_a + s_b^2/n_b``, ``df`` by
    Welch-Satterthwaite; from :func:`one_sample`: ``d = mean(x) - ref``, ``se = s/sqrt(n)``,
    ``df = n - 1``. Arrays of the leading (resample) shape.
    """

    d: np.ndarray
    se: np.ndarray
    df: np.ndarray


def welch(a, b) -> Welch:
    """Welch's difference of ``a`` ``(..., n_a)`` and ``b`` ``(..., n_b)`` (n >= 2 each).

    Example:
        >>> w = welch([2.0, 3.0, 4.0], [1.0, 2.0, 3.0])
        >>> float(w.d), round(float(w.se), 4), float(w.df)   # se = sqrt(1/3 + 1/3)
        (1.0, 0.8165, 4.0)
    """
    a, b = np.asarray(a, dtype=np.float64), np.asarray(b, dtype=np.float64)
    na, nb = a.shape[-1], b.shape[-1]
    va, vb = np.var(a, axis=-1, ddof=1) / na, np.var(b, axis=-1, ddof=1) / nb
    se2 = va + vb
    with np.errstate(invalid="ignore", divide="ignore"):
        df = se2 ** 2 / (va ** 2 / (na - 1) + vb ** 2 / (nb - 1))
    d = np.mean(a, axis=-1) - np.mean(b, axis=-1)
    return Welch(d, np.sqrt(se2), np.where(se2 > 0, df, 1.0))


def one_sample(x, ref: float = 0.0) -> Welch:
    """``mean(x) - ref`` over the last axis of ``x`` ``(..., n)`` (n >= 2), its se and df."""
    x = np.asarray(x, dtype=np.float64)
    n = x.shape[-1]
    se = np.std(x, axis=-1, ddof=1) / math.sqrt(n)
    return Welch(np.mean(x, axis=-1) - ref, se, np.full(se.shape, n - 1.0))


def t_p(w: Welch, delta: float = 0.0, alternative: str = "two-sided") -> np.ndarray:
    """p of Student's t test of ``H0: d = delta`` (``"two-sided"``), ``d <= delta``
    (``"greater"``) or ``d >= delta`` (``"less"``), ``t = (d - delta) / se``.

    With ``se = 0`` the test is exact: p is 0 when ``d`` lies strictly on the alternative's side
    of ``delta``, else 1.

    Example:
        >>> float(t_p(welch([1.0, 2.0, 3.0], [1.0, 2.0, 3.0])))
        1.0
        >>> float(t_p(welch([1.0, 1.0], [0.0, 0.0]), alternative="less"))
        1.0
    """
    d, se = np.asarray(w.d, dtype=np.float64), np.asarray(w.se, dtype=np.float64)
    with np.errstate(invalid="ignore", divide="ignore"):
        t = (d - delta) / se
    t = np.where(np.isnan(t) & (se == 0), 0.0, t)  # d = delta exactly: no evidence
    if alternative == "greater":
        p = _sp.t.sf(t, w.df)
    elif alternative == "less":
        p = _sp.t.cdf(t, w.df)
    elif alternative == "two-sided":
        p = np.minimum(1.0, 2.0 * _sp.t.sf(np.abs(t), w.df))
    else:
        raise ValueError(f"alternative must be two-sided, greater or less, got {alternative!r}")
    if alternative != "two-sided":
        p = np.where((se == 0) & (t == 0), 1.0, p)
    return np.asarray(p, dtype=np.float64)


def tost_p(w: Welch, margin: float) -> np.ndarray:
    """p of the two one-sided tests (TOST) of ``H0: |d| >= margin``: the larger of the p of
    ``d > -margin`` and of ``d < margin``; below alpha iff the ``1 - 2 alpha`` interval of ``d``
    lies inside ``+-margin``.

    Example:
        >>> w = welch([1.0, 1.1, 0.9], [1.0, 0.9, 1.1])   # d = 0, se = 0.0816, df = 4
        >>> round(float(tost_p(w, 0.5)), 4), round(float(tost_p(w, 0.05)), 2)   # t = 6.12, 0.61
        (0.0018, 0.29)
    """
    return np.maximum(t_p(w, -margin, "greater"), t_p(w, margin, "less"))


def logrank(t_a, e_a, t_b, e_b,
            alternative: str = "two-sided") -> tuple[np.ndarray, np.ndarray]:
    """The log-rank test of two right-censored samples: ``(z, p)``.

    ``t_a`` ``(..., n_a)`` are times, ``e_a`` whether each was observed (False: right-censored
    at ``t_a``); likewise ``b``. At each distinct time ``u`` with ``n`` at risk (``n_a`` of a),
    ``d`` events: ``E_a = sum d n_a / n``, ``V = sum d (n_a/n)(1 - n_a/n)(n - d)/(n - 1)`` and
    ``z = (E_a - O_a) / sqrt(V)``, positive when a's events come later than b's (a is slower);
    ``z^2`` is the chi^2 statistic (1 dof). ``p`` of ``alternative``: ``"two-sided"``
    ``2 (1 - Phi(|z|))``, ``"greater"`` (a later) ``1 - Phi(z)``, ``"less"`` (a earlier)
    ``Phi(z)``. No information (``V = 0``): ``z = 0``, ``p = 1``.

    Example:
        >>> z, p = logrank([3000.0] * 3, [False] * 3, [400.0, 500.0, 600.0], [True] * 3)
        >>> round(float(z), 4), round(float(p), 4)   # E_a = 1.85, V = 0.6775, O_a = 0
        (2.2476, 0.0246)
        >>> _, p = logrank([3000.0] * 3, [False] * 3, [400.0, 500.0, 600.0], [True] * 3, "greater")
        >>> round(float(p), 4)   # a (all censored at 3000) is the slower
        0.0123
    """
    t_a, t_b = np.asarray(t_a, dtype=np.float64), np.asarray(t_b, dtype=np.float64)
    e_a, e_b = np.asarray(e_a, dtype=bool), np.asarray(e_b, dtype=bool)
    lead = np.broadcast_shapes(t_a.shape[:-1], t_b.shape[:-1])
    t = np.concatenate([np.broadcast_to(t_a, lead + t_a.shape[-1:]),
                        np.broadcast_to(t_b, lead + t_b.shape[-1:])], axis=-1)
    e = np.concatenate([np.broadcast_to(e_a, lead + e_a.shape[-1:]),
                        np.broadcast_to(e_b, lead + e_b.shape[-1:])], axis=-1)
    in_a = np.arange(t.shape[-1]) < t_a.shape[-1]
    u = np.unique(t[e]) if e.any() else np.zeros(0)
    risk = t[..., :, None] >= u  # (..., n, U)
    event = (t[..., :, None] == u) & e[..., :, None]
    n = risk.sum(-2).astype(np.float64)
    n1 = (risk & in_a[:, None]).sum(-2)
    d = event.sum(-2)
    o1 = (event & in_a[:, None]).sum(-2).sum(-1)
    with np.errstate(invalid="ignore", divide="ignore"):
        frac = np.where(n > 0, n1 / n, 0.0)
        e1 = (d * frac).sum(-1)
        v = np.where(n > 1, d * frac * (1 - frac) * (n - d) / (n - 1), 0.0).sum(-1)
        z = np.where(v > 0, (e1 - o1) / np.sqrt(v), 0.0)
    if alternative == "two-sided":
        p = 2.0 * _sp.norm.sf(np.abs(z))
    elif alternative == "greater":
        p = _sp.norm.sf(z)
    elif alternative == "less":
        p = _sp.norm.cdf(z)
    else:
        raise ValueError(f"alternative must be two-sided, greater or less, got {alternative!r}")
    return z, np.where(v > 0, p, 1.0)


def km_median(t, e) -> float:
    """Kaplan-Meier median of right-censored times: the first time at which
    ``S(u) = prod_{u_j <= u} (1 - d_j / n_j)`` falls to 0.5 or below (NaN if it never does).

    Example:
        >>> km_median([1, 2, 2, 3, 4], [True, True, False, True, False])   # S: .8, .6, .3
        3.0
    """
    t, e = np.asarray(t, dtype=np.float64).ravel(), np.asarray(e, dtype=bool).ravel()
    s = 1.0
    for u in np.unique(t[e]):
        s *= 1.0 - np.sum((t == u) & e) / np.sum(t >= u)
        if s <= 0.5:
            return float(u)
    return math.nan


def holm(p) -> np.ndarray:
    """Holm-Bonferroni adjusted p of the family ``p`` ``(m,)``: with ``p_(1) <= ... <= p_(m)``,
    ``p~_(k) = max_{j <= k} min(1, (m - j + 1) p_(j))``; reject where ``p~ < alpha``.

    Example:
        >>> holm([0.01, 0.04, 0.03, 0.005]).round(4).tolist()
        [0.03, 0.06, 0.06, 0.02]
    """
    p = np.asarray(p, dtype=np.float64).ravel()
    m = p.size
    order = np.argsort(p, kind="stable")
    out = np.empty(m)
    out[order] = np.maximum.accumulate(np.minimum(1.0, (m - np.arange(m)) * p[order]))
    return out
