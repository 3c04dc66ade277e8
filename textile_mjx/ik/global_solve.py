"""Global inverse kinematics: the closed-form branches refined by the differential IK.

Differential IK from one start is local (it stalls at joint limits for about half of random
start/target pairs on this arm). :func:`solve_global` seeds it with all eight closed-form
solutions of :mod:`textile_mjx.ik.analytic` plus the start, so every reachable in-range target
has a seed at (or, clipped, next to) a solution, and picks among the reached results the one
closest to the start -- the paper's answer to the "multiple-solution conflict" (Section 4,
Fig. 3): prefer the solution whose joint change ``||theta_t - theta_{t-1}||`` (Eq. 12) is least.
"""

from __future__ import annotations

import jax.numpy as jnp
import numpy as np

from textile_mjx.ik.analytic import AnalyticIK, ik_branches
from textile_mjx.ik.kinematics import KinematicsFn
from textile_mjx.ik.lie import Pose
from textile_mjx.ik.solve import IKSpec, ReachResult, pick_best, refine_seeds

__all__ = ["solve_global"]


def solve_global(
    kin: KinematicsFn,
    spec: IKSpec,
    aik: AnalyticIK,
    q_start,
    target: Pose,
    posture_target,
    horizon: float = 0.1,
    steps: int = 4,
    pos_tol: float = 1e-3,
    rot_tol: float = float(np.deg2rad(0.5)),
) -> ReachResult:
    """Reach ``target`` from ``q_start`` by refining all closed-form branches (global IK).

    Seeds: the eight :func:`ik_branches` solutions (wrapped nearest ``q_start``, clipped into
    the range) and ``q_start`` itself, each refined by :func:`~textile_mjx.ik.solve.
    solve_to_target` (the same QP, limits and tolerances as elsewhere; a branch seed uses its own
    angles as posture target so the posture task holds the branch, the start seed uses
    ``posture_target``). Budget: 9 seeds x ``steps`` QP steps of ``horizon / steps`` [s].

    Selection (the paper's branch choice, Section 4 and the stability term of Eq. 12): among the
    reached results the one with the smallest joint-space distance ``||q - q_start||_2``; if none
    is reached, the smallest ``position_error / pos_tol + orientation_error / rot_tol``.

    Args:
        kin, spec: kinematics and IK spec (:func:`~textile_mjx.ik.solve.cell_kinematics`,
            :func:`~textile_mjx.ik.solve.default_spec`), ``aik`` from :func:`build_analytic_ik`.
        q_start: (6,) [rad] current joint angles; ``posture_target`` (6,) [rad].
        target: TCP :class:`Pose` (quat (4,) wxyz, pos (3,) [m]).
        horizon [s], steps: refinement budget per seed; ``pos_tol`` [m], ``rot_tol`` [rad].

    Returns:
        The chosen :class:`~textile_mjx.ik.solve.ReachResult` (q (6,) [rad], errors, flags).

    Example:
        >>> import jax, jax.numpy as jnp
        >>> from textile_mjx import scene
        >>> from textile_mjx.ik import analytic, global_solve, solve
        >>> cell = scene.load_scene()
        >>> kin, spec = solve.cell_kinematics(cell), solve.default_spec(cell)
        >>> aik = analytic.cell_analytic_ik(cell)
        >>> q0 = jnp.asarray(cell.task.home_qpos, jnp.float32)
        >>> target = solve.tool_down_pose(jnp.asarray(cell.task.B, jnp.float32), cell)
        >>> out = jax.jit(lambda q: global_solve.solve_global(kin, spec, aik, q, target, q))(q0)
        >>> bool(out.reached), bool(out.position_error < 1e-3)
        (True, True)
    """
    q_start = jnp.asarray(q_start)
    dt = q_start.dtype
    lo, hi = jnp.asarray(spec.config_limit.lower, dt), jnp.asarray(spec.config_limit.upper, dt)
    target = Pose(jnp.asarray(target.quat, dt), jnp.asarray(target.pos, dt))
    branches = jnp.clip(ik_branches(aik, target, q_start).q, lo, hi)
    seeds = jnp.concatenate([branches, q_start[None]])
    postures = jnp.concatenate([branches, jnp.asarray(posture_target, dt)[None]])
    out = refine_seeds(kin, spec, seeds, postures, target, horizon, steps, pos_tol, rot_tol)
    score = out.position_error / pos_tol + out.orientation_error / rot_tol
    return pick_best(out, jnp.where(out.reached, jnp.linalg.norm(out.q - q_start, axis=1), score))
