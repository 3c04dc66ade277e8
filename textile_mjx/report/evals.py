"""The held-out evaluation of the runs (``eval.json``) as the report uses it: values per seed,
a derived joint-jitter metric, and the episodes whose paths Figures 13 and 14 draw.

Per seed, ``eval.json`` holds the means over its held-out episodes (``seeds[i].metrics``) and
the episodes themselves with their joint path ``q`` ``(T, 6)`` [rad] and TCP path ``(T, 3)``
[m]. The report adds ``q_jitter``: the mean over episodes, steps and joints of
``|q_{t+1} - 2 q_t + q_{t-1}|`` [rad], the size of the second difference of the joint path
(zero on a path that moves every joint at a constant rate; it grows with stop-and-go and
back-and-forth motion), and ``q_jitter_success`` over the successful episodes only (absent for
a seed without a success), following ``eval.json``'s ``<name>_success`` convention. Seeds of all
the runs an experiment uses are pooled.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np

from textile_mjx.report.runs import ExperimentRuns, Run, RunFormatError

__all__ = [
    "PathEpisode",
    "evaluate_missing",
    "joint_path",
    "joint_jitter",
    "metric_names",
    "pick_episodes",
    "seed_metrics",
    "spool_of",
    "target_of",
    "tcp_path",
    "values",
]


def _path(ep: dict, key: str, width: int) -> np.ndarray | None:
    raw = ep.get(key)
    if raw is None:
        return None
    arr = np.asarray(raw, dtype=np.float64)
    if arr.ndim != 2 or arr.shape[1] != width:
        raise RunFormatError(f"episode path {key!r} must be (T, {width}), got shape {arr.shape}")
    return arr


def joint_path(ep: dict) -> np.ndarray | None:
    """The episode's joint path ``(T, 6)`` [rad], None if it holds none."""
    return _path(ep, "q", 6)


def tcp_path(ep: dict) -> np.ndarray | None:
    """The episode's TCP path ``(T, 3)`` [m], None if it holds none."""
    return _path(ep, "tcp", 3)


def spool_of(ep: dict) -> np.ndarray | None:
    """The episode's spool position (body origin, bottom centre) ``(3,)`` [m], or None."""
    raw = ep.get("spool_pos")
    return None if raw is None else np.asarray(raw, dtype=np.float64).reshape(3)


def target_of(ep: dict) -> np.ndarray | None:
    """The episode's target B ``(3,)`` [m], None if it holds none."""
    raw = ep.get("target")
    return None if raw is None else np.asarray(raw, dtype=np.float64).reshape(3)


def _success(ep: dict) -> bool:
    return bool(float(ep.get("success", 0.0)) >= 0.5)


def joint_jitter(q: np.ndarray) -> float:
    """Mean ``|second difference|`` of a joint path ``(T, 6)`` [rad]; NaN below 3 points.

    Example:
        >>> joint_jitter(np.outer(np.arange(5.0), np.ones(6)))       # constant rate
        0.0
        >>> joint_jitter(np.array([[0.0] * 6, [1.0] * 6, [0.0] * 6]))
        2.0
    """
    q = np.asarray(q, dtype=np.float64)
    if q.shape[0] < 3:
        return math.nan
    return float(np.mean(np.abs(np.diff(q, n=2, axis=0))))


def _mean_jitter(episodes: list[dict]) -> float | None:
    jit = [joint_jitter(q) for q in (joint_path(ep) for ep in episodes) if q is not None]
    jit = [j for j in jit if math.isfinite(j)]
    return float(np.mean(jit)) if jit else None


def seed_metrics(run: Run) -> list[dict]:
    """Per seed of ``run``'s evaluation: its scalar metrics (``null`` ones left out) plus
    ``q_jitter`` and ``q_jitter_success`` (see the module docstring)."""
    if run.eval is None:
        return []
    cached = run.derived.get("seed_metrics")
    if cached is not None and cached[0] is run.eval:
        return cached[1]
    out = []
    for seed in run.eval["seeds"]:
        m = {k: float(v) for k, v in seed["metrics"].items()
             if isinstance(v, (int, float)) and not isinstance(v, bool)}
        eps = seed["episodes"]
        for key, subset in (("q_jitter", eps), ("q_jitter_success", [e for e in eps
                                                                      if _success(e)])):
            value = _mean_jitter(subset)
            if value is not None and key not in m:
                m[key] = value
        out.append(m)
    run.derived["seed_metrics"] = (run.eval, out)
    return out


def values(er: ExperimentRuns | None, metric: str) -> np.ndarray:
    """Metric ``metric`` of every evaluated seed of ``er`` (NaN where a seed lacks it)."""
    if er is None:
        return np.zeros(0)
    vals = [m.get(metric, math.nan) for run in er.evaluated for m in seed_metrics(run)]
    return np.asarray(vals, dtype=np.float64)


def metric_names(groups: list[ExperimentRuns], preferred: tuple[str, ...] = ()) -> list[str]:
    """Every metric some evaluated seed holds: ``preferred`` ones first, the rest sorted."""
    found: set[str] = set()
    for er in groups:
        for run in er.evaluated:
            for m in seed_metrics(run):
                found.update(m)
    return [k for k in preferred if k in found] + sorted(found - set(preferred))


class PathEpisode(NamedTuple):
    """One evaluated episode chosen for a path figure."""

    experiment: str
    run: str  # run label
    seed_index: int
    episode_index: int
    episode: dict
    success: bool


def _best_seed(er: ExperimentRuns) -> tuple[Run, dict] | None:
    """The evaluated seed with the highest success rate (first of equals), with its run."""
    best, best_rate = None, -1.0
    for run in er.evaluated:
        for seed in run.eval["seeds"]:
            eps = seed["episodes"]
            if not eps or joint_path(eps[0]) is None:
                continue
            rate = float(np.mean([_success(ep) for ep in eps]))
            if rate > best_rate:
                best, best_rate = (run, seed), rate
    return best


def pick_episodes(groups: dict[str, ExperimentRuns | None],
                  names: tuple[str, ...]) -> dict[str, PathEpisode]:
    """One episode per experiment in ``names`` for Figures 13 and 14.

    Per experiment, the seed with the highest held-out success rate; then the first episode
    index (= the same held-out spool position) that succeeded for every experiment, else each
    experiment's first successful episode, else its first episode. Experiments without an
    evaluation with joint paths are left out.
    """
    best = {n: _best_seed(groups[n]) for n in names if groups.get(n) is not None}
    best = {n: b for n, b in best.items() if b is not None}
    if not best:
        return {}
    n_eps = min(len(seed["episodes"]) for _, seed in best.values())
    common = next((i for i in range(n_eps)
                   if all(_success(seed["episodes"][i]) for _, seed in best.values())), None)
    out = {}
    for name, (run, seed) in best.items():
        eps = seed["episodes"]
        if common is not None:
            i = common
        else:
            i = next((k for k, ep in enumerate(eps) if _success(ep)), 0)
        out[name] = PathEpisode(name, run.label, int(seed["seed_index"]), i, eps[i],
                                _success(eps[i]))
    return out


def evaluate_missing(groups: dict[str, ExperimentRuns], episodes: int, log=print) -> list[str]:
    """Evaluate every used run that has no ``eval.json`` yet; returns the run labels done.

    Raises:
        ReportError: :mod:`textile_mjx.evaluate` is not importable, or it rejects a run (the
            message names the run and the reason).
    """
    todo = [run for er in groups.values() for run in er.used if run.eval is None]
    if not todo:
        return []
    from textile_mjx.report.runs import ReportError

    try:
        from textile_mjx.evaluate import EvaluationError, evaluate_run
    except ImportError as err:
        raise ReportError(f"cannot evaluate {len(todo)} run(s) without eval.json: "
                          f"textile_mjx.evaluate is unavailable ({err}); "
                          "build the report with --no-eval to leave them unevaluated") from err
    from textile_mjx.report.runs import check_eval, load_run

    done = []
    for run in todo:
        log(f"evaluating {run.label} ({episodes} held-out episodes per seed)")
        try:
            evaluate_run(run.path, episodes=episodes, log=log)
        except EvaluationError as err:
            raise ReportError(f"evaluating {run.label} failed: {err}") from err
        fresh = load_run(run.path)
        if fresh.eval is None:
            raise RunFormatError(f"evaluate_run({run.path}) wrote no eval.json")
        run.eval, run.eval_path = check_eval(fresh.eval, fresh.eval_path), fresh.eval_path
        done.append(run.label)
    return done
