"""Held-out evaluation of trained policies: rollouts, path metrics, native-MuJoCo replay.

``evaluate_run(run_dir)`` rolls every seed's saved policy (``runs/<exp>/<run-id>/policy``, see
:func:`textile_mjx.train.load_policy`) out deterministically on the same fixed, seeded set of
``episodes`` spool positions B (:func:`textile_mjx.agents.common.held_out_targets`, seed
``EVAL_SEED``; the start perturbations at A come from the fixed key ``EVAL_SEED + 1``, the same
for every seed and run, so runs are compared on identical episodes). The rollout is one jitted
``lax.scan`` (:func:`textile_mjx.agents.common.rollout_steps`, which the training runner's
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
                     (:mod:`textile_mjx.clearance`, negative = penetration) [m]; every obstacle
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
:mod:`textile_mjx.clearance`). Both carry the numbers (depths, distances) to judge them.

Trajectory export lives in :mod:`textile_mjx.trajectory`: the joint paths of ``eval.json``
time-parameterised within Table 2's joint speed limits, as CSV and JSON.

Example (a run trained by ``make train``)::

    from textile_mjx import evaluate, trajectory
    result = evaluate.evaluate_run("runs/em_sac/20261214-101500", episodes=100)
    result["aggregate"]["success"]          # {"mean": ..., "ci95": ..., "n": ..., "per_seed": ...}
    trajectory.export_run("runs/em_sac/20261214-101500", "trajectories/", seed_index=0, episode=3)
"""

from __future__ import annotations

import datetime
import json
import math
import os
import weakref
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import mujoco
import numpy as np

from textile_mjx import clearance, costs, native
from textile_mjx.agents import common
from textile_mjx.scene import Scene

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
    "native_clearance",
    "native_replay",
    "path_metrics",
    "rollout",
    "rollout_metrics",
    "seed_metrics",
    "summary",
]

SCHEMA_VERSION = 1
EVAL_FILE = "eval.json"
DEFAULT_EPISODES = 100
DEFAULT_RESOLUTION = 0.005  # [rad] largest joint motion between natively checked configurations

#: Obstacles that ``min_clearance_obstacles`` leaves out: the arm's own pedestal (link 1 turns on
#: it at a fixed 0.09 m) and the spool (the target: the fingers stop 2-3 cm above it at B).
CLEARANCE_EXCLUDE = ("pedestal", "spool")

#: Unit (or meaning) of every per-episode metric in ``eval.json``.
METRIC_UNITS = {
    "success": "fraction", "collision": "fraction", "at_limit": "fraction",
    "timeout": "fraction", "steps": "steps", "bad_actions": "steps", "return": "-",
    "path_length": "m", "f1": "s", "duration": "s", "control_time": "s",
    "joint_speed": "rad/s", "joint_speed_mean": "rad/s (J1..J6)",
    "joint_speed_max": "rad/s (J1..J6)", "joint_speed_limit_ratio": "-",
    "f2": "rad", "f3": "-", "f4": "m^2", "min_clearance": "m",
    "min_clearance_obstacles": "m", "stability": "-",
    "native_collision": "fraction",
}

#: Path metrics that also get a ``<name>_success`` mean over successful episodes only.
SUCCESS_METRICS = ("steps", "return", "path_length", "f1", "duration", "control_time",
                   "joint_speed", "joint_speed_mean", "joint_speed_max",
                   "joint_speed_limit_ratio", "f2", "f3", "f4", "min_clearance",
                   "min_clearance_obstacles", "stability")

_FLAGS = ("success", "collision", "at_limit", "timeout")
_PATH_KEYS = ("path_length", "f1", "duration", "control_time", "joint_speed",
              "joint_speed_mean", "joint_speed_max", "joint_speed_limit_ratio", "f2", "f3", "f4",
              "min_clearance", "min_clearance_obstacles", "stability")


class EvaluationError(Exception):
    """Base class of the errors of this module."""


class EvaluationInputError(EvaluationError, ValueError):
    """A bad argument: episode count, path shape, speed fraction, seed or episode index."""


class NonFiniteError(EvaluationError, ValueError):
    """A rollout or a metric came out NaN or infinite (named with the episodes concerned)."""


class RunNotFoundError(EvaluationError, FileNotFoundError):
    """The run directory (or its ``eval.json``) does not exist."""


class PolicyNotFoundError(EvaluationError, FileNotFoundError):
    """The run directory holds no saved policy (``policy/experiment.json``)."""


# ----------------------------------------------------------------------------- path metrics
class MetricParams(NamedTuple):
    """What :func:`path_metrics` needs besides the path (a pytree, so it can be a jit argument).

    ``vmax`` (6,) Table 2 joint speed limits [rad/s]; ``control_dt`` env step [s]; ``safety``
    the f3 parameters (Eqs 16-20); ``stability_k`` [1/rad], ``stability_d`` [rad] of S (Eq. 12).
    """

    vmax: Any
    control_dt: Any
    safety: costs.SafetyParams
    stability_k: Any
    stability_d: Any

    @classmethod
    def from_env(cls, env) -> MetricParams:
        """The parameters a reach env uses for its own costs (Table 2 limits, its config)."""
        return cls(np.asarray(env.cell.task.max_joint_speed), float(env.cfg.control_dt),
                   env.safety, float(env.cfg.stability_k), float(env.cfg.stability_d))


def _padded_metrics(q, tcp, valid, d_min, d_obst, p: MetricParams) -> dict[str, jax.Array]:
    """Metrics of a path whose real configurations are the prefix ``valid`` of ``q``/``tcp``.

    ``q`` (n, 6) [rad], ``tcp`` (n, 3) [m], ``valid`` (n,) bool (a prefix, >= 2 True),
    ``d_min``, ``d_obst`` (n,) clearance to every obstacle / to those not excluded [m].
    f1..f4 are the masked sums of :func:`textile_mjx.costs.step_costs` (equal to
    :func:`textile_mjx.costs.path_costs` of the valid prefix).
    """
    q, tcp, d_min, d_obst = (jnp.asarray(a, jnp.float32) for a in (q, tcp, d_min, d_obst))
    vmax = jnp.asarray(p.vmax, jnp.float32)
    dt = jnp.asarray(p.control_dt, jnp.float32)
    step = valid[1:] & valid[:-1]  # (n-1,) real steps
    w = step.astype(jnp.float32)
    n_steps = jnp.maximum(jnp.sum(w), 1.0)
    dq = jnp.abs(q[1:] - q[:-1])
    length = jnp.linalg.norm(tcp[1:] - tcp[:-1], axis=-1)
    tau = jnp.max(dq / vmax, axis=-1)  # segment time at Table 2's limits [s]
    moved = (length > 0) & (tau > 0)
    speed = jnp.where(moved, length / jnp.where(moved, tau, 1.0), 1.0)  # 0-length step: adds 0
    speed = jnp.concatenate([jnp.ones(1, jnp.float32), speed])  # the first point's is ignored

    def body(carry, inp):
        x, theta, v, d, ok = inp
        new, inc = costs.step_costs(carry, x, theta, v, dt, d, p.safety)
        carry = jax.tree_util.tree_map(lambda a, b: jnp.where(ok, a, b), new, carry)
        return carry, jax.tree_util.tree_map(lambda a: jnp.where(ok, a, 0.0), inc)

    _, inc = jax.lax.scan(body, costs.empty_carry(3, jnp.float32),
                          (tcp, q, speed, d_min, valid))
    s = costs.stability(q[:-1], q[1:], p.stability_k, p.stability_d)
    speeds = dq / dt
    return {
        "path_length": jnp.sum(w * length),
        "f1": jnp.sum(inc.time),
        "duration": jnp.sum(w * tau),
        "control_time": jnp.sum(w) * dt,
        "joint_speed": jnp.sum(w * jnp.max(speeds, axis=-1)) / n_steps,
        "joint_speed_mean": jnp.sum(w[:, None] * speeds, axis=0) / n_steps,
        "joint_speed_max": jnp.max(w[:, None] * speeds, axis=0),
        "joint_speed_limit_ratio": jnp.max(w[:, None] * speeds / vmax),
        "f2": jnp.sum(inc.energy),
        "f3": jnp.sum(inc.safety),
        "f4": jnp.sum(inc.smoothness),
        "min_clearance": jnp.min(jnp.where(valid, d_min, jnp.inf)),
        "min_clearance_obstacles": jnp.min(jnp.where(valid, d_obst, jnp.inf)),
        "stability": jnp.sum(w * s) / n_steps,
    }


_padded_metrics_jit = jax.jit(_padded_metrics)
_batch_metrics_jit = jax.jit(jax.vmap(_padded_metrics, in_axes=(0, 0, 0, 0, 0, None)))


def _number(x) -> float:
    """A finite Python float with the shortest text that gives the same float32 back."""
    return float(str(np.float32(x)))


def _json_value(x):
    a = np.asarray(x)
    if a.ndim == 0:
        return _number(a)
    return [_json_value(v) for v in a]


def path_metrics(q, tcp, params: MetricParams, d_min=None,
                 d_obstacles=None) -> dict[str, float | list[float]]:
    """Metrics of one path (see the module docstring for each name and its equation).

    Args:
        q: ``(n, 6)`` joint angles along the path [rad], ``n >= 2``.
        tcp: ``(n, 3)`` TCP positions [m].
        params: :class:`MetricParams` (``MetricParams.from_env(env)`` for an env's values).
        d_min: ``(n,)`` arm-obstacle clearance of each configuration [m]; without it ``f3`` and
            ``min_clearance`` are left out.
        d_obstacles: ``(n,)`` the clearance without ``CLEARANCE_EXCLUDE`` [m]; without it
            ``min_clearance_obstacles`` is left out.

    Returns:
        ``path_length`` [m], ``f1`` [s] (Eq. 14 at Table 2's limits), ``duration`` [s],
        ``control_time`` [s], ``joint_speed`` [rad/s], ``joint_speed_mean`` and
        ``joint_speed_max`` (lists of 6) [rad/s], ``joint_speed_limit_ratio``, ``f2`` [rad]
        (Eq. 15), ``f3`` (Eq. 16), ``f4`` [m^2] (Eq. 21), ``min_clearance`` and
        ``min_clearance_obstacles`` [m], ``stability`` (mean S, Eq. 12), as Python floats
        (float32 precision).

    Example:
        >>> import numpy as np
        >>> from textile_mjx import costs, evaluate
        >>> q = np.zeros((3, 6)); q[:, 0] = [0.0, 0.1, 0.3]       # J1 turns 0.1 then 0.2 rad
        >>> tcp = np.zeros((3, 3)); tcp[:, 0] = [0.0, 0.03, 0.07]  # the TCP moves 3 then 4 cm
        >>> p = evaluate.MetricParams(vmax=np.full(6, 0.5), control_dt=0.5,
        ...     safety=costs.SafetyParams(-3.0, 3.0, 0.5, 2.5), stability_k=20.0, stability_d=0.15)
        >>> m = evaluate.path_metrics(q, tcp, p)
        >>> round(m["path_length"], 6), round(m["f1"], 6), round(m["f2"], 6)
        (0.07, 0.6, 0.3)
        >>> [round(v, 6) for v in m["joint_speed_max"][:2]], round(m["joint_speed"], 6)
        ([0.4, 0.0], 0.3)
    """
    q, tcp = np.asarray(q, dtype=float), np.asarray(tcp, dtype=float)
    if q.ndim != 2 or q.shape[1] != 6 or q.shape[0] < 2:
        raise EvaluationInputError(f"q must have shape (n, 6) with n >= 2, got {q.shape}")
    if tcp.shape != (q.shape[0], 3):
        raise EvaluationInputError(f"tcp must have shape ({q.shape[0]}, 3), got {tcp.shape}")
    dists = {}
    for name, value in (("d_min", d_min), ("d_obstacles", d_obstacles)):
        dists[name] = np.zeros(q.shape[0]) if value is None else np.asarray(value, dtype=float)
        if dists[name].shape != (q.shape[0],):
            raise EvaluationInputError(f"{name} must have shape ({q.shape[0]},), got "
                                       f"{dists[name].shape}")
    for name, a in (("q", q), ("tcp", tcp), *dists.items()):
        if not np.all(np.isfinite(a)):
            raise EvaluationInputError(f"{name} holds non-finite values")
    out = jax.device_get(_padded_metrics_jit(q, tcp, np.ones(q.shape[0], bool), dists["d_min"],
                                             dists["d_obstacles"], params))
    if d_min is None:
        out = {k: v for k, v in out.items() if k not in ("f3", "min_clearance")}
    if d_obstacles is None:
        out.pop("min_clearance_obstacles")
    return {k: _json_value(v) for k, v in out.items()}


# ----------------------------------------------------------------------------- rollouts
class Rollouts(NamedTuple):
    """One deterministic episode per target (numpy arrays; ``T = env.cfg.episode_length``).

    Configuration index 0 is the reset state, index t the state after step t; after an
    episode's last step its arrays repeat the last state (``valid`` is False there).
    """

    targets: np.ndarray  # (N, 3) B [m]
    spool_pos: np.ndarray  # (N, 3) spool body origin [m]
    q: np.ndarray  # (N, T+1, 6) joint angles [rad]
    tcp: np.ndarray  # (N, T+1, 3) TCP [m]
    d_min: np.ndarray  # (N, T+1) clearance of each configuration [m]
    d_obstacles: np.ndarray  # (N, T+1) the clearance without CLEARANCE_EXCLUDE [m]
    closest: np.ndarray  # (N, T+1) int index (clearance model) of the obstacle giving d_obstacles
    tilt: np.ndarray  # (N, T+1) tool tilt from vertical-down [rad]
    valid: np.ndarray  # (N, T+1) bool, True for real configurations (a prefix)
    steps: np.ndarray  # (N,) int steps taken
    success: np.ndarray  # (N,) bool ended at B
    collision: np.ndarray  # (N,) bool ended in a collision (JAX clearance < 0)
    at_limit: np.ndarray  # (N,) bool ended at a joint limit
    reward: np.ndarray  # (N, T) per-step reward (0 after the end)
    stability: np.ndarray  # (N, T) per-step S, Eq. 12 (0 after the end)
    bad_action: np.ndarray  # (N, T) 1 where the action was non-finite (zeroed by the env)
    increments: np.ndarray  # (N, T, 4) the env's per-step increments of f1..f4 (Eqs 14-21)

    @property
    def timeout(self) -> np.ndarray:
        """(N,) bool: the episode reached the time limit without another ending."""
        return ~(self.success | self.collision | self.at_limit)

    def path(self, i: int) -> tuple[np.ndarray, np.ndarray]:
        """Joint path (steps+1, 6) [rad] and TCP path (steps+1, 3) [m] of episode ``i``."""
        n = int(self.steps[i]) + 1
        return self.q[i, :n], self.tcp[i, :n]


def _to_rollouts(raw: dict, targets) -> Rollouts:
    raw = jax.device_get(raw)
    alive = np.asarray(raw["alive"]) > 0
    valid = np.concatenate([np.ones((alive.shape[0], 1), bool), alive], axis=1)

    def ended(name):
        return np.asarray(raw[name]).sum(axis=1) > 0

    inc = np.stack([np.asarray(raw[f"f{i}"]) for i in range(1, 5)], axis=-1)
    for name in ("q", "tcp", "d_min", "d_obstacles", "reward", "stability"):
        arr = np.asarray(raw[name])
        bad = ~np.all(np.isfinite(arr), axis=tuple(range(1, arr.ndim)))
        if bad.any():
            raise NonFiniteError(f"the rollout's {name} is not finite in episode(s) "
                                 f"{np.flatnonzero(bad).tolist()}")
    return Rollouts(np.asarray(targets), np.asarray(raw["spool_pos"]), np.asarray(raw["q"]),
                    np.asarray(raw["tcp"]), np.asarray(raw["d_min"]),
                    np.asarray(raw["d_obstacles"]), np.asarray(raw["closest"]),
                    np.asarray(raw["tilt"]),
                    valid, alive.sum(axis=1).astype(int), ended("success"), ended("collision"),
                    ended("at_limit"), np.asarray(raw["reward"]), np.asarray(raw["stability"]),
                    np.asarray(raw["bad_action"]), inc)


def _check_targets(targets) -> jax.Array:
    targets = jnp.asarray(targets, jnp.float32)
    if targets.ndim != 2 or targets.shape[1] != 3 or targets.shape[0] < 1:
        raise EvaluationInputError(f"targets must have shape (N, 3), N >= 1, got {targets.shape}")
    return targets


def _default_key() -> jax.Array:
    return jax.random.PRNGKey(common.EVAL_SEED + 1)


_LOADED_FNS: weakref.WeakKeyDictionary = weakref.WeakKeyDictionary()


def _obstacle_clearance(env, q, spool_pos):
    """Clearance without ``CLEARANCE_EXCLUDE`` [m] and its obstacle index, per configuration.

    ``q`` (N, T+1, 6) [rad], ``spool_pos`` (N, 3) [m] -> two (N, T+1) arrays.
    """
    cm = env.clearance_model
    keep = jnp.asarray([name not in CLEARANCE_EXCLUDE for name in cm.obstacle_names])

    def one(qi, spool):
        xpos, xmat, _, _ = env.arm.body_poses(qi)
        per = jnp.where(keep, clearance.clearance(cm, xpos, xmat, spool).per_obstacle, jnp.inf)
        return jnp.min(per), jnp.argmin(per)

    return jax.vmap(jax.vmap(one, in_axes=(0, None)))(q, spool_pos)


def _rollout_arrays(env, policy, targets, key) -> dict:
    """:func:`textile_mjx.agents.common.rollout_steps` plus ``d_obstacles`` and ``closest``."""
    raw = common.rollout_steps(env, policy, targets, key)
    raw["d_obstacles"], raw["closest"] = _obstacle_clearance(env, raw["q"], raw["spool_pos"])
    return raw


def _loaded_rollout_fn(env, experiment) -> Callable:
    """``jit((params, targets, key) -> rollout_steps)`` for a saved policy of ``experiment``.

    The policy parameters are an argument, not constants, so one compiled program serves every
    seed of a run (and, through JAX's compilation cache, every run of the same experiment).
    """
    from textile_mjx import agents

    per_env = _LOADED_FNS.setdefault(env, {})
    cache_key = (experiment.algorithm, repr(experiment.agent))  # the config holds dicts
    if cache_key not in per_env:
        trainer = agents.make_trainer(experiment.algorithm, env, experiment.agent)

        def run(params, targets, key):
            policy = trainer.make_policy(params, deterministic=True)
            return _rollout_arrays(env, policy, targets, key)

        per_env[cache_key] = jax.jit(run)
    return per_env[cache_key]


def rollout(env, policy: Callable, targets, key: jax.Array | None = None) -> Rollouts:
    """Roll ``policy`` out once per target, deterministically, in one jitted ``lax.scan``.

    Args:
        env: a reach env (:mod:`textile_mjx.envs`).
        policy: a :class:`textile_mjx.train.LoadedPolicy` (its parameters go in as an argument
            of a program compiled once per env and experiment), or ``policy(obs, key) ->
            action`` (e.g. a trainer's ``make_policy(params, deterministic=True)``; compiled
            per call).
        targets: ``(N, 3)`` spool positions B [m] (e.g. ``common.held_out_targets(env, N)``).
        key: PRNG key of the start perturbations around A; default ``PRNGKey(EVAL_SEED + 1)``.

    Returns:
        :class:`Rollouts`.
    """
    from textile_mjx.train import LoadedPolicy

    targets = _check_targets(targets)
    key = _default_key() if key is None else key
    if isinstance(policy, LoadedPolicy):
        raw = _loaded_rollout_fn(env, policy.experiment)(policy.params, targets, key)
    else:
        raw = jax.jit(lambda t, k: _rollout_arrays(env, policy, t, k))(targets, key)
    return _to_rollouts(raw, targets)


def rollout_metrics(ro: Rollouts, params: MetricParams,
                    obstacle_names: Sequence[str] | None = None) -> list[dict]:
    """Per-episode metrics of :class:`Rollouts` (:func:`path_metrics` of each path, batched).

    With ``obstacle_names`` (the clearance model's), each episode also names its
    ``closest_obstacle`` (where ``min_clearance_obstacles`` is reached).
    """
    m = jax.device_get(_batch_metrics_jit(ro.q, ro.tcp, ro.valid, ro.d_min, ro.d_obstacles,
                                          params))
    for name, v in m.items():
        bad = ~np.all(np.isfinite(np.asarray(v).reshape(len(ro.steps), -1)), axis=1)
        if bad.any():
            raise NonFiniteError(f"metric {name} is not finite in episode(s) "
                                 f"{np.flatnonzero(bad).tolist()}")
    out = []
    for i in range(len(ro.steps)):
        ep = {flag: bool(getattr(ro, flag)[i]) for flag in _FLAGS}
        ep["steps"] = int(ro.steps[i])
        ep["bad_actions"] = int(np.sum(ro.bad_action[i]))
        ep["return"] = _number(np.sum(ro.reward[i]))
        ep.update({k: _json_value(m[k][i]) for k in _PATH_KEYS})
        if obstacle_names is not None:
            k = int(np.argmin(np.where(ro.valid[i], ro.d_obstacles[i], np.inf)))
            ep["closest_obstacle"] = obstacle_names[int(ro.closest[i, k])]
        out.append(ep)
    return out


# ----------------------------------------------------------------------------- native replay
class NativeReplay(NamedTuple):
    """Native-MuJoCo replay of one joint path (see :func:`native_replay`)."""

    collision: bool  # a penetrating arm-environment contact somewhere along the path
    configs: int  # configurations checked
    first_step: float | None  # where the first contact is, in steps (k + fraction); None: none
    contacts: tuple  # native.Contact at the first colliding configuration


def native_replay(cell: Scene, q_path, spool_pos=None, resolution: float = DEFAULT_RESOLUTION,
                  data: mujoco.MjData | None = None) -> NativeReplay:
    """Replay a joint path in native MuJoCo, densified in joint space, and look for contacts.

    Every step ``q_k -> q_{k+1}`` is cut into ``ceil(max_j |dq_j| / resolution)`` equal parts
    (linear interpolation in joint space, the motion the exported trajectory commands); every
    configuration, the first included, is checked with :func:`textile_mjx.native.arm_contacts`
    (penetrating contacts, signed distance < 0).

    Args:
        cell: the loaded scene. q_path: ``(n, 6)`` joint angles [rad].
        spool_pos: ``(3,)`` spool body origin [m]; default: the model's.
        resolution: largest joint motion between checked configurations [rad], > 0.
        data: an ``MjData`` of ``cell.model`` to reuse (default: a fresh one).

    Returns:
        :class:`NativeReplay`; ``first_step = k + j / parts`` locates the first contact.
    """
    q_path = np.asarray(q_path, dtype=float)
    if q_path.ndim != 2 or q_path.shape[1] != 6 or q_path.shape[0] < 1:
        raise EvaluationInputError(f"q_path must have shape (n, 6), got {q_path.shape}")
    if not resolution > 0:
        raise EvaluationInputError(f"resolution must be > 0 rad, got {resolution!r}")
    data = mujoco.MjData(cell.model) if data is None else data
    if spool_pos is None:
        spool_pos = cell.model.body_pos[cell.ids.spool_body]
    spool_pos = np.asarray(spool_pos, dtype=float)
    configs = 1
    found = native.arm_contacts(cell, q_path[0], spool_pos, data=data)
    if found:
        return NativeReplay(True, configs, 0.0, tuple(found))
    for k in range(len(q_path) - 1):
        a, b = q_path[k], q_path[k + 1]
        parts = max(1, math.ceil(float(np.max(np.abs(b - a))) / resolution))
        for j in range(1, parts + 1):
            configs += 1
            found = native.arm_contacts(cell, a + (b - a) * (j / parts), spool_pos, data=data)
            if found:
                return NativeReplay(True, configs, k + j / parts, tuple(found))
    return NativeReplay(False, configs, None, ())


def native_clearance(cell: Scene, q, spool_pos=None, data: mujoco.MjData | None = None,
                     distmax: float = 10.0, geoms: Sequence[int] | None = None) -> float:
    """MuJoCo's minimum signed distance [m] between the arm's collision capsules and the cell.

    ``mujoco.mj_geomDistance`` over every pair of ``cell.ids.arm_collision_geoms`` and
    ``geoms`` (default ``cell.ids.env_geoms``, every geom the arm can touch) at ``q`` (6,) [rad]
    with the spool at ``spool_pos`` (3,) [m]; distances beyond ``distmax`` read as ``distmax``.
    The native counterpart of :func:`textile_mjx.clearance.clearance`'s ``d_min``.
    """
    model = cell.model
    data = mujoco.MjData(model) if data is None else data
    data.qpos[cell.ids.arm_qpos] = np.asarray(q, dtype=float)
    if spool_pos is not None:
        data.mocap_pos[cell.ids.spool_mocap] = np.asarray(spool_pos, dtype=float)
    mujoco.mj_kinematics(model, data)
    return float(min(mujoco.mj_geomDistance(model, data, int(g1), int(g2), distmax, None)
                     for g1 in cell.ids.arm_collision_geoms
                     for g2 in (cell.ids.env_geoms if geoms is None else geoms)))


def _obstacle_geoms(cm) -> list[int]:
    """MuJoCo geoms of the clearance model's obstacles not in ``CLEARANCE_EXCLUDE``."""
    return [g for name, gs in zip(cm.obstacle_names, cm.obstacle_geoms, strict=True)
            if name not in CLEARANCE_EXCLUDE for g in gs]


def _native_episode(cell, ep: dict, ro: Rollouts, i: int, resolution: float, tol: float,
                    data, seed_index: int,
                    obstacle_geoms: Sequence[int] = ()) -> tuple[dict, list[dict]]:
    """Native replay and clearance of episode ``i``: its ``native`` record and disagreements.

    The clearance is compared at the JAX minimum of ``d_min`` (every geom) and, with
    ``obstacle_geoms``, at the JAX minimum of ``d_obstacles`` (those geoms only).
    """
    q, _ = ro.path(i)
    spool = ro.spool_pos[i]
    rep = native_replay(cell, q, spool, resolution, data)
    n = int(ro.steps[i]) + 1
    d_jax = ro.d_min[i, :n]
    k = int(np.argmin(d_jax))
    d_native = native_clearance(cell, q[k], spool, data)
    record = {"collision": rep.collision, "configs": rep.configs,
              "first_step": None if rep.first_step is None else float(rep.first_step),
              "contacts": [[c.arm_geom, c.env_geom, _number(c.dist)] for c in rep.contacts],
              "clearance_step": k, "min_clearance": _number(d_native)}
    where = {"seed_index": seed_index, "episode": i}
    out = []
    checks = [("all", k, float(d_jax[k]), d_native)]
    if len(obstacle_geoms):
        d_obst = ro.d_obstacles[i, :n]
        k_o = int(np.argmin(d_obst))
        d_native_o = native_clearance(cell, q[k_o], spool, data, geoms=obstacle_geoms)
        record.update(obstacle_step=k_o, min_clearance_obstacles=_number(d_native_o))
        checks.append(("obstacles", k_o, float(d_obst[k_o]), d_native_o))
    if rep.collision != ep["collision"]:
        if rep.collision:  # native only: where, and what the JAX model says at that step
            step = min(math.ceil(rep.first_step), n - 1)
            depth = min(c.dist for c in rep.contacts)
            out.append({**where, "kind": "collision_flag", "jax_collision": False,
                        "native_collision": True, "first_step": float(rep.first_step),
                        "between_steps": not float(rep.first_step).is_integer(),
                        "contacts": record["contacts"], "jax_d_min": _number(d_jax[step]),
                        "native_depth": _number(depth), "within_tol": bool(-depth <= tol)})
        else:  # JAX only: its penetration at the last configuration
            out.append({**where, "kind": "collision_flag", "jax_collision": True,
                        "native_collision": False, "first_step": None, "between_steps": False,
                        "contacts": [], "jax_d_min": _number(d_jax[-1]),
                        "native_d_min": _number(native_clearance(cell, q[-1], spool, data)),
                        "within_tol": bool(-d_jax[-1] <= tol)})
    for which, step, d_j, d_n in checks:
        if abs(d_n - d_j) > tol:
            out.append({**where, "kind": "clearance", "which": which, "step": step,
                        "jax_d_min": _number(d_j), "native_d_min": _number(d_n),
                        "difference": _number(d_j - d_n)})
    return record, out


# ----------------------------------------------------------------------------- aggregation
def confidence_interval(values: Sequence[float], level: float = 0.95) -> float | None:
    """Half-width of the t-distribution confidence interval of the mean of ``values``.

    ``t_{(1 + level) / 2, n - 1} * s / sqrt(n)`` with ``s`` the sample standard deviation
    (``ddof=1``); ``None`` for fewer than 2 values. Works elementwise on ``(n, k)`` input
    (returns a list).

    Example:
        >>> from textile_mjx import evaluate
        >>> round(evaluate.confidence_interval([1.0, 2.0, 3.0]), 4)   # t_{0.975,2} = 4.3027
        2.4841
    """
    from scipy import stats

    a = np.asarray(values, dtype=float)
    if a.shape[0] < 2:
        return None
    half = stats.t.ppf(0.5 + level / 2, a.shape[0] - 1) * a.std(axis=0, ddof=1) / math.sqrt(
        a.shape[0])
    return half.tolist() if np.ndim(half) else float(half)


def _mean(values: list):
    return np.mean(np.asarray(values, dtype=float), axis=0).tolist()


def seed_metrics(episodes: list[dict]) -> dict:
    """Means over ``episodes`` (per-episode dicts) and ``<name>_success`` over the successes."""
    names = [k for k in METRIC_UNITS if k in episodes[0] or k == "native_collision"]
    out = {}
    for name in names:
        if name == "native_collision":
            if episodes[0].get("native") is None:
                continue
            vals = [float(ep["native"]["collision"]) for ep in episodes]
        else:
            vals = [float(ep[name]) if isinstance(ep[name], bool) else ep[name]
                    for ep in episodes]
        out[name] = _mean(vals)
    succ = [ep for ep in episodes if ep["success"]]
    for name in SUCCESS_METRICS:
        out[f"{name}_success"] = _mean([ep[name] for ep in succ]) if succ else None
    return out


def aggregate(per_seed: list[dict]) -> dict:
    """Across seeds: ``{name: {"mean", "ci95", "n", "per_seed"}}`` of per-seed metric dicts.

    ``mean`` averages the seeds with a value (``null`` values, e.g. ``*_success`` of a seed
    without successes, are left out; ``n`` counts the rest); ``ci95`` is
    :func:`confidence_interval` over them (t-distribution over seeds).
    """
    out = {}
    for name in per_seed[0]:
        vals = [m[name] for m in per_seed]
        have = [v for v in vals if v is not None]
        out[name] = {"mean": _mean(have) if have else None,
                     "ci95": confidence_interval(have) if have else None,
                     "n": len(have), "per_seed": vals}
    return out


# ----------------------------------------------------------------------------- runs
def _check_episodes(episodes) -> int:
    if isinstance(episodes, bool) or not isinstance(episodes, (int, np.integer)) or episodes < 1:
        raise EvaluationInputError(f"episodes must be an integer >= 1, got {episodes!r}")
    return int(episodes)


def _run_paths(run_dir) -> tuple[Path, Path]:
    """(run directory, policy directory) of ``run_dir`` (the run or its ``policy/``)."""
    path = Path(run_dir)
    if not path.is_dir():
        raise RunNotFoundError(f"run directory not found: {path}")
    if (path / "policy" / "experiment.json").is_file():
        return path, path / "policy"
    if path.name == "policy" and (path / "experiment.json").is_file():
        return path.parent, path
    raise PolicyNotFoundError(f"{path} holds no saved policy (policy/experiment.json missing; "
                              "a run saves it when training ends)")


def _seed_params(policy_path: Path, like, seeds: int) -> list:
    """The policy parameters of every seed of a saved policy, restored in one read.

    ``like`` is one seed's parameters (from :func:`textile_mjx.train.load_policy`), which gives
    the structure; the checkpoint holds them stacked over the seeds.
    """
    import orbax.checkpoint as ocp

    abstract = jax.tree_util.tree_map(
        lambda x: jax.ShapeDtypeStruct((seeds,) + tuple(np.shape(x)), x.dtype), like)
    with ocp.StandardCheckpointer() as ckpt:
        stacked = ckpt.restore(Path(policy_path).resolve() / "params", abstract)
    return [jax.tree_util.tree_map(lambda x, i=i: x[i], stacked) for i in range(seeds)]


def _write_json(path: Path, obj: dict) -> None:
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(json.dumps(obj, allow_nan=False) + "\n")
    os.replace(tmp, path)


def evaluate_run(run_dir, episodes: int = DEFAULT_EPISODES, native_check: bool = True,
                 key: jax.Array | None = None, resolution: float = DEFAULT_RESOLUTION,
                 write: bool = True, log: Callable[[str], Any] | None = None) -> dict:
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

    Returns:
        The ``eval.json`` dict (schema in the module docstring).

    Raises:
        RunNotFoundError, PolicyNotFoundError, EvaluationInputError; NonFiniteError if a
        rollout or metric is NaN or infinite (nothing is written then).
    """
    from textile_mjx import train

    episodes = _check_episodes(episodes)
    run_path, policy_path = _run_paths(run_dir)
    log = log or (lambda _msg: None)
    first = train.load_policy(policy_path, 0)
    exp, env = first.experiment, first.env
    params = MetricParams.from_env(env)
    targets = common.held_out_targets(env, episodes)
    key = _default_key() if key is None else key
    cell = env.cell
    tol = float(env.clearance_model.spool_ring_error) + 1e-4
    data = mujoco.MjData(cell.model)
    obstacle_geoms = _obstacle_geoms(env.clearance_model)
    seeds, disagreements, configs = [], [], 0
    run_seed = _loaded_rollout_fn(env, exp)
    for s, seed_params in enumerate(_seed_params(policy_path, first.params, exp.run.seeds)):
        ro = _to_rollouts(run_seed(seed_params, targets, key), targets)
        eps = rollout_metrics(ro, params, env.clearance_model.obstacle_names)
        for i, ep in enumerate(eps):
            q, tcp = ro.path(i)
            ep["native"] = None
            if native_check:
                ep["native"], found = _native_episode(cell, ep, ro, i, resolution, tol, data, s,
                                                      obstacle_geoms)
                configs += ep["native"]["configs"]
                disagreements.extend(found)
            ep.update(episode=i, target=_json_value(ro.targets[i]),
                      spool_pos=_json_value(ro.spool_pos[i]), q=_json_value(q),
                      tcp=_json_value(tcp), d_min=_json_value(ro.d_min[i, :len(q)]))
        metrics = seed_metrics(eps)
        seeds.append({"seed_index": s, "metrics": metrics, "episodes": eps})
        log(f"seed {s}: success {metrics['success']:.2f}, collision {metrics['collision']:.2f}"
            + (f", native collision {metrics['native_collision']:.2f}" if native_check else ""))
    flagged = sorted({(d["seed_index"], d["episode"]) for d in disagreements})
    result = {
        "schema": SCHEMA_VERSION, "experiment": exp.name, "algorithm": exp.algorithm,
        "env": exp.env, "run_dir": str(run_path),
        "created": datetime.datetime.now(datetime.UTC).isoformat(timespec="seconds"),
        "episodes": episodes, "eval_seed": common.EVAL_SEED,
        "params": {"control_dt": float(env.cfg.control_dt),
                   "episode_length": int(env.cfg.episode_length),
                   "max_joint_speed": np.asarray(cell.task.max_joint_speed).tolist(),
                   "joint_names": joint_names(cell)},
        "units": dict(METRIC_UNITS),
        "seeds": seeds,
        "aggregate": aggregate([sd["metrics"] for sd in seeds]),
        "native": {"checked": bool(native_check), "resolution": float(resolution),
                   "clearance_tol": tol, "configs": configs, "count": len(flagged),
                   "episodes": [list(f) for f in flagged], "disagreements": disagreements},
    }
    if write:
        _write_json(run_path / EVAL_FILE, result)
    return result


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
