"""Differential-IK tasks as pure functions: each yields a quadratic ``Objective(H, c)``.

For a task with error ``e(q)`` (k,), Jacobian ``J`` (k, n), cost vector ``w`` (k,), gain
``alpha`` and Levenberg-Marquardt scale ``lm``, the contribution to the QP over the
displacement ``dq`` (n,) is mink's (``mink.tasks.Task``)::

    r = -alpha * w * e,   A = w[:, None] * J,   mu = lm * r.r
    H = A^T A + mu I,     c = -A^T r                  (so  1/2 dq^T H dq + c^T dq)

which is ``1/2 ||J dq + alpha e||^2_W`` plus the LM term. The paper's IK step (Eqs 8-11, Fig. 4)
turns a tool-point displacement into joint angles; the frame task is that step, the posture task
chooses among the multiple IK solutions (the paper's non-uniqueness) by pulling towards a nominal
posture, and the damping task keeps joint velocities small near singularities.

Tasks are pytrees of parameters; targets are explicit arguments.

Example:
    >>> import jax.numpy as jnp
    >>> from textile_mjx.ik import tasks
    >>> t = tasks.posture_task(cost=1e-2)
    >>> obj = tasks.posture_objective(t, jnp.zeros(6), jnp.full(6, 0.1))
    >>> obj.H.shape, round(float(obj.c[0]), 8)
    ((6, 6), -1e-05)
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from textile_mjx.ik.lie import Pose, pose_inverse, pose_mul, quat_to_mat, se3_ljacinv, se3_log

__all__ = [
    "DampingTask",
    "FrameTask",
    "InvalidTaskError",
    "Objective",
    "PostureTask",
    "add_objectives",
    "body_jacobian",
    "damping_objective",
    "damping_task",
    "frame_error",
    "frame_jacobian",
    "frame_objective",
    "frame_task",
    "posture_objective",
    "posture_task",
]


class InvalidTaskError(ValueError):
    """A task parameter is out of range (negative cost, gain outside [0, 1], ...)."""


class Objective(NamedTuple):
    """Quadratic objective ``1/2 dq^T H dq + c^T dq``: ``H`` (n, n), ``c`` (n,)."""

    H: jax.Array
    c: jax.Array


def add_objectives(*objectives: Objective) -> Objective:
    """Sum of objectives (``H`` and ``c`` added term by term)."""
    return Objective(sum(o.H for o in objectives), sum(o.c for o in objectives))


def _residual_objective(error, jacobian, cost, gain, lm_damping) -> Objective:
    r = -gain * cost * error
    a = cost[:, None] * jacobian
    mu = lm_damping * (r @ r)
    n = jacobian.shape[1]
    return Objective(a.T @ a + mu * jnp.eye(n, dtype=a.dtype), -(r @ a))


def _check(cost: np.ndarray, gain: float, lm_damping: float, name: str) -> None:
    if not np.all(np.isfinite(cost)) or np.any(cost < 0):
        raise InvalidTaskError(f"{name}: costs must be finite and >= 0, got {cost}")
    if not 0.0 <= gain <= 1.0:
        raise InvalidTaskError(f"{name}: gain must be in [0, 1], got {gain}")
    if not lm_damping >= 0.0:
        raise InvalidTaskError(f"{name}: lm_damping must be >= 0, got {lm_damping}")


class FrameTask(NamedTuple):
    """Pose of a site: ``position_cost`` (3,) [1/m], ``orientation_cost`` (3,) [1/rad]."""

    position_cost: np.ndarray
    orientation_cost: np.ndarray
    gain: float = 1.0
    lm_damping: float = 0.0


def frame_task(position_cost=1.0, orientation_cost=1.0, gain=1.0, lm_damping=0.0) -> FrameTask:
    """A :class:`FrameTask`; scalar costs are broadcast to the 3 axes (of the site frame).

    Raises:
        InvalidTaskError: negative or non-finite cost, gain outside [0, 1], negative lm_damping.
    """
    pc = np.broadcast_to(np.asarray(position_cost, np.float64), (3,)).copy()
    oc = np.broadcast_to(np.asarray(orientation_cost, np.float64), (3,)).copy()
    _check(np.concatenate([pc, oc]), gain, lm_damping, "frame task")
    return FrameTask(pc, oc, float(gain), float(lm_damping))


def body_jacobian(pose: Pose, jac_world: jax.Array) -> jax.Array:
    """Body-frame twist Jacobian (6, n) from the world-aligned one (as mink's frame Jacobian)."""
    rt = quat_to_mat(pose.quat).T
    return jnp.concatenate([rt @ jac_world[:3], rt @ jac_world[3:]], axis=0)


def frame_error(pose: Pose, target: Pose) -> jax.Array:
    """Frame error (6,) ``(v [m], omega [rad])``: ``log(T_frame^-1 T_target)`` (right-minus)."""
    return se3_log(pose_mul(pose_inverse(pose), target))


def frame_jacobian(pose: Pose, jac_world: jax.Array, target: Pose) -> jax.Array:
    """Derivative (6, n) of :func:`frame_error` w.r.t. ``q``: ``-Jlog(T_target^-1 T) J_body``."""
    e = frame_error(pose, target)
    return -se3_ljacinv(e) @ body_jacobian(pose, jac_world)


def frame_objective(task: FrameTask, pose: Pose, jac_world: jax.Array, target: Pose) -> Objective:
    """QP objective of a frame task at site ``pose`` with world Jacobian ``jac_world`` (6, n)."""
    dt = jac_world.dtype
    # The barrier keeps XLA from re-computing the error inside every consumer fusion.
    e = jax.lax.optimization_barrier(frame_error(pose, target))
    jac = -se3_ljacinv(e) @ body_jacobian(pose, jac_world)
    cost = jnp.concatenate(
        [jnp.asarray(task.position_cost, dt), jnp.asarray(task.orientation_cost, dt)]
    )
    return _residual_objective(e, jac, cost, task.gain, task.lm_damping)


class PostureTask(NamedTuple):
    """Pull towards a nominal posture: ``cost`` (n,) or scalar [1/rad]."""

    cost: np.ndarray
    gain: float = 1.0
    lm_damping: float = 0.0


def posture_task(cost=1e-3, gain=1.0, lm_damping=0.0) -> PostureTask:
    """A :class:`PostureTask` (``cost`` scalar or per joint).

    Raises:
        InvalidTaskError: as :func:`frame_task`.
    """
    cost = np.atleast_1d(np.asarray(cost, np.float64)).copy()
    _check(cost, gain, lm_damping, "posture task")
    return PostureTask(cost, float(gain), float(lm_damping))


def posture_objective(task: PostureTask, q: jax.Array, target_q: jax.Array) -> Objective:
    """QP objective pulling ``q`` (n,) [rad] towards ``target_q`` (n,): error ``q - q*``, J = I."""
    n = q.shape[0]
    cost = jnp.broadcast_to(jnp.asarray(task.cost, q.dtype), (n,))
    return _residual_objective(
        q - target_q, jnp.eye(n, dtype=q.dtype), cost, task.gain, task.lm_damping
    )


class DampingTask(NamedTuple):
    """Velocity damping: ``cost`` (n,) or scalar; adds ``diag(cost^2)`` to ``H``."""

    cost: np.ndarray


def damping_task(cost=1e-3) -> DampingTask:
    """A :class:`DampingTask` (mink's ``DampingTask``: zero error, identity Jacobian).

    Raises:
        InvalidTaskError: negative or non-finite cost.
    """
    cost = np.atleast_1d(np.asarray(cost, np.float64)).copy()
    _check(cost, 0.0, 0.0, "damping task")
    return DampingTask(cost)


def damping_objective(task: DampingTask, q: jax.Array) -> Objective:
    """QP objective ``1/2 sum cost_i^2 dq_i^2`` (``q`` (n,) only gives size and dtype)."""
    n = q.shape[0]
    cost = jnp.broadcast_to(jnp.asarray(task.cost, q.dtype), (n,))
    return Objective(jnp.diag(cost * cost), jnp.zeros(n, q.dtype))
