"""The four verdicts of a claim row, Holm's correction over the rows and the verdicts' stability.

A rule of :mod:`textile_mjx.report.rules` turns a claim's per-seed values into a :class:`Trial`:
the values of each experiment (its *sides*) and a function that maps them, with any leading
resample axis, to its tests in order, each a :class:`Test` (the verdict it grants and its p).
:func:`decide` then decides a family of rows (one call of
:func:`textile_mjx.report.claims.evaluate_claims`):

1. a row's candidate is the first of its tests with ``p < alpha``; its p is that test's (the
   smallest of its tests' p when none is, the candidate then ``inconclusive``);
2. Holm's correction (:func:`textile_mjx.report.stats.holm`) over the rows' p: a candidate
   whose adjusted ``p~ >= alpha`` becomes ``inconclusive``;
3. stability: the share of ``resamples`` bootstrap resamples of the seeds (each side's seeds
   drawn with replacement, independently per side; seeded by the row's key) on which steps 1-2,
   with the row's Holm factor ``c = p~ / p`` held fixed, give the same verdict; a verdict
   other than ``inconclusive`` whose stability is below :data:`STABLE` becomes
   ``inconclusive``.

Example:
    >>> import numpy as np
    >>> from textile_mjx.report import stats
    >>> def tests(sides):
    ...     (a,), (b,) = sides
    ...     p = stats.t_p(stats.welch(a, b))
    ...     return [Test(REPRODUCED, p, "Welch t")]
    >>> a, b = np.array([2.0, 2.1, 1.9, 2.05]), np.array([1.0, 1.1, 0.9, 0.95])
    >>> (d,) = decide({"row": Trial(((a,), (b,)), tests)}, resamples=200)
    >>> d.verdict, d.p < 1e-4, d.stability
    ('reproduced', True, 1.0)
"""

from __future__ import annotations

import math
import zlib
from collections.abc import Callable
from typing import NamedTuple

import numpy as np

from textile_mjx.report import stats

__all__ = [
    "ALPHA",
    "CONTRADICTED",
    "EQUIVALENT",
    "INCONCLUSIVE",
    "NOT_ENOUGH",
    "NOT_MEASURED",
    "REPRODUCED",
    "RESAMPLES",
    "STABLE",
    "VERDICTS",
    "Decision",
    "Test",
    "Trial",
    "decide",
]

REPRODUCED = "reproduced"
CONTRADICTED = "contradicted"
EQUIVALENT = "equivalent"
INCONCLUSIVE = "inconclusive"
#: The four verdicts, in the tally's order.
VERDICTS = (REPRODUCED, CONTRADICTED, EQUIVALENT, INCONCLUSIVE)
#: Statuses of a row without the data to decide it (not verdicts).
NOT_ENOUGH = "not enough runs"
NOT_MEASURED = "not measured"

#: Family-wise error rate of the rows of one call (Holm), and each test's level before it.
ALPHA = 0.05
#: Least share of bootstrap resamples that must repeat a verdict.
STABLE = 0.8
#: Bootstrap resamples per row.
RESAMPLES = 1000

Sides = tuple[tuple[np.ndarray, ...], ...]


class Test(NamedTuple):
    """One test of a rule: the verdict it grants when significant, and its p ``(B,)``."""

    verdict: str
    p: np.ndarray
    name: str  # e.g. "Welch t, two-sided"
    why: str = ""  # what the verdict means here, e.g. "significant the other way"


class Trial(NamedTuple):
    """A row to decide: per experiment the arrays of its seeds (axis 0), and its tests.

    ``tests`` maps the sides with a leading resample axis (each array ``(B, n, ...)``) to the
    rule's :class:`Test` list, in order of precedence.
    """

    sides: Sides
    tests: Callable[[Sides], list[Test]]


class Decision(NamedTuple):
    """A decided row: verdict, Holm-adjusted p of its test, stability, and that test."""

    verdict: str
    p: float
    stability: float
    test: str  # the test whose p it carries
    why: str  # e.g. "not significant", "unstable: 0.63"


def _candidates(tests: list[Test], alpha: float) -> tuple[np.ndarray, np.ndarray]:
    """Index of each sample's first test with ``p < alpha`` (-1: none) and its p ``(B,)``."""
    shape = np.broadcast_shapes(*(np.shape(t.p) for t in tests))
    p = np.stack([np.broadcast_to(np.asarray(t.p, dtype=np.float64), shape) for t in tests])
    p = np.where(np.isnan(p), 1.0, p)
    sig = p < alpha
    first = np.argmax(sig, axis=0)
    hit = sig.any(axis=0)
    cols = np.arange(p.shape[1])
    return np.where(hit, first, -1), np.where(hit, p[first, cols], p.min(axis=0))


def _resampled(sides: Sides, rng: np.random.Generator, b: int) -> Sides:
    out = []
    for side in sides:
        idx = rng.integers(0, side[0].shape[0], size=(b, side[0].shape[0]))
        out.append(tuple(arr[idx] for arr in side))
    return tuple(out)


def _first_p(test: Test) -> float:
    """The p of ``test`` on the full sample (NaN, no evidence: 1)."""
    p = float(np.ravel(test.p)[0])
    return 1.0 if math.isnan(p) else p


def _code(tests: list[Test], index: np.ndarray) -> np.ndarray:
    """Verdict codes (indices into :data:`VERDICTS`) of test indices (-1: inconclusive)."""
    codes = np.array([VERDICTS.index(t.verdict) for t in tests] + [VERDICTS.index(INCONCLUSIVE)])
    return codes[index]


def decide(trials: dict[str, Trial], alpha: float = ALPHA, resamples: int = RESAMPLES,
           seed: int = 0) -> list[Decision]:
    """Decide the family ``trials`` (keyed by row id) as the module docstring says.

    ``resamples = 0`` skips the bootstrap (stability NaN, no verdict made inconclusive by it).
    """
    if not 0.0 < alpha < 1.0:
        raise ValueError(f"alpha must lie in (0, 1), got {alpha}")
    if resamples < 0:
        raise ValueError(f"resamples must be >= 0, got {resamples}")
    keys = list(trials)
    full = {k: trials[k].tests(tuple(tuple(a[None] for a in side) for side in trials[k].sides))
            for k in keys}
    cand = {k: _candidates(full[k], alpha) for k in keys}
    raw = np.array([float(cand[k][1][0]) for k in keys])
    adj = stats.holm(raw)
    out = []
    for i, k in enumerate(keys):
        tests, (index, _) = full[k], cand[k]
        j = int(index[0])
        factor = adj[i] / raw[i] if raw[i] > 0 else float(len(keys))
        kept = j >= 0 and adj[i] < alpha
        verdict = tests[j].verdict if kept else INCONCLUSIVE
        shown = tests[j] if j >= 0 else min(tests, key=_first_p)
        if kept:
            why = shown.why
        elif j >= 0:
            why = f"not significant after Holm's correction ({shown.name} p {raw[i]:.2g} raw)"
        else:
            why = "not significant"
        stability = math.nan
        if resamples:
            rng = np.random.default_rng([seed, zlib.crc32(k.encode())])
            boot = trials[k].tests(_resampled(trials[k].sides, rng, resamples))
            b_index, b_p = _candidates(boot, alpha)
            b_index = np.where((b_index >= 0) & (factor * b_p < alpha), b_index, -1)
            stability = float(np.mean(_code(boot, b_index) == VERDICTS.index(verdict)))
            if verdict != INCONCLUSIVE and stability < STABLE:
                verdict, why = INCONCLUSIVE, f"unstable: {stability:.2f}"
        out.append(Decision(verdict, float(adj[i]), stability, shown.name, why))
    return out
