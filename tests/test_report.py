"""The report: statistics against hand-computed values, the claims logic on synthetic runs, the
tables and the page, the named errors, and one end-to-end build from a tiny CPU training run."""

from __future__ import annotations

import csv
import io
import json
import math
import re
from pathlib import Path

import numpy as np
import pytest
from scipy import stats as sp_stats

from textile_mjx import cli
from textile_mjx.report import build_report, claims, evals, quantities, runs, stats, tables
from textile_mjx.report import verdicts as vd
from textile_mjx.report.runs import ExperimentRuns, Run

# t quantiles t_{0.975, df} from a printed table
T_975 = {2: 4.303, 4: 2.776, 7: 2.365}


# ----------------------------------------------------------------------------- statistics
def test_mean_ci_matches_hand_computed_values():
    m = stats.mean_ci([1.0, 2.0, 3.0])  # mean 2, s = 1
    assert m.mean == 2.0 and m.n == 3
    assert m.half == pytest.approx(T_975[2] * 1.0 / math.sqrt(3), abs=1e-3)
    m = stats.mean_ci([2, 4, 4, 4, 5, 5, 7, 9])  # mean 5, s^2 = 32 / 7
    assert m.mean == 5.0 and m.n == 8
    assert m.half == pytest.approx(T_975[7] * math.sqrt(32 / 7) / math.sqrt(8), abs=1e-3)
    assert (m.lo, m.hi) == pytest.approx((5 - m.half, 5 + m.half))


def test_mean_ci_leaves_out_nan_and_has_no_interval_below_two_values():
    m = stats.mean_ci([1.0, float("nan"), 3.0, 5.0, float("inf")])
    assert m.n == 3 and m.mean == 3.0
    assert m.half == pytest.approx(T_975[2] * 2.0 / math.sqrt(3), abs=1e-3)
    one = stats.mean_ci([0.7])
    assert one.n == 1 and one.mean == 0.7 and math.isnan(one.half)
    assert one.fmt() == "0.7 (n=1)"
    assert stats.mean_ci([]).n == 0 and stats.mean_ci([]).fmt() == "-"
    assert stats.mean_ci([1.0, 2.0, 3.0]).fmt() == "2 ± 2.5 (n=3)"


def test_welch_difference_matches_scipy():
    a, b = [1.0, 2.0, 3.0, 4.0], [2.0, 4.0, 6.0, 8.0]
    d = stats.welch_diff(a, b)
    ref = sp_stats.ttest_ind(a, b, equal_var=False).confidence_interval(0.95)
    assert d.diff == -2.5 and (d.n_a, d.n_b) == (4, 4)
    assert (d.lo, d.hi) == pytest.approx((ref.low, ref.high), rel=1e-9)
    # equal sizes and variances: df = 2n - 2 = 4, half = t * sqrt(2 s^2 / n)
    d = stats.welch_diff([1.0, 2.0, 3.0], [4.0, 5.0, 6.0])
    assert d.hi - d.diff == pytest.approx(T_975[4] * math.sqrt(2 / 3), abs=1e-3)
    flat = stats.welch_diff([1.0, 1.0], [0.0, 0.0])
    assert (flat.diff, flat.lo, flat.hi) == (1.0, 1.0, 1.0)
    assert math.isnan(stats.welch_diff([1.0], [0.0, 2.0]).lo)


def test_band_is_the_pointwise_mean_ci():
    curves = np.array([[1.0, 0.0, np.nan], [2.0, 2.0, 5.0], [3.0, 4.0, np.nan]])
    mean, half, n = stats.band(curves)
    assert mean.tolist() == [2.0, 2.0, 5.0] and n.tolist() == [3, 3, 1]
    assert half[0] == pytest.approx(stats.mean_ci(curves[:, 0]).half)
    assert half[1] == pytest.approx(T_975[2] * 2.0 / math.sqrt(3), abs=1e-3)
    assert math.isnan(half[2])
    with pytest.raises(ValueError, match="n_curves"):
        stats.band(np.zeros(3))


def test_success_band_is_cut_to_the_unit_interval():
    from matplotlib.figure import Figure

    from textile_mjx.report import figures
    from textile_mjx.report.runs import CurveSet

    # three seeds at 0, 0, 1: mean 1/3, CI half-width 1.43, so the raw band leaves [0, 1]
    cs = CurveSet(x=np.array([0.0, 1.0]), y=np.array([[0.0, 0.0], [0.0, 0.0], [1.0, 1.0]]),
                  per_seed=True, runs=("r",))

    def band_y(limits):
        ax = Figure().subplots()
        figures._plot_band(ax, cs, "C0", "x", smooth=False, limits=limits)
        (poly,) = ax.collections
        return poly.get_paths()[0].vertices[:, 1]

    raw = band_y(None)
    assert raw.min() < -1.0 and raw.max() > 1.5
    cut = band_y((0.0, 1.0))
    assert cut.min() == 0.0 and cut.max() == 1.0


def test_smooth_and_steps_to_level():
    assert stats.smooth([1.0, 3.0, np.nan, 5.0], 2).tolist() == [1.0, 2.0, 3.0, 5.0]
    assert np.isnan(stats.smooth([np.nan, 1.0], 1)[0])
    with pytest.raises(ValueError):
        stats.smooth([1.0], 0)
    assert stats.steps_to_level([0, 10, 20, 30], [0.1, 0.49, 0.5, 0.9], 0.5) == 20.0
    assert math.isnan(stats.steps_to_level([0, 10], [0.1, 0.2], 0.5))


# ----------------------------------------------------------------------------- synthetic runs
def _run(name: str, seed_metrics: list[dict] | None = None, rows: list[dict] | None = None,
         episodes: list[list[dict]] | None = None, run_id: str = "r0") -> Run:
    n = len(seed_metrics) if seed_metrics else 3
    spec = {"name": name, "algorithm": name.split("_")[-1], "env": "reach",
            "run": {"seeds": n, "total_steps": 1000, "seed": 0}}
    ev = None
    if seed_metrics is not None:
        ev = {"experiment": name, "episodes": 1, "seeds": [
            {"seed_index": i, "metrics": m, "episodes": (episodes[i] if episodes else [])}
            for i, m in enumerate(seed_metrics)]}
    rows = rows if rows is not None else [{"update": 1, "env_steps": 1000, "episodes": 1.0}]
    return Run(name, run_id, Path("/nonexistent") / name / run_id, spec, rows, ev)


def _groups(*runs_: Run) -> dict[str, ExperimentRuns]:
    out: dict[str, ExperimentRuns] = {}
    for r in runs_:
        out.setdefault(r.experiment, ExperimentRuns(r.experiment, [], [])).used.append(r)
    return out


def _metric(name: str, **per_seed: list[float]) -> Run:
    n = len(next(iter(per_seed.values())))
    return _run(name, [{k: v[i] for k, v in per_seed.items()} for i in range(n)])


def _verdict(groups, cid: str, resamples: int = 200) -> claims.Verdict:
    claim = next(c for c in claims.CLAIMS if c.id == cid)
    return claims.evaluate_claims(groups, (claim,), resamples=resamples)[0]


def _judged(v: claims.Verdict, status: str) -> bool:
    """``v`` was judged (p and stability known) and has the verdict ``status``."""
    return (v.status == status and not v.missing and math.isfinite(v.p)
            and 0.0 <= v.stability <= 1.0)


def _not_judged(v: claims.Verdict, missing: str) -> bool:
    """``v`` could not be judged for ``missing`` and counts as inconclusive."""
    return (v.status == vd.INCONCLUSIVE and v.missing == missing and math.isnan(v.p)
            and math.isnan(v.stability) and v.numbers.startswith(f"Not judged ({missing})"))


def test_greater_claim_is_decided_by_the_welch_test():
    longer = _groups(_metric("ea_sac", path_length_success=[1.30, 1.25, 1.28]),
                     _metric("sac", path_length_success=[1.00, 1.03, 0.98]))
    v = _verdict(longer, "C12-sac")
    assert _judged(v, vd.REPRODUCED) and v.p < vd.ALPHA and v.stability >= vd.STABLE
    assert "EA-SAC 1.28" in v.numbers and "SAC 1" in v.numbers and "n=3" in v.numbers
    # the row's p is the one-sided Welch p (one row: Holm changes nothing)
    ref = sp_stats.ttest_ind([1.30, 1.25, 1.28], [1.00, 1.03, 0.98], equal_var=False,
                             alternative="greater")
    assert v.p == pytest.approx(ref.pvalue, rel=1e-9) and "Welch t, one-sided" in v.numbers
    shorter = _groups(_metric("ea_sac", path_length_success=[1.00, 1.03, 0.98]),
                      _metric("sac", path_length_success=[1.30, 1.25, 1.28]))
    v = _verdict(shorter, "C12-sac")
    assert _judged(v, vd.CONTRADICTED) and "other way" in v.numbers
    assert v.p == pytest.approx(ref.pvalue, rel=1e-9)
    overlap = _groups(_metric("ea_sac", path_length_success=[1.0, 1.3, 1.1]),
                      _metric("sac", path_length_success=[1.1, 1.0, 1.2]))
    v = _verdict(overlap, "C12-sac")
    assert _judged(v, vd.INCONCLUSIVE) and v.p >= vd.ALPHA and "not significant" in v.numbers


def test_claims_without_enough_seeds_or_runs_or_metric_say_so():
    one_seed = _groups(_metric("ea_sac", path_length_success=[1.3]),
                       _metric("sac", path_length_success=[1.0, 1.1]))
    v = _verdict(one_seed, "C12-sac")
    assert _not_judged(v, vd.NOT_ENOUGH) and "n=1" in v.numbers
    missing = _groups(_metric("sac", path_length_success=[1.0, 1.1]))
    v = _verdict(missing, "C12-sac")
    assert _not_judged(v, vd.NOT_ENOUGH) and "ea_sac" in v.numbers
    no_dmin = _groups(_metric("em_sac", success=[1.0, 1.0]), _metric("sac", success=[1.0, 0.0]))
    assert _not_judged(_verdict(no_dmin, "C18-sac"), vd.NOT_MEASURED)
    # recorded, but null for seeds without a success (left out of the seed metrics)
    no_success = _groups(_run("em_sac", [{"success": 0.0}, {"success": 0.0}]),
                         _metric("sac", success=[1.0, 1.0], min_clearance_success=[0.1, 0.2]))
    no_success["em_sac"].used[0].eval["seeds"][0]["metrics"]["min_clearance_success"] = None
    v = _verdict(no_success, "C18-sac")
    assert _not_judged(v, vd.NOT_ENOUGH) and "without a successful episode" in v.numbers
    unevaluated = _groups(_run("em_sac"), _metric("sac", min_clearance_success=[0.1, 0.2]))
    v = _verdict(unevaluated, "C18-sac")
    assert _not_judged(v, vd.NOT_ENOUGH) and "not evaluated" in v.numbers


def test_less_similar_at_least_and_not_lower_claims():
    g = _groups(_metric("ea_ddpg", joint_speed_success=[0.40, 0.42, 0.41]),
                _metric("ddpg", joint_speed_success=[0.60, 0.62, 0.61]))
    assert _judged(_verdict(g, "C15-ddpg"), vd.REPRODUCED)
    g = _groups(_metric("ea_ppo", joint_speed_success=[0.40, 0.42, 0.41],
                        success=[0.9, 0.92, 0.91]),
                _metric("ppo", joint_speed_success=[0.60, 0.62, 0.61], success=[0.88, 0.9, 0.89]))
    # the paper's exception says EA-PPO's joints are not slower; here they are, by more than
    # the margin (10% of PPO's 0.61), significantly
    v = _verdict(g, "C15-ppo")
    assert _judged(v, vd.CONTRADICTED) and "significantly lower" in v.numbers
    v = _verdict(g, "C2")  # diff 0.02, inside +-0.05: TOST
    assert _judged(v, vd.REPRODUCED) and "TOST" in v.numbers
    w = stats.welch([0.9, 0.92, 0.91], [0.88, 0.9, 0.89])
    assert v.p == pytest.approx(float(stats.tost_p(w, 0.05)), rel=1e-9)
    assert _judged(_verdict(g, "C1"), vd.REPRODUCED)
    g = _groups(_metric("ea_ppo", success=[0.2, 0.3, 0.25]), _metric("ppo", success=[0.9, 0.9]))
    v = _verdict(g, "C2")
    assert _judged(v, vd.CONTRADICTED) and "beyond" in v.numbers
    v = _verdict(g, "C1")
    assert _judged(v, vd.CONTRADICTED) and "significantly below 0.5" in v.numbers
    # EA-PPO below 0.5, one-sided, Bonferroni over the two experiments
    ref = sp_stats.ttest_1samp([0.2, 0.3, 0.25], 0.5, alternative="less").pvalue
    assert v.p == pytest.approx(2 * ref, rel=1e-9)


def _success_rows(per_seed_levels: list[list[float]], stability: list[float] | None = None,
                  per_seed_stability: bool = False) -> list[dict]:
    rows = []
    for u in range(len(per_seed_levels[0])):
        row = {"update": u + 1, "env_steps": (u + 1) * 100, "episodes": 4.0,
               "success_per_seed": [s[u] for s in per_seed_levels]}
        row["success"] = float(np.mean(row["success_per_seed"]))
        if stability is not None:
            key = "eval/stability_per_seed" if per_seed_stability else "eval/stability"
            row[key] = stability[u]
        rows.append(row)
    return rows


def test_convergence_claims_read_the_per_seed_training_curves():
    def learns_at(k: int, n: int = 30) -> list[float]:
        return [0.0] * k + [1.0] * (n - k)

    fast = _run("sac", rows=_success_rows([learns_at(3), learns_at(4), learns_at(5)]))
    slow = _run("ea_sac", rows=_success_rows([learns_at(12), learns_at(14), learns_at(13)]))
    v = _verdict(_groups(fast, slow), "C5")
    assert _judged(v, vd.REPRODUCED) and "log-rank, one-sided" in v.numbers
    # complete separation of 3 against 3: z = 1.85 / sqrt(0.6775), one-sided p 0.0123
    assert v.p == pytest.approx(0.01230, abs=1e-4) and "KM median 1,400" in v.numbers
    # one point per update: steps to 50% = (k + 1) * 100 with the trailing window of 1
    assert quantities.steps_to_learn(ExperimentRuns("sac", [fast], [])).v.tolist() == [400, 500,
                                                                                   600]
    # a run with exploring starts logs its episodes from A apart: those are what count
    rows = _success_rows([learns_at(3), learns_at(4), learns_at(5)])
    for r in rows:
        r.update(success_from_a=r["success"], success_from_a_per_seed=r["success_per_seed"],
                 episodes_from_a=2.0, success=1.0, success_per_seed=[1.0] * 3)
    explored = ExperimentRuns("sac", [_run("sac", rows=rows)], [])
    assert quantities.steps_to_learn(explored).v.tolist() == [400, 500, 600]
    never = _run("ea_sac", rows=_success_rows([[0.0] * 30] * 3))
    got = quantities.steps_to_learn(ExperimentRuns("ea_sac", [never], []))
    assert got.v.tolist() == [3000] * 3 and "3 censored" in got.note and got.censored.all()
    v = _verdict(_groups(fast, never), "C5")
    assert _judged(v, vd.REPRODUCED) and "3 censored" in v.numbers
    assert "not reached" in v.numbers  # no Kaplan-Meier median
    v = _verdict(_groups(never, _run("sac", rows=_success_rows([[0.0] * 30] * 3))), "C5")
    assert _judged(v, vd.INCONCLUSIVE) and v.p == 1.0  # no events: no information


def test_error_band_and_stability_trend_claims():
    rng = np.random.default_rng(0)
    calm = [list(np.clip(np.linspace(0, 1, 40) + rng.normal(0, 0.01, 40), 0, 1))
            for _ in range(3)]
    wild = [list(np.clip(np.linspace(0, 1, 40) + rng.normal(0, 0.3, 40), 0, 1))
            for _ in range(3)]
    g = _groups(_run("ddpg", rows=_success_rows(calm)), _run("ea_ddpg", rows=_success_rows(wild)))
    assert _judged(_verdict(g, "C7"), vd.REPRODUCED)
    g = _groups(_run("ddpg", rows=_success_rows(wild)), _run("ea_ddpg", rows=_success_rows(calm)))
    v = _verdict(g, "C7")
    assert _judged(v, vd.CONTRADICTED) and "narrower" in v.numbers
    two = _groups(_run("ddpg", rows=_success_rows(calm[:2])),
                  _run("ea_ddpg", rows=_success_rows(wild[:2])))
    assert _not_judged(_verdict(two, "C7"), vd.NOT_ENOUGH)

    down = [[0.3 - 0.01 * t + 0.001 * s for s in range(3)] for t in range(20)]
    up = [[0.1 + 0.01 * t + 0.002 * s for s in range(3)] for t in range(20)]
    rows = _success_rows(calm, stability=down + down, per_seed_stability=True)
    assert _judged(_verdict(_groups(_run("ea_td3", rows=rows)), "C11-td3"), vd.REPRODUCED)
    rows = _success_rows(calm, stability=up + up, per_seed_stability=True)
    v = _verdict(_groups(_run("ea_td3", rows=rows)), "C11-td3")
    assert _judged(v, vd.CONTRADICTED) and "S rose" in v.numbers
    # the seeds' mean only (one curve per run): not enough
    rows = _success_rows(calm, stability=[float(np.mean(r)) for r in down + down])
    assert _not_judged(_verdict(_groups(_run("ea_td3", rows=rows)), "C11-td3"), vd.NOT_ENOUGH)


def test_joint_jitter_and_episode_choice():
    q = np.zeros((5, 6))
    q[2] = 0.1  # one bump: second differences 0.1, -0.2, 0.1 on every joint
    assert evals.joint_jitter(q) == pytest.approx(0.4 / 3)
    smooth = {"success": 1.0, "q": np.outer(np.arange(5.0), np.ones(6)).tolist(),
              "tcp": np.zeros((5, 3)).tolist()}
    bumpy = {"success": 1.0, "q": q.tolist(), "tcp": np.zeros((5, 3)).tolist()}
    fail = {**smooth, "success": 0.0}
    em = _run("em_sac", [{"success": 0.5}, {"success": 1.0}], episodes=[[fail, smooth],
                                                                        [smooth, smooth]])
    base = _run("sac", [{"success": 0.5}, {"success": 0.5}], episodes=[[fail, bumpy],
                                                                       [bumpy, fail]])
    # every episode counts, the failed (constant-rate) one included: (0.4 / 3 + 0) / 2
    assert [m["q_jitter"] for m in evals.seed_metrics(base)] == pytest.approx([0.2 / 3] * 2)
    assert evals.seed_metrics(em)[0]["q_jitter"] == 0.0
    picks = evals.pick_episodes(_groups(em, base), ("em_sac", "sac", "ddpg"))
    assert set(picks) == {"em_sac", "sac"}
    assert picks["em_sac"].seed_index == 1  # its best seed
    assert picks["sac"].seed_index == 0  # first of equals
    assert picks["em_sac"].episode_index == picks["sac"].episode_index == 1  # both succeeded
    g = _groups(em, base)
    assert _judged(_verdict(g, "C20-sac"), vd.REPRODUCED)
    with pytest.raises(runs.RunFormatError, match=r"\(T, 6\)"):
        evals.joint_path({"q": [[0.0, 1.0]]})


def test_metrics_tables_hold_the_numbers():
    g = _groups(_metric("ppo", success=[1.0, 0.5, 0.0], f1=[2.0, 2.0, 2.0]),
                _run("sac"))
    names = ["ppo", "sac", "td3"]
    rows = tables.metrics_rows(g, names)
    assert [(r.experiment, r.metric) for r in rows] == [("ppo", "success"), ("ppo", "f1")]
    md = tables.metrics_markdown(rows, g, names)
    expect = f"0.5 ± {stats.mean_ci([1.0, 0.5, 0.0]).half:.2g} (n=3)"
    assert expect in md and "| 2 ± 0 (n=3) |" in md
    assert "| SAC | 3 | 1,000 | not evaluated |" in md
    assert "| TD3 | missing: no finished runs |" in md
    parsed = list(csv.DictReader(io.StringIO(tables.metrics_csv(rows))))
    assert parsed[0]["experiment"] == "ppo" and float(parsed[0]["mean"]) == 0.5
    assert float(parsed[0]["ci95_half"]) == pytest.approx(T_975[2] * 0.5 / math.sqrt(3),
                                                          abs=1e-3)
    assert parsed[0]["n_seeds"] == "3" and parsed[0]["runs"] == "ppo/r0"


# ----------------------------------------------------------------------------- reading runs
def _write_run(root: Path, name: str, run_id: str, rows: list[dict], total: int = 100,
               policy: bool = True, ev: dict | None = None, seed: int = 0,
               seeds: int = 2) -> Path:
    d = root / name / run_id
    d.mkdir(parents=True)
    spec = {"name": name, "run": {"seeds": seeds, "total_steps": total, "seed": seed}}
    (d / "experiment.json").write_text(json.dumps(spec))
    (d / "metrics.jsonl").write_text("".join(json.dumps(r) + "\n" for r in rows))
    if policy:
        (d / "policy").mkdir()
    if ev is not None:
        (d / "eval.json").write_text(json.dumps(ev))
    return d


def test_discover_selects_runs_and_says_why_others_are_left_out(tmp_path):
    rows = [{"update": 1, "env_steps": 50, "episodes": 0.0, "episode_return": 0.0,
             "success_per_seed": [0.0, 0.0]},
            {"update": 2, "env_steps": 100, "episodes": 2.0, "episode_return": 3.0,
             "success_per_seed": [1.0, 0.0]}]
    _write_run(tmp_path, "ppo", "a", rows)
    _write_run(tmp_path, "ppo", "b", rows)  # same experiment.json as a
    _write_run(tmp_path, "ppo", "c", rows, seed=7)
    _write_run(tmp_path, "ppo", "d", rows, total=50)
    _write_run(tmp_path, "ppo", "e", rows, policy=False)
    d = _write_run(tmp_path, "sac", "a", rows)
    (d / "metrics.jsonl").write_text((d / "metrics.jsonl").read_text() + '{"update": 3, "en')
    groups = runs.discover(tmp_path)
    ppo = groups["ppo"]
    assert [r.run_id for r in ppo.used] == ["b", "c"]
    why = dict(ppo.skipped)
    assert "same experiment" in why["a"] and "budget" in why["d"] and "unfinished" in why["e"]
    assert len(groups["sac"].used[0].rows) == 2  # a last line cut short by a kill is dropped
    cs = ppo.curves("success")
    assert cs.per_seed and cs.y.shape == (4, 2) and cs.y[:, 1].tolist() == [1, 0, 1, 0]
    assert np.isnan(cs.y[:, 0]).all()  # the first update ended no episode
    ret = ppo.curves("episode_return")
    assert not ret.per_seed and ret.y.shape == (2, 2) and np.isnan(ret.y[0, 0])


def test_diverged_seeds_are_named_with_the_env_steps_where_their_losses_turned(tmp_path):
    nan, inf = float("nan"), float("inf")
    rows = [{"update": 1, "env_steps": 800, "critic_loss_per_seed": [0.1, 0.2, 0.3],
             "actor_loss_per_seed": [1.0, 1.0, 1.0], "success_per_seed": [0, 0, 0]},
            {"update": 2, "env_steps": 1600, "critic_loss_per_seed": [0.1, nan, 0.3],
             "actor_loss_per_seed": [1.0, nan, 1.0], "success_per_seed": [0, 0, 0]},
            {"update": 3, "env_steps": 2400, "critic_loss_per_seed": [0.1, nan, 0.3],
             "actor_loss_per_seed": [1.0, nan, -inf], "success_per_seed": [0, 0, 0]}]
    _write_run(tmp_path, "em_td3", "done", rows, total=2400, seeds=3)
    _write_run(tmp_path, "em_sac", "cut", rows, total=400_000, seeds=3, policy=False)
    _write_run(tmp_path, "td3", "fine", rows[:1], total=800, seeds=3)
    groups = runs.discover(tmp_path)
    (done,) = groups["em_td3"].used
    assert done.diverged() == {1: 1600, 2: 2400} and groups["td3"].used[0].diverged() == {}
    assert done.diverged_text() == ("seeds 1, 2 diverged (non-finite losses from 1,600, 2,400 "
                                    "env steps)")
    assert dict(groups["em_sac"].skipped)["cut"] == (
        "unfinished (no policy/ yet; 2,400 of 400,000 env steps; seeds 1, 2 diverged "
        "(non-finite losses from 1,600, 2,400 env steps))")
    from textile_mjx.report import page

    text = page.coverage_markdown(groups, ["td3", "em_td3", "em_sac"])
    assert "- em_td3/done: seeds 1, 2 diverged (non-finite losses from 1,600, 2,400" in text
    assert "td3/fine:" not in text and "- em_sac/cut: unfinished (no policy/ yet; 2,400" in text


def test_runs_on_different_step_grids_are_interpolated_onto_their_overlap(tmp_path):
    def rows(steps, values):
        return [{"update": i + 1, "env_steps": x, "episodes": 1.0, "success_per_seed": [v, v]}
                for i, (x, v) in enumerate(zip(steps, values, strict=True))]

    _write_run(tmp_path, "td3", "a", rows([100, 200, 300], [0.0, 0.5, 1.0]))
    _write_run(tmp_path, "td3", "b", rows([150, 250], [0.2, 0.4]), seed=1)
    cs = runs.discover(tmp_path)["td3"].curves("success")
    assert cs.x.tolist() == [150, 200, 250] and cs.runs == ("td3/a", "td3/b")
    np.testing.assert_allclose(cs.y[0], [0.25, 0.5, 0.75])
    np.testing.assert_allclose(cs.y[2], [0.2, 0.3, 0.4])


def test_bad_inputs_raise_named_errors(tmp_path, capsys):
    with pytest.raises(runs.NoRunsError, match="no runs directory"):
        runs.discover(tmp_path / "nope")
    with pytest.raises(runs.NoRunsError, match="no training runs"):
        runs.discover(tmp_path)
    assert cli.main(["report", "--runs-dir", str(tmp_path), "--out", str(tmp_path / "o")]) == 1
    assert "no training runs" in capsys.readouterr().err
    assert cli.main(["report", "--runs-dir", str(tmp_path), "--episodes", "0"]) == 1
    assert "--episodes" in capsys.readouterr().err
    d = _write_run(tmp_path, "ppo", "a", [{"update": 1, "env_steps": 1}])
    (d / "metrics.jsonl").write_text('{"update": 1}\n{"update": 2, "env_steps": 2}\n')
    with pytest.raises(runs.RunFormatError, match="env_steps"):
        runs.discover(tmp_path)
    (d / "metrics.jsonl").write_text('not json\n{"update": 2, "env_steps": 2}\n')
    with pytest.raises(runs.RunFormatError, match="not JSON"):
        runs.discover(tmp_path)
    (d / "metrics.jsonl").write_text('{"update": 2, "env_steps": 2}\n')
    (d / "eval.json").write_text(json.dumps({"seeds": [{"seed_index": 0, "metrics": {}}]}))
    with pytest.raises(runs.RunFormatError, match="episodes"):
        runs.discover(tmp_path)


# ----------------------------------------------------------------------------- whole reports
def _synthetic_eval(name: str, rng, seeds: int = 3, episodes: int = 3, longer: float = 0.0):
    """An ``eval.json`` in :mod:`textile_mjx.evaluate`'s schema with straight-ish paths."""
    from textile_mjx import scene

    task = scene.load_scene().task
    out = []
    for s in range(seeds):
        eps = []
        for e in range(episodes):
            t = np.linspace(0.0, 1.0, 20)[:, None]
            tcp = (1 - t) * task.A + t * task.B + rng.normal(0, 0.005, (20, 3))
            q = task.home_qpos + np.cumsum(rng.normal(0.01, 0.01, (20, 6)), axis=0)
            eps.append({"episode": e, "success": e != 1, "steps": 19, "target": task.B.tolist(),
                        "spool_pos": (task.B - task.spool_to_B).tolist(), "q": q.tolist(),
                        "tcp": tcp.tolist()})
        m = {"success": 2 / 3, "collision": 0.0, "timeout": 1 / 3,
             "path_length_success": 0.8 + longer + 0.01 * s, "steps_success": 19.0,
             "f1_success": 1.0 + 0.1 * s, "f2_success": 2.0, "f3_success": 0.1,
             "f4_success": 3.0, "joint_speed_success": 0.5, "stability_success": 0.2,
             "min_clearance_success": 0.05 + longer, "joint_speed_mean": [0.1] * 6}
        out.append({"seed_index": s, "metrics": m, "episodes": eps})
    return {"schema": 1, "experiment": name, "episodes": episodes, "seeds": out,
            "aggregate": {}, "native": {"checked": False, "disagreements": []}}


def _synthetic_baselines(rng, episodes: int = 4) -> dict:
    """A ``baselines.json`` in :mod:`textile_mjx.baselines.compare`'s schema."""
    from textile_mjx import scene

    task = scene.load_scene().task
    planners = {}
    for name, wins in (("straight_line", 0), ("rrt_connect", 3)):
        eps = []
        for e in range(episodes):
            t = np.linspace(0.0, 1.0, 10)[:, None]
            tcp = (1 - t) * task.A + t * task.B + rng.normal(0, 0.005, (10, 3))
            eps.append({"episode": e, "success": e < wins, "collision": e >= wins and not wins,
                        "steps": 9, "target": task.B.tolist(),
                        "spool_pos": (task.B - task.spool_to_B).tolist(), "tcp": tcp.tolist()})
        m = {"success": wins / episodes, "collision": 0.0 if wins else 1.0,
             "native_collision": 0.0, "path_length_success": 1.2 if wins else None}
        planners[name] = {"metrics": m, "episodes": eps, "seconds_per_query": 0.0125,
                          "compile_seconds": 0.0, "settings": {},
                          "native": {"checked": True, "count": 0}}
    return {"schema": 1, "env": "reach_em", "episodes": episodes, "eval_seed": 0,
            "created": "2026-12-17T00:00:00+00:00", "planners": planners,
            "machine": {"processor": "x86_64", "devices": ["cpu"], "jax": "0"},
            "policies": {"em_sac": {"run_dir": "r1", "seconds_per_query": 0.003,
                                    "compile_seconds": 1.0}}}


def _synthetic_robustness() -> dict:
    """A ``robustness.json`` in :func:`textile_mjx.evaluate.robustness.sweep_runs`' schema:
    EM-SAC with two seeds (pooled per level), SAC with one."""
    def rec(name, level, n, success, collision, d):
        return {"perturbation": name, "level": level, "episodes": n, "success": success,
                "success_ci95": [0, 1], "collision": collision, "collision_ci95": [0, 1],
                "timeout": 1 - success - collision, "min_clearance_mean": d,
                "min_clearance_min": d - 0.01}

    def records(s):
        return [rec("observation", 0.0, 10, 1.0, 0.0, 0.07), rec("observation", 0.01, 10, s, 0.1,
                                                                  0.06),
                rec("obstacles", 0.05, 20, s, 0.2, 0.03)]

    return {"schema": 1, "episodes": 10, "draws": 2, "seed": 0, "levels": {},
            "displaced": ["beam_*"], "policies": [
                {"run": "runs/em_sac/r1", "experiment": "em_sac", "seed_index": 0,
                 "records": records(0.8)},
                {"run": "runs/em_sac/r1", "experiment": "em_sac", "seed_index": 1,
                 "records": records(0.6)},
                {"run": "runs/sac/r1", "experiment": "sac", "seed_index": 0,
                 "records": records(0.5)}]}


def test_robustness_section_pools_seeds_and_rejects_bad_files(tmp_path):
    from textile_mjx.report import robustness
    from textile_mjx.report.runs import RunFormatError

    md = robustness.robustness_markdown(_synthetic_robustness())
    # EM-SAC at 10 mm: (8 + 6) / 20 = 0.70, Wilson 95% [0.48, 0.85]; SAC: 5 / 10
    assert "| EM-SAC | 10 | 0.70 [0.48, 0.85] | 0.10 | 0.060 (0.050) |" in md
    assert "| SAC | 10 | 0.50 [0.24, 0.76] | 0.10 | 0.060 (0.050) |" in md
    assert "| EM-SAC | 50 | 0.70 [0.55, 0.82] | 0.20 | 0.030 (0.020) |" in md
    fig = robustness.fig16_robustness(_synthetic_robustness(), tmp_path)
    assert fig.path.stat().st_size > 0 and "Figure 16" in fig.caption
    assert robustness.load(tmp_path / "none.json") is None
    (tmp_path / "bad.json").write_text('{"schema": 2, "policies": []}')
    with pytest.raises(RunFormatError, match="schema"):
        robustness.load(tmp_path / "bad.json")


def test_report_from_run_files_draws_every_figure_and_states_what_is_missing(tmp_path):
    rng = np.random.default_rng(1)
    for name in ("sac", "ea_sac", "em_sac", "ddpg", "em_ddpg"):
        rows = []
        for u in range(1, 41):
            succ = [min(1.0, max(0.0, (u - 10 - 3 * s) / 15)) for s in range(3)]
            row = {"update": u, "env_steps": 100 * u, "episodes": 3.0, "success": np.mean(succ),
                   "success_per_seed": succ, "episode_return": float(u)}
            if u % 5 == 0:
                row["eval/stability"] = 0.3 - 0.005 * u
            rows.append(row)
        d = _write_run(tmp_path / "runs", name, "r1", rows, total=4000, seeds=3)
        (d / "eval.json").write_text(json.dumps(
            _synthetic_eval(name, rng, longer=0.3 if name.startswith("em") else 0.0)))
        if name == "em_sac":  # run.track_best: the kept policies' held-out evaluation
            (d / "selection.json").write_text(json.dumps({
                "judged": "last", "env_steps_per_seed": [100, 300, 200],
                "held_out": {"success": [1.0, 0.0, 1.0]}}))
    out = tmp_path / "report"
    assert cli.main(["report", "--runs-dir", str(tmp_path / "runs"), "--out", str(out)]) == 0
    assert not (out / "baselines.md").exists()
    assert "*No baselines.json in the runs directory" in (out / "index.md").read_text()
    (tmp_path / "runs" / "baselines.json").write_text(json.dumps(_synthetic_baselines(rng)))
    (tmp_path / "runs" / "robustness.json").write_text(json.dumps(_synthetic_robustness()))
    assert cli.main(["report", "--runs-dir", str(tmp_path / "runs"), "--out", str(out)]) == 0
    for f in ("fig10_training_curves.png", "fig11_stability.png", "fig12_radar.png",
              "fig13_paths.png", "fig14_joint_angles.png", "metrics.md", "metrics.csv",
              "claims.md", "index.md", "baselines.md", "fig15_baseline_paths.png",
              "robustness.md", "fig16_robustness.png"):
        assert (out / f).stat().st_size > 0, f
    base = (out / "baselines.md").read_text()
    # 3 of 4 successes: Wilson 95% interval [0.30, 0.95]; 12.5 ms per query
    assert "| RRT-Connect (OMPL) | 0.75 [0.30, 0.95] | 0 |" in base and "| 12.5 |" in base
    assert "| straight-line IK | 0 [0.00, 0.49] | 1 |" in base
    row = next(line for line in base.splitlines() if line.startswith("| EM-SAC (policy)"))
    assert "0.667 ± 0 (n=3)" in row and row.endswith("| 3 |")  # 3 ms per query, from "policies"
    # where the policies lose: RRT-Connect's success (3 of 4) beats the seeds' 2/3; its path
    # (1.2 m) is longer than EM-SAC's (1.11 m) and slower per query (12.5 ms against 3 ms)
    assert ("- **EM-SAC** (policy): success, 0.667: RRT-Connect (OMPL) 0.75; it trained for "
            "12,000 env steps (3 seeds) before its first query.") in base
    # a faster planner is named with its success rate where that is below the policy's
    slow = _synthetic_baselines(rng)
    slow["policies"]["em_sac"]["seconds_per_query"] = 0.02
    from textile_mjx.report import baselines

    line = next(x for x in baselines.where_policies_lose(slow, runs.discover(tmp_path / "runs"))
                if x.startswith("- **EM-SAC**"))
    assert ("time per query [ms], 20: straight-line IK 12.5 (success 0), RRT-Connect (OMPL) "
            "12.5;") in line
    # what ran beside the planners, when something did, closes the caption's measuring sentence
    assert "; the planners ran" not in base
    slow["beside"] = "the planners ran while 12 experiment(s) trained on the same machine"
    shared = baselines.comparison_markdown(slow, runs.discover(tmp_path / "runs"))
    assert "; the planners ran while 12 experiment(s) trained on the same machine." in shared
    page = (out / "index.md").read_text()
    assert "![Figure 15 (beyond the paper): baselines against EM-SAC](fig15_baseline_paths.png)" \
        in page
    assert "![Figure 13: final paths among the obstacles](fig13_paths.png)" in page
    assert "(fig16_robustness.png)" in page and "| EM-SAC | 10 | 0.70 [0.48, 0.85] |" in page
    assert "| PPO | **missing** (no runs) |" in page
    assert "| EM-SAC | evaluated | r1 | 3 | 4,000 | 3 |" in page
    assert "EM-SAC: 3 seed(s), 4,000 env steps/seed (runs em_sac/r1)" in page
    claims_md = (out / "claims.md").read_text()
    assert "| C19-sac |" in claims_md and "| C18-ddpg |" in claims_md
    row = next(line for line in claims_md.splitlines() if line.startswith("| C19-sac |"))
    assert "**reproduced**" in row and "EM-SAC 1.11" in row  # 0.8 + 0.3 + 0.01 * mean(s)
    row = next(line for line in claims_md.splitlines() if line.startswith("| C3 |"))
    assert "| inconclusive (not enough runs) |" in row and "ppo" in row
    metrics_md = (out / "metrics.md").read_text()
    # the kept policy beside the judged one: success 2/3 on every seed against 1, 0, 1 kept
    # (t_{0.975, 2} 0.577 / sqrt 3 = 1.43); the other runs have no selection.json
    kept = next(x for x in metrics_md.splitlines() if x.startswith("| EM-SAC | last"))
    half = sp_stats.t.ppf(0.975, 2) * np.std([1, 0, 1], ddof=1) / np.sqrt(3)
    assert kept == (f"| EM-SAC | last | 3 | 0.667 ± 0 (n=3) | 0.667 ± {half:.2g} (n=3) | "
                    f"+0.000 [{-half:+.3f}, {half:+.3f}] | 200 [100, 300] |")
    assert "| SAC | last" not in metrics_md
    # one tally line per protocol, summing to the claim rows; ours unless told otherwise
    tally = re.search(r"^Tally \(ours\): reproduced: (\d+), contradicted: (\d+), "
                      r"equivalent: (\d+), inconclusive: (\d+)$", claims_md, re.M)
    assert tally and sum(map(int, tally.groups())) == len(claims.CLAIMS)
    assert "Tally (paper protocol)" not in claims_md
    # the aggregate statistics (rliable): every seed scores 2/3, so IQM 0.667 and P = 0.5
    assert "## Aggregate statistics of the held-out success rate (rliable)" in metrics_md
    assert "| EM-SAC | 3 | 0.667 [0.667, 0.667] |" in metrics_md
    assert "| EA-SAC > SAC | 0.5 [0.5, 0.5] | 3, 3 |" in metrics_md
    assert "(fig19_aggregate.png)" in page and (out / "fig19_aggregate.png").stat().st_size > 0
    # the paper protocol's report with ours beside it: both tallies, one row per claim
    both = tmp_path / "both"
    assert cli.main(["report", "--runs-dir", str(tmp_path / "runs"), "--out", str(both),
                     "--protocol", "paper", "--beside", f"ours={tmp_path / 'runs'}"]) == 0
    text = (both / "claims.md").read_text()
    assert "| id | claim (Section 6.3) | paper protocol: verdict | paper protocol: stability | " \
           "ours: verdict | ours: stability |" in text
    lines = [x for x in text.splitlines() if x.startswith("Tally (")]
    assert [x.split(")")[0] for x in lines] == ["Tally (paper protocol", "Tally (ours",
                                                 "Tally (paper protocol"]
    assert len({x.split(": ", 1)[1] for x in lines}) == 1  # the same runs: the same verdicts
    side = [x for x in text.split("### Paper protocol, row by row")[0].splitlines()
            if x.startswith("| C")]
    assert len(side) == len(claims.CLAIMS)
    assert cli.main(["report", "--runs-dir", str(tmp_path / "runs"), "--out", str(both),
                     "--beside", "ours"]) == 1
    assert cli.main(["report", "--runs-dir", str(tmp_path / "runs"), "--out", str(both),
                     "--beside", f"paper={tmp_path / 'nowhere'}"]) == 1
    with pytest.raises(ValueError, match="its own protocol|own protocol"):
        build_report(tmp_path / "runs", both, beside={"ours": tmp_path / "runs"},
                     log=lambda *_: None)
    with pytest.raises(ValueError, match="unknown protocol 'sb3'"):
        build_report(tmp_path / "runs", both, protocol="sb3", log=lambda *_: None)
    csv_rows = list(csv.DictReader(io.StringIO((out / "metrics.csv").read_text())))
    f1 = next(r for r in csv_rows if (r["experiment"], r["metric"]) == ("ddpg", "f1_success"))
    assert float(f1["mean"]) == pytest.approx(1.1) and f1["n_seeds"] == "3"
    assert not any(r["metric"] == "joint_speed_mean" for r in csv_rows)  # per-joint lists
    # runs without eval.json and a policy that evaluate_run cannot load: a named error
    _write_run(tmp_path / "runs", "td3", "r1", rows, total=4000)
    with pytest.raises(runs.ReportError, match="td3/r1"):
        build_report(tmp_path / "runs", out, episodes=2, log=lambda *_: None)


_ALL_FIGURES = ("fig10_training_curves.png", "fig11_stability.png", "fig12_radar.png",
                "fig13_paths.png", "fig14_joint_angles.png")


@pytest.mark.parametrize("algo, train_evals, figures", [
    # PPO without evaluations during training: Figure 11 has no curve, Figures 13-14 compare
    # other algorithms; the page must say so (the fast case of the default suite)
    ("ppo", 0, ("fig10_training_curves.png", "fig12_radar.png")),
    pytest.param("sac", 2, _ALL_FIGURES, marks=pytest.mark.slow),
])
def test_report_from_a_tiny_cpu_training_run(tmp_path, algo, train_evals, figures):
    """Train (2 updates, 2 seeds), evaluate on 2 held-out spools, build: the real pipeline."""
    from test_train import _tiny  # the tiny-run sizes of the runner's tests

    from textile_mjx import train

    exp = _tiny(algo, updates=2, eval_episodes=train_evals, eval_every=1)
    result = train.run(exp, runs_dir=tmp_path / "runs", progress=False, log=lambda *_: None)
    label = f"{algo}/{result.run_dir.name}"
    rep = build_report(tmp_path / "runs", tmp_path / "report", episodes=2, log=lambda *_: None)
    assert rep.evaluated_now == [label]
    out = rep.out
    for f in ("index.md", "metrics.md", "metrics.csv", "claims.md") + figures:
        assert (out / f).stat().st_size > 0, f
    page = (out / "index.md").read_text()
    for f in set(_ALL_FIGURES) - set(figures):
        assert not (out / f).exists() and f"({f})" not in page
    if "fig11_stability.png" not in figures:
        assert "*Not drawn: no finished runs with evaluations during training" in page
    ev = json.loads((result.run_dir / "eval.json").read_text())
    assert ev["episodes"] == 2 and len(ev["seeds"]) == 2
    csv_rows = {r["metric"]: r for r in csv.DictReader(io.StringIO(
        (out / "metrics.csv").read_text())) if r["experiment"] == algo}
    for metric in ("success", "path_length", "f3", "stability"):
        per_seed = [s["metrics"][metric] for s in ev["seeds"]]
        assert float(csv_rows[metric]["mean"]) == pytest.approx(np.mean(per_seed))
        # the report's interval against evaluate.py's own (t over seeds)
        assert float(csv_rows[metric]["ci95_half"]) == pytest.approx(
            ev["aggregate"][metric]["ci95"], abs=1e-12)
        assert csv_rows[metric]["n_seeds"] == "2" and csv_rows[metric]["runs"] == label
    name, steps = tables.display(algo), f"{result.env_steps:,}"
    assert f"| {name} | evaluated | {result.run_dir.name} | 2 | {steps} | 2 |" in page
    assert f"{name}: 2 seed(s), {steps} env steps/seed (runs {label})" in page
    assert f"| EA-{name} | **missing** (no runs) |" in page
    success = stats.mean_ci([s["metrics"]["success"] for s in ev["seeds"]]).fmt()
    assert f"| {name} | 2 | {steps} | 2 | {success} |" in page
    row = next(line for line in (out / "claims.md").read_text().splitlines()
               if line.startswith(f"| C12-{algo} |"))
    assert "not enough runs" in row and f"ea_{algo}" in row


def _layout_episode(e: int, success: bool, collision: bool, native_collision: bool) -> dict:
    from textile_mjx import scene

    task = scene.load_scene().task
    t = np.linspace(0.0, 1.0, 12)[:, None]
    lay = {"center": [[0.6 + 0.1 * e, -1.0, 0.85], [0.9, -0.8, 0.9], [0.0, 0.0, -10.0]],
           "half": [[0.05, 0.05, 0.1], [0.08, 0.04, 0.15], [0.01, 0.01, 0.01]],
           "yaw": [0.3, 1.0, 0.0], "active": [True, True, False]}
    return {"episode": e, "success": success, "collision": collision, "steps": 11,
            "target": task.B.tolist(), "spool_pos": (task.B - task.spool_to_B).tolist(),
            "tcp": ((1 - t) * task.A + t * task.B).tolist(),
            "q": (task.home_qpos + 0.01 * np.arange(12)[:, None]).tolist(),
            "native": {"collision": native_collision, "configs": 20}, "layout": lay}


def test_the_layouts_section_checks_the_targets_and_draws_the_held_out_layouts(tmp_path):
    from textile_mjx.report import layouts

    runs_dir = tmp_path / "runs"
    d = runs_dir / "layout_em_sac" / "r1"
    d.mkdir(parents=True)
    (d / "experiment.json").write_text(json.dumps({
        "name": "layout_em_sac", "env_overrides": {"layout_max_boxes": 3},
        "run": {"seeds": 2, "total_steps": 200, "seed": 0}}))
    rows = [{"update": u, "env_steps": 100 * u, "episodes": 1.0, "success": 0.5,
             "wall_s": 250.0 * u} for u in (1, 2)]
    (d / "metrics.jsonl").write_text("".join(json.dumps(r) + "\n" for r in rows))
    (d / "policy").mkdir()
    # seed 0: 4 of 4 reach B, but one touches a box on the way in (success and collision)
    # and one only in the native replay; seed 1: all 4 clean -> collision-free 0.5 and 1.0
    flags = [[(True, False, False), (True, True, False), (True, False, True), (True, False, False)],
             [(True, False, False)] * 4]
    seeds = [{"seed_index": s, "metrics": {"success": 1.0, "collision": 0.25 * (1 - s)},
              "episodes": [_layout_episode(e, *f) for e, f in enumerate(fl)]}
             for s, fl in enumerate(flags)]
    (d / "eval.json").write_text(json.dumps({
        "schema": 1, "experiment": "layout_em_sac", "episodes": 4, "seeds": seeds,
        "aggregate": {}, "native": {"checked": True, "count": 1, "configs": 160,
                                    "disagreements": [{}]}}))
    rng = np.random.default_rng(2)
    bl = _synthetic_baselines(rng)
    assert cli.main(["report", "--runs-dir", str(runs_dir), "--out", str(tmp_path / "a")]) == 0
    md = (tmp_path / "a" / "layouts.md").read_text()
    assert ("- **LAYOUT-EM-SAC** (2 seeds, 4 held-out layouts each): collision-free success "
            "0.75 ± 3.2 (n=2), target >= 0.95: **not met**.") in md
    assert "160 configurations, 1 episode(s) where it disagrees" in md and "**not met**" in md
    assert "Training 500 s wall time" in md and "target <= 600 s: **met**" in md
    assert "No layout_baselines.json in the runs directory" in md
    assert (tmp_path / "a" / "fig18_layouts.png").stat().st_size > 0
    # the planners' file of the paper's cell is not one of layouts: a named error
    (runs_dir / "layout_baselines.json").write_text(json.dumps(bl))
    with pytest.raises(runs.RunFormatError, match="no layout"):
        layouts.load(runs_dir / "layout_baselines.json")
    for rec in bl["planners"].values():
        for i, ep in enumerate(rec["episodes"]):
            ep["layout"] = _layout_episode(i, True, False, False)["layout"]
    bl["policies"] = {"layout_em_sac": {"run_dir": "r1", "seconds_per_query": 1e-4,
                                        "compile_seconds": 1.0}}
    (runs_dir / "layout_baselines.json").write_text(json.dumps(bl))
    assert cli.main(["report", "--runs-dir", str(runs_dir), "--out", str(tmp_path / "b")]) == 0
    md = (tmp_path / "b" / "layouts.md").read_text()
    # RRT-Connect's 12.5 ms per query against the policy's 0.1 ms
    assert "Time per query 0.1 ms against RRT-Connect's 12.5 ms: 125x" in md
    assert "| RRT-Connect (OMPL) | 0.75 [0.30, 0.95] |" in md and "(spool, layout) pairs" in md
    assert "| LAYOUT-EM-SAC (policy) |" in md
    page = (tmp_path / "b" / "index.md").read_text()
    assert "## Layouts: one policy for cells it has never seen" in page
    assert "(fig18_layouts.png)" in page and "Time per query 0.1 ms" in page
