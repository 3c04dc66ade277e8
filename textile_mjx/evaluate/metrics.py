"""Path metrics of one path or a batch of rollouts, and their means over episodes and seeds."""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from textile_mjx import costs
from textile_mjx.evaluate.base import (
    _FLAGS,
    _PATH_KEYS,
    METRIC_UNITS,
    SUCCESS_METRICS,
    EvaluationInputError,
    NonFiniteError,
    _json_value,
    _number,
)
from textile_mjx.evaluate.rollouts import Rollouts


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


def path_metrics(q, tcp, params: MetricParams, d_min=None,
                 d_obstacles=None) -> dict[str, float | list[float]]:
    """Metrics of one path (each name and its equation: ``docs/notes/evaluation.md``).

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


def wilson(successes: float, n: int, z: float = 1.959964) -> tuple[float, float]:
    """Wilson score 95% interval of a binomial rate ``successes / n`` (nan, nan for n = 0).

    >>> [round(x, 3) for x in wilson(9, 10)]
    [0.596, 0.982]
    """
    if n <= 0:
        return (math.nan, math.nan)
    p = successes / n
    den = 1 + z * z / n
    mid = (p + z * z / (2 * n)) / den
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / den
    return (max(0.0, mid - half), min(1.0, mid + half))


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


