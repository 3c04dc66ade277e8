"""Differential inverse kinematics: one QP step (``solve_ik``) and K steps to a pose.

One step (mink's ``solve_ik``): at joint angles ``q`` (n,) [rad] build

    H = H_frame + H_posture + H_damping + damping I,   c = c_frame + c_posture
    lower <= dq <= upper   (configuration limit with gain, Table 2 speed x dt)

solve the box QP (:mod:`textile_mjx.ik.qp`) and return ``v = dq / dt`` [rad/s]. This is the
paper's IK action map (Eqs 8-11, Fig. 4): the target pose is the current tool pose moved by
the action's TCP translation, and the posture task resolves the non-uniqueness of the IK
solution by preferring the solution near a nominal posture.

:func:`solve_to_target` runs ``steps`` such steps (``lax.scan``) with ``dt = horizon / steps``,
so the velocity limit bounds the joint motion over the whole horizon; it returns the final
angles, the remaining position/orientation errors and flags. Everything jits and vmaps.

Example:
    >>> import jax.numpy as jnp
    >>> from textile_mjx import scene
    >>> from textile_mjx.ik import solve
    >>> cell = scene.load_scene()
    >>> spec, kin = solve.default_spec(cell), solve.cell_kinematics(cell)
    >>> q0 = jnp.asarray(cell.task.home_qpos, jnp.float32)
    >>> target = solve.tool_down_pose(jnp.asarray(cell.task.B, jnp.float32), cell)
    >>> out = solve.solve_to_target(kin, spec, q0, target, q0, horizon=2.0, steps=40)
    >>> bool(out.reached), bool(out.position_error < 1e-3)
    (True, True)
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from textile_mjx.ik import limits as lim
from textile_mjx.ik import tasks as tk
from textile_mjx.ik.kinematics import KinematicsFn, make_kinematics
from textile_mjx.ik.lie import Pose, axis_angle_quat, mat_to_quat, quat_mul, so3_log
from textile_mjx.ik.qp import DEFAULT_ITERATIONS, QPSolution, solve_box_qp
from textile_mjx.precision import highest

__all__ = [
    "IKSpec",
    "ReachResult",
    "build_qp",
    "cell_kinematics",
    "default_spec",
    "integrate",
    "pose_errors",
    "solve_ik",
    "solve_ik_qp",
    "pick_best",
    "refine_seeds",
    "solve_from_seeds",
    "solve_to_target",
    "tool_down_pose",
    "tool_down_rotation",
]


class IKSpec(NamedTuple):
    """Everything but the state and targets of one IK step (a pytree of constants).

    ``damping`` is mink's ``solve_ik(damping=...)``: added to the diagonal of ``H``.
    A zero cost switches a task off; an infinite speed switches the velocity limit off.
    """

    frame: tk.FrameTask
    posture: tk.PostureTask
    damping_task: tk.DampingTask
    config_limit: lim.ConfigurationLimit
    velocity_limit: lim.VelocityLimit
    damping: float = 1e-12
    qp_iterations: int = DEFAULT_ITERATIONS


def default_spec(
    cell,
    position_cost=1.0,
    orientation_cost=1.0,
    lm_damping=1e-2,
    posture_cost=1e-2,
    damping_cost=0.0,
    damping=1e-6,
    config_gain=0.95,
    min_distance_from_limits=0.0,
    qp_iterations=DEFAULT_ITERATIONS,
) -> IKSpec:
    """The cell's IK: TCP frame task, posture task, Table 2 speed and joint range limits.

    Args:
        cell: a :class:`textile_mjx.scene.Scene` (joint range and speeds are read from it).
        position_cost [1/m], orientation_cost [1/rad]: frame task costs.
        lm_damping: frame task Levenberg-Marquardt scale (finite steps to unreachable targets).
        posture_cost [1/rad], damping_cost: posture and velocity damping task costs.
        damping: uniform regularisation added to ``H``.
    """
    return IKSpec(
        frame=tk.frame_task(position_cost, orientation_cost, 1.0, lm_damping),
        posture=tk.posture_task(posture_cost),
        damping_task=tk.damping_task(damping_cost),
        config_limit=lim.configuration_limit(
            cell.task.joint_lower, cell.task.joint_upper, config_gain, min_distance_from_limits
        ),
        velocity_limit=lim.velocity_limit(cell.task.max_joint_speed),
        damping=float(damping),
        qp_iterations=int(qp_iterations),
    )


def cell_kinematics(cell, backend: str = "chain") -> KinematicsFn:
    """Kinematics of the cell's TCP site (see :func:`textile_mjx.ik.kinematics.make_kinematics`)."""
    return make_kinematics(cell.model, cell.ids.tcp_site, backend)


def build_qp(kin: KinematicsFn, spec: IKSpec, q, target: Pose, posture_target, dt):
    """The IK QP at ``q`` (n,): ``(Objective(H, c), Bounds, feasible)`` over ``dq`` [rad]."""
    pose, jac = kin(q)
    n = q.shape[0]
    obj = tk.add_objectives(
        tk.frame_objective(spec.frame, pose, jac, target),
        tk.posture_objective(spec.posture, q, posture_target),
        tk.damping_objective(spec.damping_task, q),
    )
    obj = tk.Objective(obj.H + spec.damping * jnp.eye(n, dtype=q.dtype), obj.c)
    bounds, feasible = lim.combine_bounds(
        lim.configuration_bounds(spec.config_limit, q),
        lim.velocity_bounds(spec.velocity_limit, dt, q.dtype),
    )
    return obj, bounds, feasible


@highest
def solve_ik_qp(
    kin, spec, q, target, posture_target, dt
) -> tuple[jax.Array, QPSolution, jax.Array]:
    """As :func:`solve_ik`, also returning the :class:`QPSolution` of ``dq`` and ``feasible``."""
    obj, bounds, feasible = build_qp(kin, spec, q, target, posture_target, dt)
    sol = solve_box_qp(obj.H, obj.c, bounds.lower, bounds.upper, spec.qp_iterations)
    return sol.x / dt, sol, feasible


@highest
def solve_ik(kin: KinematicsFn, spec: IKSpec, q, target: Pose, posture_target, dt) -> jax.Array:
    """Joint velocity (n,) [rad/s] of one differential IK step (mink's ``solve_ik``).

    Args:
        kin: kinematics of the controlled site (closed over; :func:`cell_kinematics`).
        spec: tasks and limits (:func:`default_spec`).
        q: (n,) joint angles [rad].
        target: site target :class:`Pose` (quat (4,), pos (3,) [m]) in the world.
        posture_target: (n,) nominal joint angles [rad] of the posture task.
        dt: step duration [s]; velocity bounds are ``max_velocity * dt``.
    """
    return solve_ik_qp(kin, spec, q, target, posture_target, dt)[0]


def integrate(q: jax.Array, v: jax.Array, dt, spec: IKSpec | None = None) -> jax.Array:
    """``q + v dt`` (n,) [rad]; with ``spec``, clipped to the joint range against rounding."""
    out = q + v * dt
    if spec is not None:
        out = jnp.clip(
            out,
            jnp.asarray(spec.config_limit.lower, q.dtype),
            jnp.asarray(spec.config_limit.upper, q.dtype),
        )
    return out


def pose_errors(pose: Pose, target: Pose) -> tuple[jax.Array, jax.Array]:
    """Position error [m] and orientation error [rad] (angle of ``R^T R_target``) of ``pose``."""
    rel = quat_mul(
        jnp.asarray(pose.quat) * jnp.array([1, -1, -1, -1], pose.quat.dtype), target.quat
    )
    w = so3_log(rel)
    return jnp.linalg.norm(pose.pos - target.pos), jnp.sqrt(w @ w + jnp.finfo(w.dtype).tiny)


class ReachResult(NamedTuple):
    """Outcome of :func:`solve_to_target` (one arm; leading axes under vmap).

    ``q`` (n,) [rad] final angles; ``position_error`` [m], ``orientation_error`` [rad];
    ``reached``: within tolerances; ``finite``: no NaN/inf met (else ``q`` is the last finite);
    ``qp_converged``: every QP passed its KKT check; ``feasible``: ``q`` started in range.
    """

    q: jax.Array
    position_error: jax.Array
    orientation_error: jax.Array
    reached: jax.Array
    finite: jax.Array
    qp_converged: jax.Array
    feasible: jax.Array


@highest
def solve_to_target(
    kin: KinematicsFn,
    spec: IKSpec,
    q,
    target: Pose,
    posture_target,
    horizon: float = 0.1,
    steps: int = 10,
    pos_tol: float = 1e-3,
    rot_tol: float = float(np.deg2rad(0.5)),
) -> ReachResult:
    """Run ``steps`` IK steps of ``dt = horizon / steps`` [s] from ``q`` towards ``target``.

    The joint motion over the horizon respects ``max_velocity * horizon`` and the joint range.
    An unreachable target gives the best effort found and ``reached == False``, never NaN.
    """
    dt = horizon / steps

    def step(carry, _):
        qc, finite, conv, feas = carry
        v, sol, feasible = solve_ik_qp(kin, spec, qc, target, posture_target, dt)
        qn = integrate(qc, v, dt, spec)
        ok = jnp.all(jnp.isfinite(qn))
        return (jnp.where(ok, qn, qc), finite & ok, conv & sol.converged, feas & feasible), None

    true = jnp.ones((), bool)
    (qf, finite, conv, feas), _ = jax.lax.scan(step, (q, true, true, true), None, length=steps)
    pe, oe = pose_errors(kin(qf)[0], target)
    return ReachResult(qf, pe, oe, (pe <= pos_tol) & (oe <= rot_tol) & finite, finite, conv, feas)


@highest
def solve_from_seeds(
    kin: KinematicsFn,
    spec: IKSpec,
    seeds,
    target: Pose,
    posture_target,
    horizon: float = 0.1,
    steps: int = 10,
    pos_tol: float = 1e-3,
    rot_tol: float = float(np.deg2rad(0.5)),
) -> ReachResult:
    """:func:`solve_to_target` from each of ``seeds`` (S, n) [rad]; the best result is returned.

    Differential IK converges locally; restarting from a few postures (e.g. the current one and
    ``cell.task.home_qpos``) makes far targets reliable. Best = reached first, then the smallest
    ``position_error / pos_tol + orientation_error / rot_tol``.
    """
    postures = jnp.broadcast_to(jnp.asarray(posture_target), jnp.shape(seeds))
    out = refine_seeds(kin, spec, seeds, postures, target, horizon, steps, pos_tol, rot_tol)
    return pick_best(out, out.position_error / pos_tol + out.orientation_error / rot_tol)


def refine_seeds(kin, spec, seeds, postures, target: Pose, horizon, steps, pos_tol,
                 rot_tol) -> ReachResult:
    """:func:`solve_to_target` from every seed (S, n) with its posture target (S, n), batched."""
    return jax.vmap(
        lambda q0, qp: solve_to_target(kin, spec, q0, target, qp, horizon, steps, pos_tol, rot_tol)
    )(seeds, postures)


def pick_best(out: ReachResult, key: jax.Array) -> ReachResult:
    """The result (of S) with the smallest ``key`` (S,) among reached ones, else among finite."""
    key = jnp.where(out.reached, key, key + 1e6)
    best = jnp.argmin(jnp.where(out.finite & jnp.isfinite(key), key, jnp.inf))
    return jax.tree.map(lambda a: a[best], out)


def tool_down_rotation(cell, yaw=0.0) -> jax.Array:
    """TCP rotation (3, 3) with the tool vertical-down (site z = world -z), turned by ``yaw`` [rad].

    ``yaw = 0`` is the home orientation ``cell.task.home_tcp_rot``; ``yaw`` turns it about world z.
    """
    base = jnp.asarray(cell.task.home_tcp_rot)
    c, s = jnp.cos(yaw), jnp.sin(yaw)
    rz = jnp.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]], dtype=base.dtype)
    return rz @ base


def tool_down_pose(pos: jax.Array, cell, yaw=0.0) -> Pose:
    """Target :class:`Pose` at ``pos`` (3,) [m] with the tool vertical-down (see above)."""
    base = mat_to_quat(jnp.asarray(cell.task.home_tcp_rot, pos.dtype))
    turn = axis_angle_quat(jnp.array([0.0, 0.0, 1.0], pos.dtype), jnp.asarray(yaw, pos.dtype))
    return Pose(quat_mul(turn, base), pos)
