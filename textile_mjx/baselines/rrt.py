"""RRT-Connect in joint space (OMPL) with native-MuJoCo collision checking: a classical baseline.

What a roboticist would try before RL: sample-based planning from the start configuration to an
IK solution at B, then shortcutting. Nothing here is learnt or jit-compiled; it runs on the CPU.

Goal. :func:`goal_configuration` turns B (3,) [m] into joint angles: the eight closed-form
branches of the tool-down pose (:func:`textile_mjx.ik.analytic.ik_branches`, float64, yaw of
:func:`textile_mjx.native.tool_down_rotation`) are filtered -- reachable, inside the joint
range, MuJoCo forward kinematics within 1 mm / 0.5 deg of the pose, no penetrating contact with
the spool where the env puts it for this B (:func:`spool_position`: ``b - task.spool_to_B``)
-- and the one nearest ``q_ref`` (Euclidean, joint space) is kept.

Planning. :func:`plan_rrt_connect` runs OMPL's ``RRTConnect`` in the 6-D box of the model's
joint range (``RealVectorStateSpace``, Euclidean metric). A configuration is valid when it is
inside that box and :func:`textile_mjx.native.arm_contacts` finds no penetrating contact (one
``MjData`` reused). Motions are checked by a discrete validator that tests exactly the
configurations the evaluator's replay will test on the returned path: an edge is cut as the
output is (pieces of at most ``max_step`` per joint), and each piece as
:func:`textile_mjx.evaluate.replay.native_replay` cuts it (``ceil(max_j |dq_j| / resolution)``
equal parts, the same float operations), so a path that OMPL accepts passes ``native_replay``
at the same ``resolution`` by construction. (OMPL's stock ``DiscreteMotionValidator`` at the
same spacing checks other points of the segment and can miss a grazing contact that the replay
then finds: seen once while this was written, a finger 0.09 mm into a beam.) The configurations
of an edge are tested end point first, then coarse to fine, so a blocked edge fails early, as
OMPL's validator does.

Simplification. OMPL's ``PathSimplifier``: the rope shortcut (``ropeShortcutPath``, which pulls
the path tight vertex by vertex) and then ``simplifyMax`` (vertex reduction, shortcuts, vertex
collapse, B-spline smoothing, without a time limit, hence reproducible); on 20 held-out plans the
median joint-space length came out 1.41 rad against 1.55 for ``simplifyMax`` alone and 2.04 for
the rope alone (raw: 2.6), for about 0.5 s of simplification. Shortcuts place new
vertices on validated edges, whose sub-pieces the replay cuts differently, so the simplified
path is checked edge by edge once more; if it fails there, or is not shorter, the raw RRT-Connect
path (every edge validated as it was added, re-checked all the same) is returned instead
(``RRTPlan.simplified`` says which).

Choices (units: rad, s).

* ``resolution`` = 0.005 rad (``DEFAULT_RESOLUTION``, the replay's): the largest motion of any
  joint between checked configurations; a point 2 m from a turning joint's axis (the arm's
  reach) moves 1 cm per check. OMPL states it as a fraction of the space's extent, 27.5 rad
  (J6 turns +-720 deg and dominates it): 0.005 rad is 1.8e-4 of it (OMPL's default 1 % would be
  0.28 rad, 16 deg). The fraction is set on the ``SpaceInformation`` too (OMPL's own
  interpolation uses it).
* ``max_step`` = Table 2's joint speed x the env's ``control_dt`` (0.1 s): 0.30, 0.26, 0.25,
  0.63, 0.63, 0.96 rad for J1..J6. One configuration per control step then never exceeds a
  speed limit -- the convention of the env's rollouts, which :func:`textile_mjx.evaluate.
  path_metrics` assumes (``joint_speed_limit_ratio <= 1``) -- and
  :func:`textile_mjx.trajectory.time_parameterize` gives every segment at most ``control_dt``.
* ``range_`` (the longest tree edge) = 1.0 rad rather than OMPL's 0.2 x extent = 5.5 rad: edges
  of several radians are expensive to check and fail more often near the beams. On 20 held-out
  plans the median RRT-Connect time was 0.11 s at 1 rad, 0.24 s at 2 rad and 0.50 s at 5.5 rad,
  with about the same length after simplification.
* Reproducibility: OMPL's seed generator is reseeded with ``seed + 1`` (OMPL rejects 0) before
  every plan, and every RNG of a plan (samplers, simplifier) is created after that, so a seed
  gives the same path whenever RRT-Connect finishes within ``time_limit`` (a time-out depends on
  the machine). OMPL logs an error when reseeding after its first RNG exists; that message is
  silenced, the test checks that the plans repeat. Not thread-safe (OMPL's generator is global).

Example:
    >>> from textile_mjx import scene
    >>> from textile_mjx.baselines import rrt
    >>> cell = scene.load_scene()
    >>> b = cell.task.B
    >>> q_goal = rrt.goal_configuration(cell, b, cell.task.home_qpos)
    >>> plan = rrt.plan_rrt_connect(cell, cell.task.home_qpos, q_goal, rrt.spool_position(cell, b))
    >>> bool(plan.solved), bool((plan.q[-1] == q_goal).all())
    (True, True)
"""

from __future__ import annotations

import contextlib
import functools
import math
import time
from typing import NamedTuple

import mujoco
import numpy as np
from ompl import base as ob
from ompl import geometric as og
from ompl import util as ou

from textile_mjx import native
from textile_mjx._checks import positive_number
from textile_mjx.envs.config import ReachConfig
from textile_mjx.evaluate.base import DEFAULT_RESOLUTION
from textile_mjx.scene import Scene

__all__ = [
    "DEFAULT_RANGE",
    "DEFAULT_RESOLUTION",
    "GOAL_POS_TOL",
    "GOAL_ROT_TOL",
    "GoalConfigurationError",
    "InvalidEndpointError",
    "PlanningInputError",
    "RRTPlan",
    "default_max_step",
    "goal_configuration",
    "joint_path_length",
    "plan_rrt_connect",
    "spool_position",
]

#: Longest edge RRT-Connect adds in one extension [rad] (Euclidean, joint space).
DEFAULT_RANGE = 1.0
#: Tolerances of the goal configuration's TCP pose by MuJoCo FK: position [m], rotation [rad].
GOAL_POS_TOL = 1e-3
GOAL_ROT_TOL = float(np.deg2rad(0.5))
#: Largest OMPL seed offset: ``seed + 1`` must fit OMPL's 32-bit seed.
_MAX_SEED = 2**32 - 2


class PlanningInputError(ValueError):
    """A bad argument of the planner: shape, non-finite value, or a parameter out of range."""


class InvalidEndpointError(PlanningInputError):
    """The start or goal configuration is outside the joint range or in collision."""


class GoalConfigurationError(PlanningInputError):
    """No IK branch puts the TCP at B tool-down within the joint range and collision-free."""


class RRTPlan(NamedTuple):
    """Result of :func:`plan_rrt_connect` (joint angles in rad, times in s).

    Attributes:
        q: (n, 6) the path, ``q[0]`` the start and (when ``solved``) ``q[-1]`` the goal exactly,
            interpolated so that no joint moves more than ``max_step`` between rows.
        waypoints: (k, 6) its vertices before interpolation (after simplification).
        solved: RRT-Connect found an exact solution within ``time_limit``; when False, ``q`` is
            OMPL's approximate path (it stops short of the goal) or the start alone.
        simplified: ``q`` is the simplified path (False: the raw one, see the module docstring).
        planning_time: wall time of solve, simplification and the final edge check [s]
            (the input checks, before it, take a few milliseconds).
        solve_time: wall time of RRT-Connect alone [s].
        raw_states: vertices of the raw RRT-Connect path.
        raw_length: its joint-space length (sum of Euclidean steps) [rad].
        length: joint-space length of ``q`` [rad].
        collision_checks: state validity calls (limits + ``arm_contacts``) of the whole plan.
        status: OMPL's planner status, e.g. ``"Exact solution"`` or ``"Timeout"``.
    """

    q: np.ndarray
    waypoints: np.ndarray
    solved: bool
    simplified: bool
    planning_time: float
    solve_time: float
    raw_states: int
    raw_length: float
    length: float
    collision_checks: int
    status: str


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


# ---------------------------------------------------------------------------------------------
# Planning


def _interpolate(a: np.ndarray, b: np.ndarray, max_step: np.ndarray) -> np.ndarray:
    """(m + 1, 6) from ``a`` to ``b`` (both exact), no joint moving more than ``max_step``."""
    m = max(1, math.ceil(float(np.max(np.abs(b - a) / max_step))))
    out = a + (b - a) * (np.arange(m + 1) / m)[:, None]
    out[-1] = b
    return out


def _replay_configs(pieces: np.ndarray, resolution: float) -> np.ndarray:
    """The configurations ``native_replay`` checks after ``pieces[0]``, in its arithmetic."""
    out = []
    for a, b in zip(pieces[:-1], pieces[1:], strict=True):
        parts = max(1, math.ceil(float(np.max(np.abs(b - a))) / resolution))
        out.append(a + (b - a) * (np.arange(1, parts + 1) / parts)[:, None])
    return np.concatenate(out)


@functools.lru_cache(maxsize=64)
def _coarse_to_fine(n: int) -> np.ndarray:
    """0..n-1, last first, then every 2^k-th for falling k: a blocked edge is found early."""
    seen = np.zeros(n, bool)
    order = [np.array([n - 1])]
    seen[n - 1] = True
    stride = 1 << max(0, (n - 1).bit_length())
    while stride:
        idx = np.arange(stride - 1, n, stride)
        idx = idx[~seen[idx]]
        seen[idx] = True
        order.append(idx)
        stride //= 2
    return np.concatenate(order)


class _ReplayMotionValidator(ob.MotionValidator):
    """OMPL motion check on exactly the configurations ``native_replay`` checks on the output.

    OMPL only asks it about motions from a valid state, as for its own validators; the end state
    is tested with the intermediate configurations.
    """

    def __init__(self, si, validity: _Validity, max_step: np.ndarray, resolution: float):
        super().__init__(si)
        self.validity, self.max_step, self.resolution = validity, max_step, resolution

    def motion_valid(self, a: np.ndarray, b: np.ndarray) -> bool:
        """Whether every configuration the replay checks on the output of edge ``a -> b`` is."""
        configs = _replay_configs(_interpolate(a, b, self.max_step), self.resolution)
        return all(self.validity(configs[i]) for i in _coarse_to_fine(len(configs)))

    def path_valid(self, q: np.ndarray) -> bool:
        """:meth:`motion_valid` for every edge of the path ``q`` (n, 6)."""
        return all(self.motion_valid(a, b) for a, b in zip(q[:-1], q[1:], strict=True))

    def checkMotion(self, s1, s2) -> bool:  # noqa: N802 (OMPL's name)
        return self.motion_valid(np.array(s1[0:6]), np.array(s2[0:6]))


@contextlib.contextmanager
def _ompl_log_level(level):
    """OMPL's console log level within the block (no more verbose than it was)."""
    before = ou.getLogLevel()
    ou.setLogLevel(max(level, before, key=lambda lv: lv.value))
    try:
        yield
    finally:
        ou.setLogLevel(before)


def _states(path) -> np.ndarray:
    return np.array([s[0:6] for s in path.getStates()], dtype=float).reshape(-1, 6)


def _simplify(simplifier, path) -> None:
    """Shorten ``path`` in place: rope shortcut, then ``simplifyMax`` (no time limit)."""
    simplifier.ropeShortcutPath(path)
    simplifier.simplifyMax(path)


def _setup(cell: Scene, validity: _Validity, max_step, resolution, range_):
    space = ob.RealVectorStateSpace(6)
    bounds = ob.RealVectorBounds(6)
    for j in range(6):
        bounds.setLow(j, float(cell.task.joint_lower[j]))
        bounds.setHigh(j, float(cell.task.joint_upper[j]))
    space.setBounds(bounds)
    ss = og.SimpleSetup(space)
    ss.setStateValidityChecker(lambda s: validity(np.array(s[0:6])))
    si = ss.getSpaceInformation()
    si.setStateValidityCheckingResolution(resolution / space.getMaximumExtent())
    validator = _ReplayMotionValidator(si, validity, max_step, resolution)
    si.setMotionValidator(validator)
    planner = og.RRTConnect(si)
    planner.setRange(range_)
    ss.setPlanner(planner)
    return space, ss, validator


def plan_rrt_connect(cell: Scene, q_start, q_goal, spool_pos, *, time_limit: float = 1.0,
                     range_: float | None = None, resolution: float = DEFAULT_RESOLUTION,
                     max_step=None, simplify: bool = True, seed: int = 0,
                     data: mujoco.MjData | None = None) -> RRTPlan:
    """Plan a collision-free joint path from ``q_start`` to ``q_goal`` with OMPL's RRT-Connect.

    See the module docstring for the validity and motion checks, the simplification and the
    choice of the defaults.

    Args:
        cell: the loaded scene.
        q_start, q_goal: (6,) joint angles [rad], inside the joint range and collision-free.
        spool_pos: (3,) spool body origin [m] (:func:`spool_position` of B for the task).
        time_limit: RRT-Connect's budget [s] (it stops at the first solution).
        range_: longest tree edge [rad] (Euclidean); default ``DEFAULT_RANGE`` (1 rad).
        resolution: largest joint motion between checked configurations [rad]; default
            ``DEFAULT_RESOLUTION`` (0.005 rad, ``native_replay``'s: about 1.8e-4 of the
            space's 27.5 rad extent).
        max_step: largest joint motion between rows of ``q`` [rad], a number or (6,);
            default :func:`default_max_step` (Table 2 speed x the env's control step).
        simplify: shorten the path with OMPL's simplifier (module docstring).
        seed: integer in [0, 2**32 - 2]; the same seed gives the same path (see the module
            docstring for the conditions).
        data: an ``MjData`` of ``cell.model`` to reuse (default: a fresh one).

    Returns:
        :class:`RRTPlan`. ``native_replay(cell, plan.q, spool_pos, resolution)`` finds no contact
        when ``plan.solved`` (by construction of the motion check).

    Raises:
        PlanningInputError: bad shape, non-finite value or parameter.
        InvalidEndpointError: the start or goal is outside the joint range or in collision.
    """
    spool_pos = _vector("spool_pos", spool_pos, 3)
    time_limit = _positive("time_limit", time_limit)
    range_ = DEFAULT_RANGE if range_ is None else _positive("range_", range_)
    resolution = _positive("resolution", resolution)
    max_step = default_max_step(cell) if max_step is None else _joint_steps("max_step", max_step)
    if isinstance(seed, bool) or not isinstance(seed, int | np.integer) or not (
            0 <= seed <= _MAX_SEED):
        raise PlanningInputError(f"seed must be an integer in [0, {_MAX_SEED}], got {seed!r}")
    data = mujoco.MjData(cell.model) if data is None else data
    validity = _Validity(cell, spool_pos, data)
    q_start = _endpoint("q_start", q_start, validity)
    q_goal = _endpoint("q_goal", q_goal, validity)

    with _ompl_log_level(ou.LOG_WARN):
        with _ompl_log_level(ou.LOG_NONE):  # "changing the seed now ..." (module docstring)
            ou.RNG.setSeed(int(seed) + 1)
        space, ss, validator = _setup(cell, validity, max_step, resolution, range_)
        start, goal = space.allocState(), space.allocState()
        for j in range(6):
            start[j], goal[j] = float(q_start[j]), float(q_goal[j])
        ss.setStartAndGoalStates(start, goal)
        t0 = time.perf_counter()
        status = ss.solve(time_limit)
        solve_time = time.perf_counter() - t0
        solved = bool(ss.haveExactSolutionPath())
        path = ss.getSolutionPath() if ss.haveSolutionPath() else None
        raw = _states(path) if path is not None else q_start[None]
        waypoints, simplified = raw, False
        if solved and simplify and len(raw) > 2:
            _simplify(ss.getPathSimplifier(), path)
            candidate = _states(path)
            if (joint_path_length(candidate) <= joint_path_length(raw)
                    and validator.path_valid(candidate)):
                waypoints, simplified = candidate, True
        if solved and not simplified and not validator.path_valid(raw):
            # cannot happen (every tree edge was checked as the path runs), but is cheap to see
            solved, status = False, f"{status} (rejected by the final edge check)"
        planning_time = time.perf_counter() - t0
    q = np.concatenate([waypoints[:1]] + [_interpolate(a, b, max_step)[1:]
                                          for a, b in zip(waypoints[:-1], waypoints[1:],
                                                          strict=True)])
    return RRTPlan(q=q, waypoints=waypoints, solved=solved, simplified=simplified,
                   planning_time=planning_time, solve_time=solve_time, raw_states=len(raw),
                   raw_length=joint_path_length(raw), length=joint_path_length(q),
                   collision_checks=validity.calls, status=str(status))
