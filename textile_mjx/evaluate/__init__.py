"""Held-out evaluation of trained policies: rollouts, path metrics, native-MuJoCo replay.

``evaluate_run(run_dir)`` rolls every seed's saved policy (``runs/<exp>/<run-id>/policy``, see
:func:`textile_mjx.train.load_policy`) out deterministically on the same fixed, seeded set of
``episodes`` spool positions B (:func:`textile_mjx.agents.evaluation.held_out_targets`, seed
``EVAL_SEED``; the starts at A from the fixed key ``EVAL_SEED + 1``) in one jitted ``lax.scan``,
measures each episode's path with :func:`path_metrics` (f1..f4, Eqs. 14-16 and 21; S, Eq. 12;
clearances [m]; joint speeds [rad/s]; units in ``METRIC_UNITS``), replays it in native MuJoCo
(:func:`native_replay`, densified between steps) and writes ``<run_dir>/eval.json`` (schema
``SCHEMA_VERSION``): per seed the episode means and the means over successful episodes
(``SUCCESS_METRICS``), across seeds the mean with a Student-t 95 % interval. Each metric, the
aggregates, the schema and the replay's disagreements: ``docs/notes/evaluation.md``.

Modules: :mod:`~textile_mjx.evaluate.base` (constants, metric names, errors),
:mod:`~textile_mjx.evaluate.rollouts` (:func:`rollout`), :mod:`~textile_mjx.evaluate.metrics`
(:func:`path_metrics`, :func:`rollout_metrics`, :func:`seed_metrics`, :func:`aggregate`),
:mod:`~textile_mjx.evaluate.replay` (:func:`native_replay`, :func:`native_clearance`) and
:mod:`~textile_mjx.evaluate.runner` (:func:`evaluate_run`, :func:`summary`),
:mod:`~textile_mjx.evaluate.workers` (the native replay in worker processes); this package
presents their public API. :mod:`~textile_mjx.evaluate.robustness` (imported on its own) rolls
a policy out under sensing and actuation noise, moved obstacles and spools outside Region 1
(``python -m textile_mjx robustness``). Trajectory export is :mod:`textile_mjx.trajectory`.

Example (a run trained by ``make train``)::

    from textile_mjx import evaluate, trajectory
    result = evaluate.evaluate_run("runs/em_sac/20261214-101500", episodes=100)
    result["aggregate"]["success"]          # {"mean": ..., "ci95": ..., "n": ..., "per_seed": ...}
    trajectory.export_run("runs/em_sac/20261214-101500", "trajectories/", seed_index=0, episode=3)
"""

from __future__ import annotations

from textile_mjx.evaluate.base import (
    DEFAULT_EPISODES,
    DEFAULT_RESOLUTION,
    EVAL_FILE,
    METRIC_UNITS,
    SCHEMA_VERSION,
    SUCCESS_METRICS,
    EvaluationError,
    EvaluationInputError,
    NonFiniteError,
    PolicyNotFoundError,
    RunNotFoundError,
)
from textile_mjx.evaluate.metrics import (
    MetricParams,
    aggregate,
    confidence_interval,
    path_metrics,
    rollout_metrics,
    seed_metrics,
    wilson,
)
from textile_mjx.evaluate.replay import NativeReplay, native_clearance, native_replay
from textile_mjx.evaluate.rollouts import Rollouts, rollout, rollout_actions
from textile_mjx.evaluate.runner import evaluate_run, run_paths, summary

__all__ = [
    "DEFAULT_EPISODES",
    "DEFAULT_RESOLUTION",
    "EVAL_FILE",
    "METRIC_UNITS",
    "SCHEMA_VERSION",
    "SUCCESS_METRICS",
    "EvaluationError",
    "EvaluationInputError",
    "MetricParams",
    "NativeReplay",
    "NonFiniteError",
    "PolicyNotFoundError",
    "RunNotFoundError",
    "Rollouts",
    "aggregate",
    "confidence_interval",
    "evaluate_run",
    "run_paths",
    "native_clearance",
    "native_replay",
    "path_metrics",
    "rollout",
    "rollout_actions",
    "rollout_metrics",
    "seed_metrics",
    "summary",
    "wilson",
]

