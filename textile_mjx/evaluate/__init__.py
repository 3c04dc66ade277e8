"""Held-out evaluation of trained policies: rollouts, path metrics, native-MuJoCo replay.

``evaluate_run(run_dir)`` rolls every seed's saved policy (``runs/<exp>/<run-id>/policy``, see
:func:`textile_mjx.train.load_policy`) out deterministically on the same fixed, seeded set of
``episodes`` spool positions B (:func:`textile_mjx.agents.evaluation.held_out_targets`, seed
``EVAL_SEED``; the start perturbations at A come from the fixed key ``EVAL_SEED + 1``, the same
for every seed and run, so runs are compared on identical episodes). The rollout is one jitted
``lax.scan`` (:func:`textile_mjx.agents.evaluation.rollout_steps`, which the training runner's
evaluation reduces too). Each episode's path is measured by :func:`path_metrics` (the cost
functions of :mod:`textile_mjx.costs`), replayed in native MuJoCo (:func:`native_replay`,
densified between steps) and written to ``<run_dir>/eval.json``.

Metrics of one episode (``path_metrics`` plus the rollout's flags; units in ``METRIC_UNITS``):

    success, collision, at_limit, timeout   how the episode ended (env flags; exactly one holds,
                                            except that success and collision may coincide)
    steps            env steps taken; the path has steps + 1 configurations
    return           undiscounted sum of the env's rewards
    bad_actions      steps whose action was non-finite (the env zeroed it)
    path_length      TCP path length [m]
    f1               motion time, Eq. 14, with each step's speed v_i = |dx_i| / tau_i the TCP speed
                     when the step runs at Table 2's joint speed limits, tau_i = max_j
                     |dq_ij| / vmax_j [s] (a step that turns joints without moving the TCP adds 0)
    duration         sum_i tau_i [s]: the length of the exported trajectory (equals f1 unless a
                     step turns joints without moving the TCP)
    control_time     steps x control_dt [s]: the time the env simulates (control rate)
    joint_speed      mean over steps of the fastest joint's |dq| / control_dt [rad/s] (the env's
                     training metric)
    joint_speed_mean, joint_speed_max   per joint J1..J6 (lists of 6): mean and max over steps of
                     |dq_j| / control_dt [rad/s]
    joint_speed_limit_ratio   max over steps and joints of |dq_j| / (vmax_j control_dt) [-]
                     (<= 1: the IK respects Table 2's limits at the control rate)
    f2               energy, Eq. 15: joint-angle mileage [rad]
    f3               safety, Eq. 16, with the env's SafetyParams and dt = control_dt; C_d (Eq. 20)
                     sees the clearance to every obstacle, the spool included (the env's reward
                     shaping leaves the spool out while the TCP is over the hole, so the env's
                     summed f3 can be smaller near B)
    f4               smoothness, Eq. 21 [m^2]
    min_clearance    minimum over the path of the arm-obstacle clearance d_min
                     (:mod:`textile_mjx.collision`, negative = penetration) [m]; every obstacle
                     counts, so it is mostly link 1 over its pedestal (a constant 0.09 m) or the
                     fingers over the spool at B
    min_clearance_obstacles   the same without the pedestal and the spool
                     (``CLEARANCE_EXCLUDE``): how close the path comes to what it must avoid
                     (beams, table, obstacles, platform, floor) [m]; ``closest_obstacle`` names
                     the obstacle where it is smallest
    stability        mean over steps of S, Eq. 12, with the env's k and d [-]
    native_collision the native replay found a penetrating contact (only with the native check)

Aggregates: each seed's ``metrics`` are the means over its episodes; ``<name>_success`` the
mean over its successful episodes only (``null`` when none succeeded), for every path metric
(``SUCCESS_METRICS``). Across seeds, ``aggregate[name]`` is the mean of the per-seed values and
``ci95`` the half-width of the 95 % confidence interval of that mean from Student's
t-distribution over seeds, ``t_{0.975, n-1} * s / sqrt(n)`` (``s`` the sample standard deviation
of the ``n`` per-seed values; ``null`` for n < 2). Per-joint metrics are aggregated elementwise.

``eval.json`` schema (version ``SCHEMA_VERSION`` = 1); every number is finite (``null`` marks
"undefined", never NaN)::

    {
      "schema": 1,
      "experiment": str, "algorithm": str, "env": str,   # from the run's experiment.json
      "run_dir": str, "created": str (ISO 8601, UTC),
      "episodes": int,                   # held-out episodes per seed
      "eval_seed": int,                  # seed of the held-out B positions
      "params": {"control_dt": s, "episode_length": steps, "max_joint_speed": [6] rad/s,
                 "joint_names": [6] MJCF names},
      "units": {metric: unit},
      "seeds": [
        {"seed_index": int,
         "metrics": {metric: float | [6 floats] | null},    # means (see above)
         "episodes": [
           {"episode": int, "target": [3] m (B), "spool_pos": [3] m,
            "success": bool, "collision": bool, "at_limit": bool, "timeout": bool,
            "steps": int, "bad_actions": int, "return": float,
            <every path metric>: float or [6 floats], "closest_obstacle": str,
            "q": [[6 floats] x (steps + 1)] joint path [rad],
            "tcp": [[3 floats] x (steps + 1)] TCP path [m],
            "d_min": [steps + 1 floats] clearance per configuration [m],
            "native": {"collision": bool, "configs": int, "first_step": float | null,
                       "contacts": [[arm geom, env geom, dist m], ...],
                       "clearance_step": int, "min_clearance": m,   # at JAX's d_min argmin
                       "obstacle_step": int, "min_clearance_obstacles": m}
                                                          # or null: no native check
           }, ...]},
        ...],
      "aggregate": {metric: {"mean": float | [6] | null, "ci95": float | [6] | null,
                             "n": int (seeds with a value), "per_seed": [value | null, ...]}},
      "native": {"checked": bool, "resolution": rad, "clearance_tol": m, "configs": int,
                 "count": int, "episodes": [[seed_index, episode], ...],
                 "disagreements": [
                   {"seed_index": int, "episode": int, "kind": "collision_flag",
                    "jax_collision": bool, "native_collision": bool,
                    "first_step": float | null,    # where native MuJoCo's first contact is
                    "between_steps": bool,         # ... between two step configurations
                    "contacts": [[arm geom, env geom, dist m], ...],
                    "jax_d_min": m,                # at that step (native only) or the last
                    "native_depth": m,             # native only: its deepest contact there
                    "native_d_min": m,             # JAX only: MuJoCo's distance at the end
                    "within_tol": bool},           # the depth is within clearance_tol
                   {"seed_index": int, "episode": int, "kind": "clearance",
                    "which": "all" | "obstacles",  # min_clearance or min_clearance_obstacles
                    "step": int,                   # the episode's JAX minimum of that clearance
                    "jax_d_min": m, "native_d_min": m, "difference": m (JAX - native)},
                   ...]}
    }

``metrics`` (per seed) holds every name of ``METRIC_UNITS`` the episodes have, and
``<name>_success`` for each name in ``SUCCESS_METRICS``; ``aggregate`` has the same keys.

Native replay: each step is densified by linear interpolation in joint space (the motion the
exported trajectory commands) so that no joint moves more than ``resolution`` rad between checked
configurations, and :func:`textile_mjx.native.arm_contacts` looks for penetrating contacts at
each, with the episode's spool position. A ``collision_flag`` disagreement is an episode whose
JAX collision flag differs from the native verdict (``between_steps`` says whether the first
native contact lies between the env's step configurations, which the env never checks); a
``clearance`` disagreement is an episode whose JAX minimum clearance (``which``: over every
obstacle, or without ``CLEARANCE_EXCLUDE``) differs from MuJoCo's ``mj_geomDistance`` (minimum
over the arm's capsules and the same geoms, at the same configuration) by more than
``clearance_tol`` (the clearance model's spool-annulus error + 0.1 mm; see
:mod:`textile_mjx.collision`). Both carry the numbers (depths, distances) to judge them.

Trajectory export lives in :mod:`textile_mjx.trajectory`: the joint paths of ``eval.json``
time-parameterised within Table 2's joint speed limits, as CSV and JSON.

Modules: :mod:`~textile_mjx.evaluate.base` (constants, metric names, errors),
:mod:`~textile_mjx.evaluate.rollouts` (:func:`rollout`), :mod:`~textile_mjx.evaluate.metrics`
(:func:`path_metrics`, :func:`rollout_metrics`, :func:`seed_metrics`, :func:`aggregate`),
:mod:`~textile_mjx.evaluate.replay` (:func:`native_replay`, :func:`native_clearance`) and
:mod:`~textile_mjx.evaluate.runner` (:func:`evaluate_run`, :func:`summary`); every name is
importable from ``textile_mjx.evaluate`` itself. :mod:`~textile_mjx.evaluate.robustness` (imported
on its own) rolls a policy out under sensing and actuation noise, moved obstacles and spools
outside Region 1 (``python -m textile_mjx robustness``).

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

