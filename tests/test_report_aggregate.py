"""The rliable aggregate statistics against hand-computed references, their determinism, the
markdown section and Figure 19 from synthetic runs."""

from __future__ import annotations

import itertools
from pathlib import Path

import numpy as np
import pytest
from scipy import stats as sp_stats

from textile_mjx.report import aggregate, aggregate_figure
from textile_mjx.report.runs import ExperimentRuns, Run
from textile_mjx.report.tables import display

REPS = 300  # bootstrap resamples in the tests (the report uses 2,000)


# ----------------------------------------------------------------------------- synthetic runs
def _run(name: str, success: list[float] | None, curves: list[list[float]] | None = None,
         steps: tuple[int, ...] = (1000, 2000, 3000, 4000)) -> Run:
    """A run of ``name``: held-out ``success`` per seed (None: not evaluated) and, per seed, its
    ``eval/success`` at ``steps``."""
    n = len(success) if success is not None else len(curves or [[0.0]])
    spec = {"name": name, "algorithm": name.split("_")[-1], "env": "reach",
            "run": {"seeds": n, "total_steps": steps[-1], "seed": 0}}
    ev = None
    if success is not None:
        ev = {"experiment": name, "episodes": 1, "seeds": [
            {"seed_index": i, "metrics": {"success": s}, "episodes": []}
            for i, s in enumerate(success)]}
    rows = []
    for t, step in enumerate(steps):
        row = {"update": t + 1, "env_steps": step, "episodes": 1.0}
        if curves is not None:
            per_seed = [c[t] for c in curves]
            row.update({"eval/success": float(np.mean(per_seed)),
                        "eval/success_per_seed": per_seed})
        rows.append(row)
    return Run(name, "r0", Path("/nonexistent") / name / "r0", spec, rows, ev)


def _groups(*runs: Run) -> dict[str, ExperimentRuns]:
    out: dict[str, ExperimentRuns] = {}
    for r in runs:
        out.setdefault(r.experiment, ExperimentRuns(r.experiment, [], [])).used.append(r)
    return out


def _full_groups(seed: int = 0, seeds: int = 5) -> dict[str, ExperimentRuns]:
    rng = np.random.default_rng(seed)
    runs = []
    for name in aggregate.ORDER:
        level = 0.3 + 0.4 * rng.random()
        final = np.clip(level + 0.15 * rng.standard_normal(seeds), 0, 1)
        curves = [list(np.clip(np.linspace(0.0, f, 4) + 0.05 * rng.standard_normal(4), 0, 1))
                  for f in final]
        runs.append(_run(name, list(final), curves))
    return _groups(*runs)


# ----------------------------------------------------------------------------- estimators
@pytest.mark.parametrize("n", [4, 8, 12, 20])
def test_iqm_is_the_25_percent_trimmed_mean(n):
    x = np.random.default_rng(n).normal(size=n) ** 3  # heavy tails: trimming matters
    ref = sp_stats.trim_mean(x, 0.25)
    by_hand = np.mean(np.sort(x)[n // 4: n - n // 4])  # the middle half
    e = aggregate.iqm_estimate(x, reps=REPS)
    assert e.point == pytest.approx(ref, rel=1e-12) and e.point == pytest.approx(by_hand)
    assert e.lo <= e.point <= e.hi
    assert np.min(x) <= e.lo and e.hi <= np.max(x)


def test_iqm_leaves_out_non_finite_values_and_needs_one():
    x = [1.0, 2.0, np.nan, 3.0, 4.0, np.inf]
    assert aggregate.iqm_estimate(x, reps=REPS).point == pytest.approx(2.5)
    one = aggregate.iqm_estimate([0.7], reps=REPS)
    assert (one.point, one.lo, one.hi) == (0.7, 0.7, 0.7)
    with pytest.raises(ValueError, match="finite"):
        aggregate.iqm_estimate([np.nan])


def _p_by_hand(x, y) -> float:
    pairs = list(itertools.product(x, y))
    return sum((a > b) + 0.5 * (a == b) for a, b in pairs) / len(pairs)


@pytest.mark.parametrize("x, y", [
    ([0.2, 0.5, 0.5, 0.9], [0.1, 0.5, 0.6]),
    ([1.0, 1.0, 0.0], [1.0, 0.0, 0.0, 0.0, 1.0]),  # many ties, as success rates have
    ([0.3, 0.4], [0.8, 0.9, 0.95]),  # X always worse: 0
    ([0.5, 0.5, 0.5], [0.5, 0.5, 0.5]),  # identical: 0.5
])
def test_probability_of_improvement_counts_pairs_with_ties_half(x, y):
    e = aggregate.improvement(x, y, reps=REPS)
    assert e.point == pytest.approx(_p_by_hand(x, y), abs=1e-12)
    assert 0.0 <= e.lo <= e.point <= e.hi <= 1.0


def test_estimates_are_deterministic_and_leave_the_global_rng_alone():
    x, y = [0.1, 0.4, 0.45, 0.8, 0.9], [0.2, 0.3, 0.5, 0.55]
    np.random.seed(123)  # noqa: NPY002
    before = np.random.get_state()[1].copy()  # noqa: NPY002
    a = aggregate.iqm_estimate(x, reps=REPS, seed=3), aggregate.improvement(x, y, REPS, 3)
    b = aggregate.iqm_estimate(x, reps=REPS, seed=3), aggregate.improvement(x, y, REPS, 3)
    assert a == b
    assert np.array_equal(np.random.get_state()[1], before)  # noqa: NPY002
    other = aggregate.iqm_estimate(x, reps=REPS, seed=4)
    assert other.point == a[0].point and (other.lo, other.hi) != (a[0].lo, a[0].hi)


# ----------------------------------------------------------------------------- tables
def test_tables_from_runs_match_the_estimators_and_list_missing_pairs():
    groups = _groups(_run("ppo", [0.1, 0.2, 0.3, 0.9]), _run("ea_ppo", [0.5, 0.6, 0.7, 0.8]),
                     _run("em_ppo", None, [[0.0] * 4]), _run("sac", [0.4, np.nan, 0.6]))
    rows = aggregate.iqm_table(groups, reps=REPS)
    assert [r.experiment for r in rows] == ["ppo", "ea_ppo", "sac"]
    ppo = rows[0]
    assert ppo.n == 4 and ppo.iqm.point == pytest.approx(0.25)
    assert ppo.mean == pytest.approx(0.375) and ppo.median == pytest.approx(0.25)
    assert rows[2].n == 2  # the NaN seed is left out
    assert ppo.iqm == aggregate.iqm_estimate([0.1, 0.2, 0.3, 0.9], reps=REPS)

    table = aggregate.improvement_table(groups, reps=REPS)
    assert [(r.x, r.y) for r in table.rows] == [("ea_ppo", "ppo")]
    r = table.rows[0]
    assert (r.n_x, r.n_y) == (4, 4)
    assert r.p.point == pytest.approx(_p_by_hand([0.5, 0.6, 0.7, 0.8], [0.1, 0.2, 0.3, 0.9]))
    skipped = {(x, y): why for x, y, why in table.skipped}
    assert "EM-PPO" in skipped[("em_ppo", "ppo")]
    assert "EA-SAC" in skipped[("ea_sac", "sac")]
    assert set(skipped) == set(aggregate.PAIRS) - {("ea_ppo", "ppo")}


def test_markdown_lists_every_experiment_and_says_what_the_numbers_are():
    groups = _full_groups()
    text = aggregate.markdown(groups, reps=REPS)
    for name in aggregate.ORDER:
        assert f"| {display(name)} | 5 |" in text
    for x, y in aggregate.PAIRS:
        assert f"| {display(x)} > {display(y)} |" in text
    assert "middle 50%" in text and "0.5 means no difference" in text
    assert "Agarwal et al." in text and "bootstrap" in text
    assert text == aggregate.markdown(groups, reps=REPS)  # deterministic
    empty = aggregate.markdown(_groups(_run("ppo", None, [[0.0] * 4])), reps=REPS)
    assert "No evaluated runs" in empty


# ----------------------------------------------------------------------------- curves, figure
def test_performance_profiles_and_efficiency_curves():
    groups = _groups(_run("ppo", [0.0, 0.5, 1.0, 1.0]), _run("sac", [0.2, 0.6]),
                     _run("ea_ppo", [0.9, 0.95], [[0.0, 0.2, 0.6, 0.9], [0.1, 0.3, 0.7, 0.95]]))
    profiles = aggregate.performance_profiles(groups, tau=[0.0, 0.4, 0.9], reps=REPS)
    assert [p.version for p in profiles] == ["base", "EA"]
    base = profiles[0]
    pooled = np.array([0.0, 0.5, 1.0, 1.0, 0.2, 0.6])
    assert base.n == 6 and base.experiments == ("ppo", "sac")
    assert base.fraction.tolist() == pytest.approx([np.mean(pooled > t) for t in (0, 0.4, 0.9)])
    assert np.all(base.lo <= base.fraction) and np.all(base.fraction <= base.hi)

    (curve,) = aggregate.efficiency_curves(groups, points=4, reps=REPS)
    assert curve.experiment == "ea_ppo" and curve.n == 2 and curve.per_seed
    assert curve.x.tolist() == [1000, 2000, 3000, 4000]
    assert curve.iqm == pytest.approx([0.05, 0.25, 0.65, 0.925])  # 2 seeds: their mean
    assert np.all(curve.lo <= curve.iqm + 1e-12) and np.all(curve.iqm <= curve.hi + 1e-12)


def test_figure_is_written_from_runs_and_none_without_evaluated_runs(tmp_path):
    groups = _full_groups()
    out = aggregate_figure.fig_aggregate(groups, tmp_path, reps=REPS)
    assert out is not None and out.path == tmp_path / "fig19_aggregate.png"
    assert out.path.stat().st_size > 10_000
    assert "EA-TD3" in out.caption and "Agarwal" in out.caption
    partial = aggregate_figure.fig_aggregate(_groups(_run("ppo", [0.2, 0.4])), tmp_path,
                                             reps=REPS)
    assert partial is not None and "EA-PPO vs PPO" in partial.caption
    assert aggregate_figure.fig_aggregate(_groups(_run("ppo", None, [[0.1] * 4])),
                                          tmp_path) is None
    assert aggregate_figure.fig_aggregate({}, tmp_path) is None
