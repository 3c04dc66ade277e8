"""The decision rules of the report's claims (:mod:`textile_mjx.report.claims`): each turns
per-seed values (:mod:`textile_mjx.report.quantities`) into a
:class:`~textile_mjx.report.verdicts.Trial` whose tests grant reproduced / contradicted /
equivalent; :mod:`textile_mjx.report.verdicts` decides the rows. :data:`RULES` states them.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import NamedTuple

import numpy as np
from scipy import stats as _sp

from textile_mjx.report import stats
from textile_mjx.report.quantities import (
    LEARNED,
    MARGINS,
    EvalMetric,
    Margin,
    Values,
    band_width,
    band_widths,
    s_change,
    s_quarters,
    smoothed_success,
    steps_to_learn,
)
from textile_mjx.report.runs import ExperimentRuns
from textile_mjx.report.tables import display
from textile_mjx.report.verdicts import (
    ALPHA,
    CONTRADICTED,
    EQUIVALENT,
    NOT_ENOUGH,
    NOT_MEASURED,
    REPRODUCED,
    RESAMPLES,
    STABLE,
    Test,
    Trial,
)

__all__ = ["RULES", "Claim", "Evidence", "at_least", "compare", "compare_steps", "decreases",
           "not_lower", "similar", "wider_band"]

Groups = dict[str, ExperimentRuns]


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


class Evidence(NamedTuple):
    """What a claim's check found: the numbers, and the trial to decide (None where the data
    are missing, ``missing`` then saying which status)."""

    numbers: str
    trial: Trial | None = None
    missing: str = ""  # NOT_ENOUGH or NOT_MEASURED when trial is None


class Claim(NamedTuple):
    """A claim of Section 6.3 and how it is tested."""

    id: str
    figure: str
    claim: str
    test: str
    check: Callable[[Groups], Evidence]


def _gather(groups: Groups, names: tuple[str, ...], source: Source,
            need: int = 2) -> tuple[dict[str, Values] | None, Evidence | None]:
    """Values of each experiment, or the evidence of why there are not enough."""
    missing = [n for n in names if n not in groups or not groups[n].used]
    if missing:
        return None, Evidence("no finished runs of " + ", ".join(missing), missing=NOT_ENOUGH)
    vals = {n: source(groups[n]) for n in names}
    if isinstance(source, EvalMetric):
        metric = source.metric
        unevaluated = [n for n in names if not groups[n].evaluated]
        if unevaluated:
            return None, Evidence("not evaluated: " + ", ".join(unevaluated), missing=NOT_ENOUGH)
        recorded = {n for n in names for run in groups[n].evaluated
                    for seed in run.eval["seeds"] if metric in seed["metrics"]}
        if metric != "q_jitter_success" and not recorded:
            return None, Evidence(f"eval.json records no {metric!r}", missing=NOT_MEASURED)
    short = [n for n in names if np.isfinite(vals[n].v).sum() < need]
    if short:
        text = "; ".join(_side(n, vals[n]) for n in names)
        if isinstance(source, EvalMetric) and source.metric.endswith("_success"):
            text += " (a seed without a successful episode has no value)"
        return None, Evidence(f"{text}; need >= {need} seeds each", missing=NOT_ENOUGH)
    return vals, None


def _margin_of(source: Source) -> Margin | None:
    return MARGINS.get(source.metric) if isinstance(source, EvalMetric) else None


def _welch_check(a: str, b: str, source: Source, tests: Callable, margin: Margin | None,
                 ) -> Callable[[Groups], Evidence]:
    """A two-sample check of ``a`` against ``b``: ``tests(w, m) -> [Test]`` on the Welch
    difference ``w`` of ``a - b`` and the margin's width ``m`` (relative to ``b``'s mean)."""

    def check(groups: Groups) -> Evidence:
        vals, why = _gather(groups, (a, b), source)
        if vals is None:
            return why
        va, vb = stats.finite(vals[a].v), stats.finite(vals[b].v)
        m = math.nan if margin is None else margin.width(float(np.mean(vb)))
        text = f"{_side(a, vals[a])} vs {_side(b, vals[b])}; {_diff(stats.welch_diff(va, vb))}"
        if margin is not None:
            text += f"; margin ±{_g(m)} ({margin.text()})"

        def run(sides):
            (xa,), (xb,) = sides
            return tests(stats.welch(xa, xb), m)

        return Evidence(text, Trial(((va,), (vb,)), run))

    return check


_WELCH = "Welch t, one-sided"


def _sides_of(sign: int) -> tuple[str, str]:
    """The one-sided alternatives ``(claimed, opposite)`` of a claimed sign (+1: greater)."""
    if sign not in (1, -1):
        raise ValueError(f"sign must be +1 or -1, got {sign}")
    return ("greater", "less") if sign > 0 else ("less", "greater")


def compare(a: str, b: str, source: Source, sign: int,
            margin: Margin | None = None) -> Callable[[Groups], Evidence]:
    """a > b (``sign`` +1) or a < b (-1): the one-sided Welch t test of ``a - b`` in the
    claimed direction (reproduced) or the opposite one (contradicted), else TOST within
    ``margin`` (default :data:`MARGINS` of the metric; equivalent).

    Tests, in order: ``p_R = P(T >= t)`` for ``sign`` +1 (``P(T <= t)`` for -1), ``p_C`` the
    opposite tail, ``p_E`` = :func:`~textile_mjx.report.stats.tost_p`; ``t = d / se`` of
    :func:`~textile_mjx.report.stats.welch`.
    """
    margin = margin or _margin_of(source)
    claimed, opposite = _sides_of(sign)

    def tests(w: stats.Welch, m: float) -> list[Test]:
        out = [Test(REPRODUCED, stats.t_p(w, 0.0, claimed), _WELCH),
               Test(CONTRADICTED, stats.t_p(w, 0.0, opposite), _WELCH,
                    "significant the other way")]
        if margin is not None:
            out.append(Test(EQUIVALENT, stats.tost_p(w, m), "TOST",
                            f"the difference lies within ±{_g(m)}"))
        return out

    return _welch_check(a, b, source, tests, margin)


def similar(a: str, b: str, source: Source, margin: Margin) -> Callable[[Groups], Evidence]:
    """a and b similar within ``+-margin``: reproduced by TOST; contradicted when the 95%
    interval of ``a - b`` lies beyond the margin (``p = 2 min`` of the one-sided p of
    ``d > m`` and ``d < -m``)."""

    def tests(w: stats.Welch, m: float) -> list[Test]:
        beyond = 2.0 * np.minimum(stats.t_p(w, m, "greater"), stats.t_p(w, -m, "less"))
        return [Test(REPRODUCED, stats.tost_p(w, m), "TOST", f"within ±{_g(m)}"),
                Test(CONTRADICTED, np.minimum(1.0, beyond), "Welch t beyond the margin",
                     f"the difference lies beyond ±{_g(m)}")]

    return _welch_check(a, b, source, tests, margin)


def not_lower(a: str, b: str, source: Source,
              margin: Margin | None = None) -> Callable[[Groups], Evidence]:
    """a not lower than b (non-inferiority): reproduced when the one-sided Welch test shows
    ``a - b > -m``; contradicted when it shows ``a - b < -m``."""
    margin = margin or _margin_of(source)

    def tests(w: stats.Welch, m: float) -> list[Test]:
        return [Test(REPRODUCED, stats.t_p(w, -m, "greater"), "Welch t, one-sided, non-inferior"),
                Test(CONTRADICTED, stats.t_p(w, -m, "less"), "Welch t, one-sided",
                     f"{display(a)} significantly lower by more than the margin")]

    return _welch_check(a, b, source, tests, margin)


def at_least(names: tuple[str, ...], source: Source, threshold: float) -> Callable:
    """Every experiment's mean above ``threshold``: reproduced when every one-sided
    one-sample t test puts its mean above it (``p = max`` over the experiments, an
    intersection-union test); contradicted when one puts a mean below it (``p = k min``,
    Bonferroni over the ``k`` experiments)."""

    def check(groups: Groups) -> Evidence:
        vals, why = _gather(groups, names, source)
        if vals is None:
            return why
        text = "; ".join(f"{_side(n, vals[n])}, one-sided 95% lower bound "
                         f"{_g(stats.mean_ci(vals[n].v, 0.90).lo)}" for n in names)

        def run(sides):
            ws = [stats.one_sample(x, threshold) for (x,) in sides]
            above = np.max([stats.t_p(w, 0.0, "greater") for w in ws], axis=0)
            below = np.min([stats.t_p(w, 0.0, "less") for w in ws], axis=0)
            return [Test(REPRODUCED, above, "one-sample t, one-sided, each"),
                    Test(CONTRADICTED, np.minimum(1.0, len(ws) * below),
                         "one-sample t, one-sided, Bonferroni",
                         f"a mean lies significantly below {threshold:g}")]

        return Evidence(text + f"; threshold {threshold:g}",
                        Trial(tuple((stats.finite(vals[n].v),) for n in names), run))

    return check


def decreases(name: str) -> Callable[[Groups], Evidence]:
    """S falls during training: the one-sided one-sample t test of the per-seed change of S
    below 0 (reproduced) or above 0 (contradicted), else TOST within ``MARGINS["s_change"]``
    (equivalent)."""
    margin = MARGINS["s_change"]

    def check(groups: Groups) -> Evidence:
        vals, why = _gather(groups, (name,), s_change)
        if vals is None:
            return Evidence(why.numbers.replace("no values", "no stability curve over training"),
                            missing=why.missing)
        first, _ = s_quarters(groups[name])
        m = margin.width(float(np.mean(first)))
        ci = stats.mean_ci(vals[name].v)
        text = (f"change of S, last minus first quarter of training: "
                f"{_side(name, vals[name])}, interval [{_g(ci.lo)}, {_g(ci.hi)}]; "
                f"margin ±{_g(m)} ({margin.text()})")

        def run(sides):
            ((x,),) = sides
            w = stats.one_sample(x)
            return [Test(REPRODUCED, stats.t_p(w, 0.0, "less"), "one-sample t, one-sided"),
                    Test(CONTRADICTED, stats.t_p(w, 0.0, "greater"), "one-sample t, one-sided",
                         "S rose"),
                    Test(EQUIVALENT, stats.tost_p(w, m), "TOST", "S stayed within the margin")]

        return Evidence(text, Trial(((stats.finite(vals[name].v),),), run))

    return check


def compare_steps(a: str, b: str, sign: int) -> Callable[[Groups], Evidence]:
    """Env steps to :data:`LEARNED`: a later than b (``sign`` +1) or earlier (-1) by the
    one-sided log-rank test (:func:`~textile_mjx.report.stats.logrank`; a seed that never
    reaches it enters right-censored at its budget), the opposite tail contradicting, else
    equivalent within ``MARGINS["steps_to_learn"]`` by TOST on log steps when no seed is
    censored (a censored seed is a lower bound, which cannot show equivalence)."""
    margin = MARGINS["steps_to_learn"]
    m = margin.width()
    claimed, opposite = _sides_of(sign)

    def side(name: str, v: Values) -> str:
        med = stats.km_median(v.v, ~v.censored)
        med_text = _g(med) if math.isfinite(med) else f"> {_g(float(np.max(v.v)))} (not reached)"
        note = f", {v.note}" if v.note else ""
        return f"{display(name)} KM median {med_text} (n={v.v.size}{note})"

    def check(groups: Groups) -> Evidence:
        vals, why = _gather(groups, (a, b), steps_to_learn)
        if vals is None:
            return why
        va, vb = vals[a], vals[b]
        z, _ = stats.logrank(va.v, ~va.censored, vb.v, ~vb.censored)
        text = (f"{side(a, va)} vs {side(b, vb)}; log-rank z {float(z):.2f} (> 0: "
                f"{display(a)} later); margin {margin.text()}, shown only without censored seeds")

        def run(sides):
            (ta, ca), (tb, cb) = sides
            _, p_claimed = stats.logrank(ta, ~ca, tb, ~cb, claimed)
            _, p_opposite = stats.logrank(ta, ~ca, tb, ~cb, opposite)
            observed = ~ca.any(-1) & ~cb.any(-1)
            logs = stats.welch(np.log(np.maximum(ta, 1.0)), np.log(np.maximum(tb, 1.0)))
            eq = np.where(observed, stats.tost_p(logs, m), 1.0)
            return [Test(REPRODUCED, p_claimed, "log-rank, one-sided"),
                    Test(CONTRADICTED, p_opposite, "log-rank, one-sided",
                         "significant the other way"),
                    Test(EQUIVALENT, eq, "TOST on log steps",
                         f"within {margin.text()}")]

        return Evidence(text, Trial(((va.v, va.censored), (vb.v, vb.censored)), run))

    return check


def wider_band(a: str, b: str, resamples: int = RESAMPLES,
               seed: int = 0) -> Callable[[Groups], Evidence]:
    """a's band wider than b's: ``z = (w_a - w_b) / se`` with ``se`` the std of the difference
    over ``resamples`` bootstrap resamples of the seeds (seeded); one-sided normal p:
    ``1 - Phi(z)`` reproduces (wider), ``Phi(z)`` contradicts (narrower)."""

    def check(groups: Groups) -> Evidence:
        missing = [n for n in (a, b) if n not in groups or not groups[n].used]
        if missing:
            return Evidence("no finished runs of " + ", ".join(missing), missing=NOT_ENOUGH)
        (wa, na), (wb, nb) = band_width(groups[a]), band_width(groups[b])
        text = (f"mean across-seed std of the training success: {display(a)} {_g(wa)} "
                f"(n={na}) vs {display(b)} {_g(wb)} (n={nb})")
        if na < 3 or nb < 3 or not (math.isfinite(wa) and math.isfinite(wb)):
            return Evidence(text + "; need >= 3 seeds each with per-seed curves",
                            missing=NOT_ENOUGH)
        ca, cb = smoothed_success(groups[a]), smoothed_success(groups[b])

        def diffs(ia: np.ndarray, ib: np.ndarray) -> np.ndarray:
            counts = [(i[..., None] == np.arange(c.shape[0])).sum(-2).astype(np.float64)
                      for i, c in ((ia, ca), (ib, cb))]
            return band_widths(ca, counts[0]) - band_widths(cb, counts[1])

        rng = np.random.default_rng(seed)
        boot = diffs(rng.integers(0, na, (resamples, na)), rng.integers(0, nb, (resamples, nb)))
        se = float(np.nanstd(boot, ddof=1))

        def run(sides):
            (ia,), (ib,) = sides
            d = diffs(ia, ib)
            with np.errstate(invalid="ignore", divide="ignore"):
                z = np.where(se > 0, d / se, np.sign(d) * np.inf)
            none = np.isnan(z) | (z == 0)
            wider = np.where(none, 1.0, _sp.norm.sf(z))
            narrower = np.where(none, 1.0, _sp.norm.cdf(z))
            return [Test(REPRODUCED, wider, "bootstrap z, one-sided"),
                    Test(CONTRADICTED, narrower, "bootstrap z, one-sided",
                         f"{display(a)}'s band significantly narrower")]

        return Evidence(f"{text}; diff {_g(wa - wb)}, bootstrap se {_g(se)}",
                        Trial(((np.arange(na),), (np.arange(nb),)), run))

    return check


#: The decision rules, as the claims page states them.
RULES = (
    "four verdicts: *reproduced* (the paper's direction, significant), *contradicted* "
    "(significant the opposite way), *equivalent* (the difference shown inside the quantity's "
    "margin by TOST) and *inconclusive* (anything else)",
    f"every test runs at alpha {ALPHA:g}; a row's p is the p of the test that grants its "
    "verdict (the first significant one of its rule, in the order below; else the smallest); "
    f"Holm's correction runs over the decided rows of the table (family-wise alpha {ALPHA:g}) "
    "and a verdict whose adjusted p is not below alpha is *inconclusive*",
    f"stability: the share of {RESAMPLES} bootstrap resamples of the seeds (drawn with "
    "replacement, independently per experiment, seeded) that repeat the verdict, the row's "
    f"Holm factor held fixed; a verdict below {STABLE:g} is *inconclusive* ('unstable: x')",
    "*greater* / *less*: the one-sided Welch t test of the difference of the means in the "
    "claimed direction *reproduced*, the one-sided test the other way *contradicted*; else "
    "*equivalent* when TOST (two one-sided Welch tests) puts the difference inside the "
    "metric's margin",
    "*similar*: *reproduced* when TOST puts the difference inside the margin; *contradicted* "
    "when the 95% interval of the difference lies entirely beyond it",
    "*at least*: *reproduced* when every experiment's mean is significantly above the "
    "threshold (one-sided one-sample t, each: its one-sided 95% lower bound above it); "
    "*contradicted* when one is significantly below (Bonferroni over the experiments)",
    "*not lower*: non-inferiority: *reproduced* when the one-sided Welch test shows the "
    "difference above -margin; *contradicted* when it shows it below -margin",
    "*decreases*: one-sided one-sample t test of the per-seed change of S: below 0 "
    "*reproduced*, above 0 *contradicted*; else *equivalent* by TOST within the margin",
    "*wider band*: z = difference of the band widths over its bootstrap standard error (seeds "
    "resampled per experiment), one-sided normal p: wider *reproduced*, narrower *contradicted*",
    f"steps to {LEARNED:.0%} training success: first env step at which a seed's trailing-mean "
    "training success rate reaches it; a seed that never does is right-censored at its budget "
    "(never dropped, never given a made-up value). Direction by the one-sided log-rank test "
    "(Kaplan-Meier medians shown); *equivalent* by TOST on log steps within ±10%, only when no "
    "seed is censored (a censored seed cannot show equivalence)",
    "margins: " + "; ".join(f"{k} {v.text()}" for k, v in MARGINS.items()),
    "path properties (length, time, steps, joint speed, S, mileage, clearance, jitter) are "
    "each seed's means over its successful held-out episodes (the `_success` metrics)",
    "rows that cannot be judged count as *inconclusive* in the tally, their numbers saying "
    "why: not enough runs (an experiment has no finished or no evaluated runs, or fewer than 2 "
    "seeds, 3 for the band, give the value) or not measured (eval.json does not record the "
    "metric); they are not in Holm's family",
)
