"""Evaluation of a training run: every seed's rollouts, metrics and replay into eval.json."""

from __future__ import annotations

import datetime
import json
import os
from collections.abc import Callable
from concurrent.futures import Executor
from pathlib import Path
from typing import Any

import jax
import mujoco
import numpy as np

from textile_mjx.agents import evaluation
from textile_mjx.evaluate import workers as replay_workers
from textile_mjx.evaluate.base import (
    DEFAULT_EPISODES,
    DEFAULT_RESOLUTION,
    EVAL_FILE,
    METRIC_UNITS,
    SCHEMA_VERSION,
    EvaluationInputError,
    PolicyNotFoundError,
    RunNotFoundError,
    _json_value,
)
from textile_mjx.evaluate.metrics import MetricParams, aggregate, rollout_metrics, seed_metrics
from textile_mjx.evaluate.replay import _native_episode, _obstacle_geoms
from textile_mjx.evaluate.rollouts import _default_key, _loaded_rollout_fn, _to_rollouts
from textile_mjx.scene import Scene


def _check_episodes(episodes) -> int:
    if isinstance(episodes, bool) or not isinstance(episodes, (int, np.integer)) or episodes < 1:
        raise EvaluationInputError(f"episodes must be an integer >= 1, got {episodes!r}")
    return int(episodes)


def run_paths(run_dir) -> tuple[Path, Path]:
    """(run directory, policy directory) of ``run_dir`` (the run or its ``policy/``).

    Raises:
        RunNotFoundError: no such directory. PolicyNotFoundError: it holds no saved policy.
    """
    path = Path(run_dir)
    if not path.is_dir():
        raise RunNotFoundError(f"run directory not found: {path}")
    if (path / "policy" / "experiment.json").is_file():
        return path, path / "policy"
    if path.name == "policy" and (path / "experiment.json").is_file():
        return path.parent, path
    raise PolicyNotFoundError(f"{path} holds no saved policy (policy/experiment.json missing; "
                              "a run saves it when training ends)")


def _write_json(path: Path, obj: dict) -> None:
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(json.dumps(obj, allow_nan=False) + "\n")
    os.replace(tmp, path)


class _NativeCheck:
    """What the native replay of one run needs, and the disagreements it has found so far;
    the replay runs in ``pool``'s processes when one is given (:mod:`.workers`), else here."""

    def __init__(self, env, resolution: float, tol: float, pool: Executor | None = None):
        self.cell, self.resolution, self.tol = env.cell, float(resolution), tol
        self.data = mujoco.MjData(env.cell.model)
        self.obstacle_geoms = _obstacle_geoms(env.clearance_model)
        self.configs, self.disagreements = 0, []
        self.pool = pool

    def start(self, eps: list[dict], ro, seed_index: int) -> list:
        """Begin the replay of every episode of ``eps`` (rollouts ``ro``): the results, or the
        pool's futures of them; :meth:`finish` takes either."""
        flags = [bool(ep["collision"]) for ep in eps]
        if self.pool is None:
            return [_native_episode(self.cell, {"collision": flags[i]}, ro, i, self.resolution,
                                    self.tol, self.data, seed_index, self.obstacle_geoms)
                    for i in range(len(eps))]
        return [self.pool.submit(replay_workers.replay_chunks, str(self.cell.path), ro, flags,
                                 part, self.resolution, self.tol, seed_index, self.obstacle_geoms)
                for part in replay_workers.chunks(len(eps))]

    def finish(self, eps: list[dict], pending: list) -> None:
        """Set each episode's ``native`` record and collect the disagreements, in order."""
        results = pending if self.pool is None else [r for f in pending for r in f.result()]
        for ep, (native, found) in zip(eps, results, strict=True):
            ep["native"] = native
            self.configs += native["configs"]
            self.disagreements.extend(found)


def _episodes(env, params: MetricParams, ro) -> list[dict]:
    """The per-episode metrics of one seed's rollouts with the path (``native`` still None)."""
    eps = rollout_metrics(ro, params, env.clearance_model.obstacle_names)
    for i, ep in enumerate(eps):
        q, tcp = ro.path(i)
        ep["native"] = None
        ep.update(episode=i, target=_json_value(ro.targets[i]),
                  spool_pos=_json_value(ro.spool_pos[i]), q=_json_value(q),
                  tcp=_json_value(tcp), d_min=_json_value(ro.d_min[i, :len(q)]))
        if ro.layout is not None:  # the episode's table boxes (textile_mjx.layouts.Layout)
            ep["layout"] = {name: _json_value(np.asarray(getattr(ro.layout, name)[i]))
                            for name in ro.layout._fields}
    return eps


def _seed_episodes(env, params: MetricParams, ro, seed_index: int,
                   check: _NativeCheck | None) -> list[dict]:
    """The per-episode metrics of one seed's rollouts, with the path and the native verdict."""
    eps = _episodes(env, params, ro)
    if check is not None:
        check.finish(eps, check.start(eps, ro, seed_index))
    return eps


def _native_summary(check: _NativeCheck | None, resolution: float, tol: float) -> dict:
    """The ``native`` block of ``eval.json``."""
    found = [] if check is None else check.disagreements
    flagged = sorted({(d["seed_index"], d["episode"]) for d in found})
    return {"checked": check is not None, "resolution": float(resolution),
            "clearance_tol": tol, "configs": 0 if check is None else check.configs,
            "count": len(flagged), "episodes": [list(f) for f in flagged],
            "disagreements": found}


def evaluate_run(run_dir, episodes: int = DEFAULT_EPISODES, native_check: bool = True,
                 key: jax.Array | None = None, resolution: float = DEFAULT_RESOLUTION,
                 write: bool = True, log: Callable[[str], Any] | None = None,
                 workers: int | Executor | None = None) -> dict:
    """Evaluate every seed of a training run on ``episodes`` held-out spools; write eval.json.

    Args:
        run_dir: ``runs/<exp>/<run-id>`` (or its ``policy/``).
        episodes: held-out episodes per seed (the same B positions for every seed), >= 1.
        native_check: replay every path in native MuJoCo (:func:`native_replay`) and compare
            the clearance (:func:`native_clearance`).
        key: PRNG key of the start perturbations; default ``PRNGKey(EVAL_SEED + 1)``.
        resolution: joint-space densification of the native replay [rad].
        write: write ``<run_dir>/eval.json``.
        log: called with progress lines (e.g. ``print``); default: silent.
        workers: processes of the native replay (:mod:`.workers`; the result is the same):
            a number (0 or 1: in this process), an executor to use, or None: every core on a
            machine with more than two, else in this process.

    Returns:
        The ``eval.json`` dict (schema: ``docs/notes/evaluation.md``).

    Raises:
        RunNotFoundError, PolicyNotFoundError, EvaluationInputError; NonFiniteError if a
        rollout or metric is NaN or infinite (nothing is written then).
    """
    from textile_mjx import train

    episodes = _check_episodes(episodes)
    run_path, policy_path = run_paths(run_dir)
    log = log or (lambda _msg: None)
    first = train.load_policy(policy_path, 0)
    exp, env = first.experiment, first.env
    key = _default_key() if key is None else key
    tol = float(env.clearance_model.spool_ring_error) + 1e-4
    # (the native replay places the spool where it starts: not for segment 2, which holds
    # it; textile_mjx.cycle replays that natively)
    native_check = native_check and not env.holding
    given = isinstance(workers, Executor)
    own = replay_workers.pool(workers) if native_check and not given else None
    try:
        check = (_NativeCheck(env, resolution, tol, workers if given else own)
                 if native_check else None)
        seeds = _evaluate_seeds(first, episodes, key, check, log)
    finally:
        if own is not None:
            own.shutdown()
    result = {
        "schema": SCHEMA_VERSION, "experiment": exp.name, "algorithm": exp.algorithm,
        "env": exp.env, "run_dir": str(run_path),
        "created": datetime.datetime.now(datetime.UTC).isoformat(timespec="seconds"),
        "episodes": episodes, "eval_seed": evaluation.EVAL_SEED,
        "params": _env_params(env), "units": dict(METRIC_UNITS),
        "seeds": seeds,
        "aggregate": aggregate([sd["metrics"] for sd in seeds]),
        "native": _native_summary(check, resolution, tol),
    }
    if write:
        _write_json(run_path / EVAL_FILE, result)
    return result


def _evaluate_seeds(first, episodes: int, key, check: _NativeCheck | None, log) -> list[dict]:
    """Every seed's rollouts (one after the other, the native replay of a seed running in the
    pool meanwhile), then its metrics once its replay is in: the ``seeds`` of eval.json."""
    exp, env = first.experiment, first.env
    targets = evaluation.held_out_targets(env, episodes)
    run_seed = _loaded_rollout_fn(env, exp)
    params, started = MetricParams.from_env(env), []
    for s in range(exp.run.seeds):
        seed_params = jax.tree_util.tree_map(lambda x, s=s: x[s], first.all_seeds)
        ro = _to_rollouts(run_seed(seed_params, targets, key), targets)
        eps = _episodes(env, params, ro)
        started.append((eps, None if check is None else check.start(eps, ro, s)))
    seeds = []
    for s, (eps, pending) in enumerate(started):
        if check is not None:
            check.finish(eps, pending)
        metrics = seed_metrics(eps)
        seeds.append({"seed_index": s, "metrics": metrics, "episodes": eps})
        log(f"seed {s}: success {metrics['success']:.2f}, collision {metrics['collision']:.2f}"
            + (f", native collision {metrics['native_collision']:.2f}" if check else ""))
    return seeds


def _env_params(env) -> dict:
    """The ``params`` block of ``eval.json``: what turns its paths into times and speeds."""
    return {"control_dt": float(env.cfg.control_dt),
            "episode_length": int(env.cfg.episode_length),
            "max_joint_speed": np.asarray(env.cell.task.max_joint_speed).tolist(),
            "joint_names": joint_names(env.cell)}


def summary(result: dict) -> str:
    """A few lines of an ``eval.json`` dict: the main metrics (mean +- ci95) and the replay."""
    agg = result["aggregate"]
    n = len(result["seeds"])
    lines = [f"{result['experiment']} ({result['algorithm']}, {result['env']}): "
             f"{result['episodes']} held-out episodes x {n} seed(s); mean +- 95% CI over seeds"]
    for name in ("success", "collision", "steps", "path_length_success", "f1_success",
                 "f2_success", "f3_success", "f4_success", "min_clearance_obstacles_success",
                 "stability_success"):
        a = agg.get(name)
        if a is None or a["mean"] is None:
            continue
        ci = "" if a["ci95"] is None else f" +- {a['ci95']:.4g}"
        lines.append(f"  {name:<32} {a['mean']:.4g}{ci}")
    nat = result["native"]
    if nat["checked"]:
        lines.append(f"  native replay: {nat['configs']} configurations, {nat['count']} "
                     f"episode(s) disagreeing with the JAX flag/clearance"
                     + (f": {nat['episodes'][:10]}" if nat["count"] else ""))
    lines.append(f"  written: {Path(result['run_dir']) / EVAL_FILE}")
    return "\n".join(lines)


def joint_names(cell: Scene) -> list[str]:
    """The arm's six joint names, J1..J6 order, from the MJCF."""
    return [cell.model.joint(int(j)).name for j in cell.ids.arm_joints]
