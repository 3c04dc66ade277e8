"""The verdicts of the claim rows: the tests of :mod:`textile_mjx.report.stats` against scipy and
statsmodels in float64, then reproduced / contradicted / equivalent / inconclusive on constructed
seeds, right-censored steps to the threshold, Holm's correction over a protocol's rows, the
bootstrap stability and the tally of the claims page."""

from __future__ import annotations

import math
import re
from pathlib import Path

import numpy as np
import pytest
from scipy import stats as sp_stats
from statsmodels.duration.survfunc import SurvfuncRight, survdiff
from statsmodels.stats.multitest import multipletests
from statsmodels.stats.weightstats import ttost_ind

from textile_mjx.report import claims, quantities, rules, stats
from textile_mjx.report import verdicts as vd
from textile_mjx.report.runs import ExperimentRuns, Run

ALTERNATIVES = ("two-sided", "greater", "less")


# ----------------------------------------------------------------------------- statistics
@pytest.mark.parametrize("na, nb", [(3, 3), (5, 8), (10, 10), (4, 20)])
def test_welch_and_t_p_match_scipy(na, nb):
    rng = np.random.default_rng(na * 100 + nb)
    a, b = rng.normal(1.0, 0.5, na), rng.normal(0.7, 1.5, nb)
    w = stats.welch(a, b)
    for alt in ALTERNATIVES:
        ref = sp_stats.ttest_ind(a, b, equal_var=False, alternative=alt)
        assert float(stats.t_p(w, 0.0, alt)) == pytest.approx(ref.pvalue, rel=1e-10, abs=1e-15)
        assert float(w.d / w.se) == pytest.approx(ref.statistic, rel=1e-12)
        assert float(w.df) == pytest.approx(ref.df, rel=1e-12)
        # H0 d = delta: scipy's test of a shifted by delta
        ref = sp_stats.ttest_ind(a - 0.3, b, equal_var=False, alternative=alt)
        assert float(stats.t_p(w, 0.3, alt)) == pytest.approx(ref.pvalue, rel=1e-10)
    # the leading (resample) axis: one test per row
    rows_a, rows_b = rng.normal(0, 1, (6, na)), rng.normal(0.5, 2, (6, nb))
    got = stats.t_p(stats.welch(rows_a, rows_b), 0.0, "less")
    ref = sp_stats.ttest_ind(rows_a, rows_b, axis=-1, equal_var=False, alternative="less")
    np.testing.assert_allclose(got, ref.pvalue, rtol=1e-10)


def test_one_sample_matches_scipy():
    x = np.array([0.61, 0.55, 0.72, 0.58, 0.49])
    for alt in ALTERNATIVES:
        ref = sp_stats.ttest_1samp(x, 0.5, alternative=alt).pvalue
        assert float(stats.t_p(stats.one_sample(x, 0.5), 0.0, alt)) == pytest.approx(ref,
                                                                                    rel=1e-10)


def test_tost_matches_statsmodels():
    rng = np.random.default_rng(7)
    for na, nb, shift, margin in [(5, 5, 0.0, 0.5), (10, 7, 0.1, 0.3), (3, 12, -0.2, 1.0),
                                  (8, 8, 0.6, 0.5)]:
        a, b = rng.normal(shift, 0.3, na), rng.normal(0.0, 0.5, nb)
        ref, _, _ = ttost_ind(a, b, -margin, margin, usevar="unequal")
        assert float(stats.tost_p(stats.welch(a, b), margin)) == pytest.approx(ref, rel=1e-10)


def test_exact_p_without_variance():
    flat = stats.welch([1.0, 1.0, 1.0], [0.0, 0.0])
    assert float(stats.t_p(flat, 0.0, "greater")) == 0.0
    assert float(stats.t_p(flat, 0.0, "less")) == 1.0
    assert float(stats.tost_p(flat, 0.5)) == 1.0 and float(stats.tost_p(flat, 1.5)) == 0.0
    same = stats.welch([1.0, 1.0], [1.0, 1.0])
    assert [float(stats.t_p(same, 0.0, alt)) for alt in ALTERNATIVES] == [1.0, 1.0, 1.0]


def test_logrank_by_hand_and_against_statsmodels():
    # a: 3 seeds censored at 3000; b: events at 400, 500, 600. At those times n = 6, 5, 4 at
    # risk with 3 of a: E_a = 3/6 + 3/5 + 3/4 = 1.85, V = .25 + .24 + .1875 = .6775, O_a = 0
    z, p = stats.logrank([3000.0] * 3, [False] * 3, [400.0, 500.0, 600.0], [True] * 3)
    assert float(z) == pytest.approx(1.85 / math.sqrt(0.6775), rel=1e-12)
    assert float(z) ** 2 == pytest.approx(5.0516605166, rel=1e-9)  # chi^2, 1 dof
    assert float(p) == pytest.approx(2 * sp_stats.norm.sf(1.85 / math.sqrt(0.6775)))
    _, greater = stats.logrank([3000.0] * 3, [False] * 3, [400.0, 500.0, 600.0], [True] * 3,
                               "greater")
    _, less = stats.logrank([3000.0] * 3, [False] * 3, [400.0, 500.0, 600.0], [True] * 3, "less")
    assert float(greater) == pytest.approx(float(p) / 2) and float(greater + less) == 1.0
    # ties (d > 1 at one time) and censoring on both sides
    rng = np.random.default_rng(0)
    for na, nb in [(12, 9), (5, 5), (10, 20)]:
        ta, tb = rng.exponential(10, na).round() + 1, rng.exponential(20, nb).round() + 1
        ea, eb = rng.random(na) > 0.3, rng.random(nb) > 0.3
        chi2, p_ref = survdiff(np.r_[ta, tb], np.r_[ea, eb].astype(int), np.r_[[0] * na, [1] * nb])
        z, p = stats.logrank(ta, ea, tb, eb)
        assert float(z) ** 2 == pytest.approx(chi2, rel=1e-10)
        assert float(p) == pytest.approx(p_ref, rel=1e-10)
    # the leading axis: one test per row; no events at all: no information
    z, p = stats.logrank(np.stack([ta, ta[::-1]]), np.stack([ea, ea]), tb, eb)
    assert z.shape == (2,) and float(p[0]) == pytest.approx(p_ref, rel=1e-10)
    z, p = stats.logrank([5.0, 5.0], [False, False], [5.0], [False])
    assert float(z) == 0.0 and float(p) == 1.0


def test_km_median_by_hand_and_against_statsmodels():
    # at 1: 5 at risk, 1 event, S = 0.8; at 2: 4 at risk, 1 event (the other 2 censored),
    # S = 0.8 * 3/4 = 0.6; at 3: 2 at risk, 1 event, S = 0.3 <= 0.5
    t, e = [1, 2, 2, 3, 4], [True, True, False, True, False]
    assert stats.km_median(t, e) == 3.0
    assert SurvfuncRight(t, np.asarray(e, int)).quantile(0.5) == 3.0
    rng = np.random.default_rng(4)
    for _ in range(5):
        tt, ee = rng.integers(1, 30, 15).astype(float), rng.random(15) > 0.2
        assert stats.km_median(tt, ee) == SurvfuncRight(tt, ee.astype(int)).quantile(0.5)
    # most censored: S never reaches 0.5
    assert math.isnan(stats.km_median([1, 9, 9, 9], [True, False, False, False]))


def test_holm_against_statsmodels_and_by_hand():
    assert stats.holm([0.01, 0.04, 0.03, 0.005]).tolist() == pytest.approx([0.03, 0.06, 0.06,
                                                                            0.02])
    rng = np.random.default_rng(1)
    for m in (1, 2, 7, 44):
        p = rng.random(m) ** 3
        p[: m // 3] = p[0]  # ties
        np.testing.assert_allclose(stats.holm(p), multipletests(p, method="holm")[1],
                                   rtol=1e-12)


# ----------------------------------------------------------------------------- constructed runs
def _run(name: str, metrics: list[dict] | None = None, rows: list[dict] | None = None,
         run_id: str = "r0") -> Run:
    seeds = len(metrics) if metrics else len(rows[0]["success_per_seed"])
    spec = {"name": name, "algorithm": name.split("_")[-1], "env": "reach",
            "run": {"seeds": seeds, "total_steps": 1000, "seed": 0}}
    ev = None if metrics is None else {"experiment": name, "episodes": 1, "seeds": [
        {"seed_index": i, "metrics": m, "episodes": []} for i, m in enumerate(metrics)]}
    rows = rows if rows is not None else [{"update": 1, "env_steps": 1000, "episodes": 1.0}]
    return Run(name, run_id, Path("/nonexistent") / name / run_id, spec, rows, ev)


def _metric(name: str, **per_seed) -> Run:
    n = len(next(iter(per_seed.values())))
    return _run(name, [{k: float(v[i]) for k, v in per_seed.items()} for i in range(n)])


def _groups(*runs_: Run) -> dict[str, ExperimentRuns]:
    out: dict[str, ExperimentRuns] = {}
    for r in runs_:
        out.setdefault(r.experiment, ExperimentRuns(r.experiment, [], [])).used.append(r)
    return out


def _claim(cid: str) -> rules.Claim:
    return next(c for c in claims.CLAIMS if c.id == cid)


def _verdict(groups, cid: str, **kw) -> claims.Verdict:
    return claims.evaluate_claims(groups, (_claim(cid),), **kw)[0]


#: Ten seeds' spread around their mean: evenly spaced in [-0.05, 0.05], shuffled.
SPREAD = np.random.default_rng(3).permutation(np.linspace(-0.05, 0.05, 10))
#: The same with unit sample standard deviation.
UNIT = SPREAD / np.std(SPREAD, ddof=1)


def _lengths(ea: np.ndarray, base: np.ndarray) -> dict[str, ExperimentRuns]:
    """Held-out path lengths per seed of EA-SAC and SAC (claim C12-sac: EA-SAC longer)."""
    return _groups(_metric("ea_sac", path_length_success=ea), _metric("sac",
                                                                      path_length_success=base))


def test_a_known_effect_in_the_papers_direction_is_reproduced_and_stable():
    ea, base = 1.20 + SPREAD, 1.00 + SPREAD[::-1]  # 20 cm longer, n = 10 per side
    v = _verdict(_lengths(ea, base), "C12-sac")  # the default 1000 resamples
    ref = sp_stats.ttest_ind(ea, base, equal_var=False, alternative="greater").pvalue
    assert v.status == vd.REPRODUCED and not v.missing
    assert v.p == pytest.approx(ref, rel=1e-9) and v.p < 1e-10
    assert v.stability == 1.0 and "stability 1.00" in v.numbers
    assert "Welch t, one-sided" in v.numbers and "n=10" in v.numbers
    again = _verdict(_lengths(ea, base), "C12-sac")
    assert again == v  # seeded: the same bootstrap every time


def test_its_mirror_is_contradicted():
    ea, base = 1.00 + SPREAD, 1.20 + SPREAD[::-1]
    v = _verdict(_lengths(ea, base), "C12-sac", resamples=200)
    ref = sp_stats.ttest_ind(ea, base, equal_var=False, alternative="less").pvalue
    assert v.status == vd.CONTRADICTED and v.p == pytest.approx(ref, rel=1e-9)
    assert v.stability == 1.0 and "significant the other way" in v.numbers
    # a "less" claim sees the same data the other way round: EA-SAC's joints slower
    g = _groups(_metric("ea_sac", joint_speed_success=0.4 + SPREAD),
                _metric("sac", joint_speed_success=0.6 + SPREAD))
    assert _verdict(g, "C15-sac", resamples=200).status == vd.REPRODUCED
    g = _groups(_metric("ea_sac", joint_speed_success=0.6 + SPREAD),
                _metric("sac", joint_speed_success=0.4 + SPREAD))
    assert _verdict(g, "C15-sac", resamples=200).status == vd.CONTRADICTED


def test_near_identical_sides_inside_the_margin_are_equivalent():
    ea, base = 1.00 + SPREAD, 1.00 + SPREAD[::-1] + 0.002  # 2 mm apart, margin +-5 cm
    v = _verdict(_lengths(ea, base), "C12-sac", resamples=400)
    assert v.status == vd.EQUIVALENT and "TOST" in v.numbers and "within ±0.05" in v.numbers
    ref, _, _ = ttost_ind(ea, base, -0.05, 0.05, usevar="unequal")
    assert v.p == pytest.approx(ref, rel=1e-9) and v.p < 0.01
    assert vd.STABLE <= v.stability <= 1.0
    assert quantities.MARGINS["path_length_success"] == quantities.Margin(0.05, "m")
    assert quantities.MARGINS["success"].width() == 0.05
    # the same 2 mm with a margin of 1 mm: no longer equivalent, and no direction shown
    tight = rules.Claim("x", "", "", "", rules.compare("ea_sac", "sac", quantities.EvalMetric(
        "path_length_success"), +1, quantities.Margin(0.001, "m")))
    v = claims.evaluate_claims(_lengths(ea, base), (tight,), resamples=0)[0]
    assert v.status == vd.INCONCLUSIVE and math.isnan(v.stability)


def test_two_noisy_sides_of_three_seeds_are_inconclusive():
    g = _lengths(np.array([1.0, 1.4, 1.1]), np.array([1.2, 0.9, 1.05]))
    v = _verdict(g, "C12-sac", resamples=200)
    assert v.status == vd.INCONCLUSIVE and not v.missing and v.p >= vd.ALPHA
    assert "not significant" in v.numbers and 0.0 <= v.stability <= 1.0


def _learning_rows(learns_at: list[int | None], updates: int = 30) -> list[dict]:
    """Training rows, one update of 100 env steps each: seed i's success jumps from 0 to 1 at
    update ``learns_at[i]`` (None: never), so it reaches 50% at ``100 (k + 1)`` env steps."""
    rows = []
    for u in range(updates):
        per_seed = [0.0 if k is None or u < k else 1.0 for k in learns_at]
        rows.append({"update": u + 1, "env_steps": 100 * (u + 1), "episodes": 4.0,
                     "success": float(np.mean(per_seed)), "success_per_seed": per_seed})
    return rows


def test_seeds_that_never_reach_the_threshold_are_censored_and_decide_the_log_rank():
    # C5: EA-SAC needs more steps than SAC. Eight of EA-SAC's ten seeds never reach 50% in
    # 3000 steps; its other two reach it at 300 and 400, before any SAC seed (900-1800).
    never = [None] * 8
    ea_sac = _run("ea_sac", rows=_learning_rows([2, 3] + never))
    sac = _run("sac", rows=_learning_rows(list(range(8, 18))))
    vals = quantities.steps_to_learn(ExperimentRuns("ea_sac", [ea_sac], []))
    assert vals.v.tolist() == [300, 400] + [3000] * 8  # the budget, flagged, not dropped
    assert vals.censored.tolist() == [False, False] + [True] * 8
    assert vals.note == "8 censored at the budget"
    v = _verdict(_groups(ea_sac, sac), "C5", resamples=300)
    assert v.status == vd.REPRODUCED and v.stability >= vd.STABLE
    assert "log-rank, one-sided" in v.numbers and "8 censored" in v.numbers
    assert "EA-SAC KM median > 3,000 (not reached)" in v.numbers
    assert "SAC KM median 1,300" in v.numbers  # S of SAC falls to 0.5 at its fifth seed
    b = quantities.steps_to_learn(ExperimentRuns("sac", [sac], []))
    _, p = stats.logrank(vals.v, ~vals.censored, b.v, ~b.censored, "greater")
    assert v.p == pytest.approx(float(p), rel=1e-12) and v.p < 1e-3
    # dropping the censored seeds turns the answer round: EA-SAC would look faster
    dropped = _verdict(_groups(_run("ea_sac", rows=_learning_rows([2, 3])), sac), "C5",
                       resamples=300)
    assert dropped.status == vd.CONTRADICTED
    # equal times (2000-2200 steps) are equivalent within 10% by TOST on log steps; one seed
    # censored, they cannot be shown equivalent
    same = [19, 20, 21, 20, 19, 21, 20, 20, 21, 19]
    sac = _run("sac", rows=_learning_rows(same[::-1]))
    v = _verdict(_groups(_run("ea_sac", rows=_learning_rows(same)), sac), "C5", resamples=200)
    assert v.status == vd.EQUIVALENT and "TOST on log steps" in v.numbers
    logs = np.log(100.0 * (np.array(same) + 1))
    ref, _, _ = ttost_ind(logs, logs[::-1], -math.log(1.1), math.log(1.1), usevar="unequal")
    assert v.p == pytest.approx(ref, rel=1e-9)
    v = _verdict(_groups(_run("ea_sac", rows=_learning_rows(same[:-1] + [None])), sac), "C5",
                 resamples=0)
    assert v.status == vd.INCONCLUSIVE and "1 censored" in v.numbers


def _welch_trial(a: np.ndarray, b: np.ndarray) -> vd.Trial:
    """A row claiming ``mean(a) > mean(b)``, by the one-sided Welch t test alone."""
    def tests(sides):
        (x,), (y,) = sides
        return [vd.Test(vd.REPRODUCED, stats.t_p(stats.welch(x, y), 0.0, "greater"),
                        "Welch t, one-sided")]

    return vd.Trial(((np.asarray(a, float),), (np.asarray(b, float),)), tests)


def test_holm_turns_a_row_significant_alone_inconclusive_among_many():
    # ten rows: one with an effect of 1.25 standard deviations (raw p 0.006), the others none
    rng = np.random.default_rng(11)
    target = _welch_trial(1.0 + 0.1 * (1.25 + UNIT), 1.0 + 0.1 * UNIT[::-1])
    alone = vd.decide({"target": target}, resamples=1000)[0]
    assert alone.verdict == vd.REPRODUCED and alone.stability >= vd.STABLE
    assert 0.005 < alone.p < vd.ALPHA  # significant alone, not once multiplied by 9 or 10
    family = {"target": target} | {f"null{i}": _welch_trial(rng.normal(0, 0.1, 10),
                                                            rng.normal(0, 0.1, 10))
                                   for i in range(9)}
    raw = [vd.decide({k: t}, resamples=0)[0].p for k, t in family.items()]
    got = vd.decide(family, resamples=200)
    np.testing.assert_allclose([d.p for d in got], multipletests(raw, method="holm")[1],
                               rtol=1e-12)
    assert got[0].verdict == vd.INCONCLUSIVE and got[0].p >= vd.ALPHA
    assert got[0].why.startswith("not significant after Holm's correction")
    assert not any(d.verdict == vd.REPRODUCED for d in got)


def test_holm_runs_over_the_judged_rows_of_the_claims_table():
    # every EA-vs-base row of C12-C17 judged (4 algorithms x 6 metrics, 24 rows, C15-ppo's
    # non-inferiority among them), on noise; only EA-SAC's paths are longer, by 1.3 standard
    # deviations (raw p 0.0047, stable alone)
    rng = np.random.default_rng(5)
    metrics = ("path_length_success", "f1_success", "steps_success", "joint_speed_success",
               "stability_success", "f2_success")
    runs_ = []
    for name in ("ppo", "ea_ppo", "sac", "ea_sac", "ddpg", "ea_ddpg", "td3", "ea_td3"):
        per_seed = {m: 1.0 + rng.normal(0, 0.2, 10) for m in metrics}
        if name == "sac":
            per_seed["path_length_success"] = 1.0 + 0.05 * UNIT[::-1]
        if name == "ea_sac":
            per_seed["path_length_success"] = 1.065 + 0.05 * UNIT
        runs_.append(_metric(name, **per_seed))
    g = _groups(*runs_)
    table = claims.evaluate_claims(g, resamples=0)
    judged = [v for v in table if not v.missing]
    assert len(table) == len(claims.CLAIMS) and len(judged) == 24
    assert all("(Holm over 24 rows)" in v.numbers for v in judged)
    raw = [_verdict(g, v.id, resamples=0).p for v in judged]
    np.testing.assert_allclose([v.p for v in judged], multipletests(raw, method="holm")[1],
                               rtol=1e-12)
    alone = _verdict(g, "C12-sac", resamples=300)
    assert alone.status == vd.REPRODUCED and 0.005 * 0.9 < alone.p < 0.005
    assert alone.stability >= vd.STABLE
    row = next(v for v in table if v.id == "C12-sac")
    assert row.p >= vd.ALPHA
    assert row.status == vd.INCONCLUSIVE and "not significant after Holm's correction" in \
        row.numbers
    # the rows without data are not in the family, and count as inconclusive
    gaps = [v for v in table if v.missing]
    assert {v.missing for v in gaps} == {vd.NOT_ENOUGH, vd.NOT_MEASURED}
    assert all(v.status == vd.INCONCLUSIVE and math.isnan(v.p) for v in gaps)


def test_a_borderline_verdict_that_resamples_do_not_repeat_is_inconclusive():
    ea, base = 1.0 + 0.1 * (0.9 + UNIT), 1.0 + 0.1 * UNIT[::-1]  # 0.9 standard deviations
    g = _lengths(ea, base)
    raw = sp_stats.ttest_ind(ea, base, equal_var=False, alternative="greater").pvalue
    assert 0.02 < raw < vd.ALPHA
    assert _verdict(g, "C12-sac", resamples=0).status == vd.REPRODUCED  # without the bootstrap
    v = _verdict(g, "C12-sac", resamples=1000)
    assert v.status == vd.INCONCLUSIVE and v.stability < vd.STABLE
    assert f"unstable: {v.stability:.2f}" in v.numbers
    # the stability is the share of resamples of the seeds that are significant again: an
    # independent bootstrap of the same test agrees within Monte Carlo error
    rng = np.random.default_rng(123)
    ia, ib = rng.integers(0, 10, (4000, 10)), rng.integers(0, 10, (4000, 10))
    p = sp_stats.ttest_ind(ea[ia], base[ib], axis=-1, equal_var=False,
                           alternative="greater").pvalue
    assert v.stability == pytest.approx(float(np.mean(p < vd.ALPHA)), abs=0.05)
    other = _verdict(g, "C12-sac", resamples=1000, seed=1)
    assert other.stability != v.stability and abs(other.stability - v.stability) < 0.1


def test_decide_checks_its_arguments_and_skips_the_bootstrap_on_request():
    t = _welch_trial([2.0, 2.1, 1.9], [1.0, 1.1, 0.9])
    (d,) = vd.decide({"r": t}, resamples=0)
    assert d.verdict == vd.REPRODUCED and math.isnan(d.stability)
    assert vd.decide({}) == []
    with pytest.raises(ValueError, match="alpha"):
        vd.decide({"r": t}, alpha=0.0)
    with pytest.raises(ValueError, match="resamples"):
        vd.decide({"r": t}, resamples=-1)
    with pytest.raises(ValueError, match="sign"):
        rules.compare("a", "b", quantities.EvalMetric("success"), 0)
    assert (vd.RESAMPLES, vd.STABLE, vd.ALPHA) == (1000, 0.8, 0.05)
    assert vd.VERDICTS == ("reproduced", "contradicted", "equivalent", "inconclusive")


# ----------------------------------------------------------------------------- the claims page
TALLY = re.compile(r"^Tally \((?P<protocol>[^)]+)\): reproduced: (\d+), contradicted: (\d+), "
                   r"equivalent: (\d+), inconclusive: (\d+)$", re.M)


def _tally(md: str, protocol: str) -> list[int]:
    (m,) = [m for m in TALLY.finditer(md) if m.group("protocol") == protocol]
    return [int(x) for x in m.groups()[1:]]


def test_the_tally_counts_every_row_once():
    assert len(claims.CLAIMS) == 44 and len({c.id for c in claims.CLAIMS}) == 44
    ours = claims.evaluate_claims(_lengths(1.2 + SPREAD, 1.0 + SPREAD[::-1]), resamples=50)
    paper = claims.evaluate_claims(_lengths(1.0 + SPREAD, 1.2 + SPREAD[::-1]), resamples=50)
    assert [v.id for v in ours] == [c.id for c in claims.CLAIMS]
    md = claims.claims_markdown(paper)
    counts = _tally(md, "paper protocol")
    assert sum(counts) == 44 and counts == [0, 1, 0, 43]  # C12-sac, and 43 without data
    assert claims.tally(paper) == dict(zip(vd.VERDICTS, counts, strict=True))
    line = "Tally (paper protocol): reproduced: 0, contradicted: 1, equivalent: 0, inconclusive: 43"
    assert line in md.splitlines()
    n_enough = sum(v.missing == vd.NOT_ENOUGH for v in paper)
    n_measured = sum(v.missing == vd.NOT_MEASURED for v in paper)
    assert n_enough + n_measured == 43 and n_measured > 0
    assert (f"Not judged (paper protocol), counted as inconclusive: not enough runs: "
            f"{n_enough}, not measured: {n_measured}") in md
    md_ours = claims.claims_markdown(ours, protocol="ours")
    assert _tally(md_ours, "ours") == [1, 0, 0, 43]
    # one table row per claim, each a verdict; those not judged say why in a sentence
    rows = [x for x in md.splitlines() if re.match(r"^\| C\d+", x)]
    assert len(rows) == 44
    c3 = next(x for x in rows if x.startswith("| C3 |"))
    assert "| inconclusive (not enough runs) |" in c3
    assert "Not judged (not enough runs), so inconclusive: no finished runs of ea_ppo, ppo." \
        in c3
    c12 = next(x for x in rows if x.startswith("| C12-sac |"))
    assert "| contradicted |" in c12 and "| 1 |" in c12  # stability
    # both protocols side by side: each row's verdict under each, then both tallies
    both = claims.claims_side_by_side({"paper protocol": paper, "ours": ours})
    rows = [x for x in both.splitlines() if re.match(r"^\| C\d+", x)]
    assert len(rows) == 44
    c12 = next(x for x in rows if x.startswith("| C12-sac |"))
    assert c12.split(" | ")[2:] == ["contradicted", "1", "**reproduced**", "1 |"]
    assert _tally(both, "paper protocol") == counts and _tally(both, "ours") == [1, 0, 0, 43]
