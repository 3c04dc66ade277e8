"""Joint-space pieces of the planning baselines, without OMPL: input checks, the collision-free
goal configuration at B, joint-path lengths and the default per-step joint motion.

:func:`goal_configuration` turns B (3,) [m] into joint angles: the eight closed-form
branches of the tool-down pose (:func:`textile_mjx.ik.analytic.ik_branches`, float64, yaw of
:func:`textile_mjx.native.tool_down_rotation`) are filtered -- reachable, inside the joint
range, MuJoCo forward kinematics within 1 mm / 0.5 deg of the pose, no penetrating contact with
the spool where the env puts it for this B (:func:`spool_position`: ``b - task.spool_to_B``)
-- and the one nearest ``q_ref`` (Euclidean, joint space) is kept.

Example:
    >>> from textile_mjx import scene
    >>> from textile_mjx.baselines import joint_space
    >>> cell = scene.load_scene()
    >>> q = joint_space.goal_configuration(cell, cell.task.B, cell.task.home_qpos)
    >>> q.shape
    (6,)
"""

from __future__ import annotations

import mujoco
import numpy as np

from textile_mjx import native
from textile_mjx._checks import positive_number
from textile_mjx.envs.config import ReachConfig
from textile_mjx.scene import Scene

__all__ = [
    "GOAL_POS_TOL",
    "GOAL_ROT_TOL",
    "GoalConfigurationError",
    "InvalidEndpointError",
    "PlanningInputError",
    "default_max_step",
    "goal_configuration",
    "joint_path_length",
    "spool_position",
]

#: Tolerances of the goal configuration's TCP pose by MuJoCo FK: position [m], rotation [rad].
GOAL_POS_TOL = 1e-3
GOAL_ROT_TOL = float(np.deg2rad(0.5))


class PlanningInputError(ValueError):
    """A bad argument of the planner: shape, non-finite value, or a parameter out of range."""


class InvalidEndpointError(PlanningInputError):
    """The start or goal configuration is outside the joint range or in collision."""


class GoalConfigurationError(PlanningInputError):
    """No IK branch puts the TCP at B tool-down within the joint range and collision-free."""


# ---------------------------------------------------------------------------------------------
# Inputs


def _vector(name: str, value, size: int) -> np.ndarray:
    a = np.asarray(value, dtype=float)
    if a.shape != (size,):
        raise PlanningInputError(f"{name} must have shape ({size},), got {a.shape}")
    if not np.all(np.isfinite(a)):
        raise PlanningInputError(f"{name} holds non-finite values: {a.tolist()}")
    return a


def _positive(name: str, value) -> float:
    return positive_number(name, value, PlanningInputError)


def _joint_steps(name: str, value) -> np.ndarray:
    """(6,) positive finite joint increments [rad] from a number or a (6,) array."""
    a = np.asarray(value, dtype=float)
    a = _vector(name, np.full(6, a) if a.ndim == 0 else a, 6)
    if not np.all(a > 0):
        raise PlanningInputError(f"{name} must be > 0 rad, got {a.tolist()}")
    return a


def spool_position(cell: Scene, b) -> np.ndarray:
    """Spool body origin (3,) [m] for the target ``b`` (3,) [m], as the env places it.

    The env puts the spool below B by the cell's fixed offset: ``b - cell.task.spool_to_B``
    (``spool_to_B`` = (0, 0, 0.3) m in the shipped cell: B is 0.3 m above the spool's bottom
    centre).
    """
    return _vector("b", b, 3) - cell.task.spool_to_B


def default_max_step(cell: Scene, control_dt: float | None = None) -> np.ndarray:
    """(6,) [rad]: Table 2's joint speed [rad/s] x ``control_dt`` [s] (default: the env's)."""
    dt = ReachConfig().control_dt if control_dt is None else _positive("control_dt", control_dt)
    return np.asarray(cell.task.max_joint_speed, dtype=float) * dt


def joint_path_length(q) -> float:
    """Joint-space length of a path ``q`` (n, 6) [rad]: the sum of its Euclidean steps."""
    q = np.asarray(q, dtype=float)
    return float(np.sum(np.linalg.norm(np.diff(q, axis=0), axis=1)))


class _Validity:
    """State validity: inside the joint range and no penetrating contact; counts its calls."""

    def __init__(self, cell: Scene, spool_pos: np.ndarray, data: mujoco.MjData):
        self.cell, self.spool_pos, self.data = cell, spool_pos, data
        self.lower, self.upper = cell.task.joint_lower, cell.task.joint_upper
        self.calls = 0

    def in_range(self, q: np.ndarray) -> bool:
        return bool(np.all(q >= self.lower) and np.all(q <= self.upper))

    def contacts(self, q: np.ndarray) -> list[native.Contact]:
        return native.arm_contacts(self.cell, q, self.spool_pos, data=self.data)

    def __call__(self, q: np.ndarray) -> bool:
        self.calls += 1
        return self.in_range(q) and not self.contacts(q)


def _endpoint(name: str, q, validity: _Validity) -> np.ndarray:
    q = _vector(name, q, 6)
    if not validity.in_range(q):
        lo, hi = validity.lower, validity.upper
        bad = [f"J{j + 1} = {q[j]:.6g} not in [{lo[j]:.6g}, {hi[j]:.6g}]"
               for j in range(6) if not lo[j] <= q[j] <= hi[j]]
        raise InvalidEndpointError(f"{name} is outside the joint range: {'; '.join(bad)}")
    found = validity.contacts(q)
    if found:
        pairs = ", ".join(f"{c.arm_geom}-{c.env_geom} ({c.dist * 1e3:.2f} mm)" for c in found)
        raise InvalidEndpointError(f"{name} is in collision: {pairs}")
    return q


# ---------------------------------------------------------------------------------------------
# Goal configuration


#: Jitted closed-form IK per scene: ``id(cell) -> (cell, fn)`` (the entry keeps its scene alive,
#: so the id is not reused while it is cached).
_BRANCH_SOLVERS: dict = {}


def _branch_solver(cell: Scene):
    """Jitted ``(quat, pos, q_ref) -> IKBranches`` for ``cell`` (built once per scene)."""
    entry = _BRANCH_SOLVERS.get(id(cell))
    if entry is None or entry[0] is not cell:
        import jax

        from textile_mjx.ik import analytic
        from textile_mjx.ik.lie import Pose

        aik = analytic.cell_analytic_ik(cell)
        fn = jax.jit(lambda quat, pos, q_ref: analytic.ik_branches(aik, Pose(quat, pos), q_ref))
        entry = _BRANCH_SOLVERS[id(cell)] = (cell, fn)
    return entry[1]


def _ik_branches(cell: Scene, pos: np.ndarray, rot: np.ndarray, q_ref: np.ndarray):
    """(8, 6) closed-form joint solutions [rad] and their (8,) ``valid`` flags, in float64."""
    import jax
    import jax.numpy as jnp

    from textile_mjx.ik.lie import mat_to_quat

    solve = _branch_solver(cell)
    with jax.enable_x64(True):
        br = solve(mat_to_quat(jnp.asarray(rot)), jnp.asarray(pos), jnp.asarray(q_ref))
        return np.asarray(br.q, dtype=float), np.asarray(br.valid)


def _pose_error(cell: Scene, data: mujoco.MjData, q: np.ndarray, pos, rot) -> tuple[float, float]:
    """TCP position [m] and rotation [rad] error of ``q`` by MuJoCo FK (``mj_kinematics``)."""
    data.qpos[cell.ids.arm_qpos] = q
    mujoco.mj_kinematics(cell.model, data)
    site = cell.ids.tcp_site
    dp = float(np.linalg.norm(data.site_xpos[site] - pos))
    rel = data.site_xmat[site].reshape(3, 3).T @ rot
    return dp, float(np.arccos(np.clip((np.trace(rel) - 1.0) / 2.0, -1.0, 1.0)))


def goal_configuration(cell: Scene, b, q_ref=None, spool_pos=None,
                       data: mujoco.MjData | None = None) -> np.ndarray:
    """Joint angles (6,) [rad] with the TCP at ``b``, tool vertical-down, the branch nearest
    ``q_ref``.

    The candidates are the closed-form IK branches of the pose (``b``,
    :func:`textile_mjx.native.tool_down_rotation` of ``b``); a candidate must be reachable,
    inside the joint range, within ``GOAL_POS_TOL`` (1 mm) and ``GOAL_ROT_TOL`` (0.5 deg) of
    the pose by MuJoCo forward kinematics, and free of penetrating contacts with the spool at
    ``spool_pos``. Of those, the one with the smallest ``||q - q_ref||_2`` is returned.

    Args:
        cell: the loaded scene.
        b: (3,) TCP target [m] (a point of Region 1 for the task).
        q_ref: (6,) [rad] reference configuration (the start); default ``cell.task.home_qpos``.
        spool_pos: (3,) spool body origin [m]; default :func:`spool_position` of ``b``.
        data: an ``MjData`` of ``cell.model`` to reuse (default: a fresh one).

    Raises:
        PlanningInputError: a shape is wrong or a value is not finite.
        GoalConfigurationError: no branch passes (the message gives each branch's reason).
    """
    b = _vector("b", b, 3)
    q_ref = cell.task.home_qpos if q_ref is None else _vector("q_ref", q_ref, 6)
    spool_pos = spool_position(cell, b) if spool_pos is None else _vector("spool_pos",
                                                                         spool_pos, 3)
    data = mujoco.MjData(cell.model) if data is None else data
    rot = native.tool_down_rotation(b)
    branches, valid = _ik_branches(cell, b, rot, q_ref)
    validity = _Validity(cell, spool_pos, data)
    lo, hi = cell.task.joint_lower, cell.task.joint_upper
    found, reasons = [], []
    for i, (q, ok) in enumerate(zip(branches, valid, strict=True)):
        q = np.clip(q, lo, hi)  # the analytic range test allows a few ulp outside
        if not ok:
            reasons.append(f"branch {i}: unreachable or outside the joint range")
            continue
        dp, dr = _pose_error(cell, data, q, b, rot)
        if not (dp <= GOAL_POS_TOL and dr <= GOAL_ROT_TOL):
            reasons.append(f"branch {i}: FK misses the pose by {dp * 1e3:.3g} mm, "
                           f"{np.rad2deg(dr):.3g} deg")
            continue
        contacts = validity.contacts(q)
        if contacts:
            reasons.append(f"branch {i}: in collision ({contacts[0].arm_geom}-"
                           f"{contacts[0].env_geom})")
            continue
        found.append(q)
    if not found:
        raise GoalConfigurationError(f"no collision-free tool-down configuration at B = "
                                     f"{b.tolist()}: {'; '.join(reasons)}")
    return min(found, key=lambda q: float(np.linalg.norm(q - q_ref)))
