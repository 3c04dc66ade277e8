"""Differentiable, batched differential inverse kinematics in pure JAX (mink-style QP).

The paper's actions are TCP translations turned into joint angles by inverse kinematics
(Section 4, Eqs 8-11). One IK step is the QP of ``mink.solve_ik`` -- frame, posture and damping
tasks, configuration and velocity limits -- solved exactly by a fixed-step box active-set method
and differentiable through its KKT system. Kinematics come from a serial chain extracted from
the MjModel (hot path) or from MJX (reference), behind one interface.

Example:
    >>> import jax, jax.numpy as jnp
    >>> from textile_mjx import scene, ik
    >>> cell = scene.load_scene()
    >>> kin, spec = ik.cell_kinematics(cell), ik.default_spec(cell)
    >>> q = jnp.asarray(cell.task.home_qpos, jnp.float32)
    >>> goal = jnp.asarray(cell.task.A, jnp.float32) + jnp.array([0.0, 0.0, -0.02])
    >>> target = ik.tool_down_pose(goal, cell)
    >>> v = jax.jit(lambda q: ik.solve_ik(kin, spec, q, target, q, 0.01))(q)
    >>> v.shape
    (6,)
"""

from textile_mjx.ik.analytic import (
    BRANCH_LABELS,
    AnalyticIK,
    ArmGeometryError,
    IKBranches,
    build_analytic_ik,
    cell_analytic_ik,
    ik_branches,
)
from textile_mjx.ik.chain import Chain, ChainError, build_chain, chain_kinematics
from textile_mjx.ik.global_solve import solve_global
from textile_mjx.ik.kinematics import BACKENDS, KinematicsFn, UnknownBackendError, make_kinematics
from textile_mjx.ik.lie import Pose, mat_to_quat, quat_to_mat
from textile_mjx.ik.limits import (
    Bounds,
    ConfigurationLimit,
    Constraint,
    InvalidLimitError,
    VelocityLimit,
    as_constraint,
    combine_bounds,
    configuration_bounds,
    configuration_limit,
    velocity_bounds,
    velocity_limit,
)
from textile_mjx.ik.qp import DEFAULT_ITERATIONS, QPSolution, solve_box_qp
from textile_mjx.ik.solve import (
    IKSpec,
    ReachResult,
    build_qp,
    cell_kinematics,
    default_spec,
    integrate,
    pose_errors,
    solve_from_seeds,
    solve_ik,
    solve_ik_qp,
    solve_to_target,
    tool_down_pose,
    tool_down_rotation,
)
from textile_mjx.ik.tasks import (
    DampingTask,
    FrameTask,
    InvalidTaskError,
    Objective,
    PostureTask,
    damping_objective,
    damping_task,
    frame_error,
    frame_jacobian,
    frame_objective,
    frame_task,
    posture_objective,
    posture_task,
)

__all__ = [
    "BACKENDS",
    "BRANCH_LABELS",
    "AnalyticIK",
    "ArmGeometryError",
    "Bounds",
    "Chain",
    "ChainError",
    "ConfigurationLimit",
    "Constraint",
    "DEFAULT_ITERATIONS",
    "DampingTask",
    "FrameTask",
    "IKBranches",
    "IKSpec",
    "InvalidLimitError",
    "InvalidTaskError",
    "KinematicsFn",
    "Objective",
    "Pose",
    "PostureTask",
    "QPSolution",
    "ReachResult",
    "UnknownBackendError",
    "VelocityLimit",
    "as_constraint",
    "build_analytic_ik",
    "build_chain",
    "build_qp",
    "cell_analytic_ik",
    "cell_kinematics",
    "chain_kinematics",
    "combine_bounds",
    "configuration_bounds",
    "configuration_limit",
    "damping_objective",
    "damping_task",
    "default_spec",
    "frame_error",
    "frame_jacobian",
    "frame_objective",
    "frame_task",
    "ik_branches",
    "integrate",
    "make_kinematics",
    "mat_to_quat",
    "pose_errors",
    "posture_objective",
    "posture_task",
    "quat_to_mat",
    "solve_box_qp",
    "solve_from_seeds",
    "solve_global",
    "solve_ik",
    "solve_ik_qp",
    "solve_to_target",
    "tool_down_pose",
    "tool_down_rotation",
    "velocity_bounds",
    "velocity_limit",
]
