"""RRT-Connect in joint space (OMPL) with native-MuJoCo collision checking: a classical baseline.

What a roboticist would try before RL: sample-based planning from the start configuration to an
IK solution at B (:func:`textile_mjx.baselines.joint_space.goal_configuration`, the closed-form
branch nearest the start), then shortcutting. Nothing here is learnt or jit-compiled; it runs on
the CPU.

:func:`plan_rrt_connect` runs OMPL's ``RRTConnect`` in the 6-D box of the joint range
(Euclidean metric). A configuration is valid inside that box when
:func:`textile_mjx.native.arm_contacts` finds no penetrating contact; an edge is checked at
exactly the configurations that :func:`textile_mjx.evaluate.replay.native_replay` will test at
the same ``resolution``, so an accepted path passes the replay by construction. OMPL's
``PathSimplifier`` (rope shortcut, then ``simplifyMax``) shortens it; the simplified path is
checked again and the raw one returned if it fails or is not shorter (``RRTPlan.simplified``).

Units rad, s: ``resolution`` = 0.005 rad (``DEFAULT_RESOLUTION``, the replay's), ``max_step`` =
Table 2's joint speed x the env's ``control_dt`` per joint, ``range_`` = ``DEFAULT_RANGE`` =
1 rad; OMPL's generator is reseeded with ``seed + 1`` before every plan, so a seed repeats its
path (not thread-safe). The validator, the simplification and why each value was chosen, with
measurements: ``docs/notes/rrt.md``.

Example:
    >>> from textile_mjx import scene
    >>> from textile_mjx.baselines import joint_space, rrt
    >>> cell = scene.load_scene()
    >>> b = cell.task.B
    >>> q_goal = joint_space.goal_configuration(cell, b, cell.task.home_qpos)
    >>> spool = joint_space.spool_position(cell, b)
    >>> plan = rrt.plan_rrt_connect(cell, cell.task.home_qpos, q_goal, spool)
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

from textile_mjx.baselines.joint_space import (
    PlanningInputError,
    _endpoint,
    _joint_steps,
    _positive,
    _Validity,
    _vector,
    default_max_step,
    joint_path_length,
)
from textile_mjx.evaluate.base import DEFAULT_RESOLUTION
from textile_mjx.scene import Scene

__all__ = ["DEFAULT_RANGE", "RRTPlan", "plan_rrt_connect"]

#: Longest edge RRT-Connect adds in one extension [rad] (Euclidean, joint space).
DEFAULT_RANGE = 1.0
#: Largest OMPL seed offset: ``seed + 1`` must fit OMPL's 32-bit seed.
_MAX_SEED = 2**32 - 2


class RRTPlan(NamedTuple):
    """Result of :func:`plan_rrt_connect` (joint angles in rad, times in s).

    Attributes:
        q: (n, 6) the path, ``q[0]`` the start and (when ``solved``) ``q[-1]`` the goal exactly,
            interpolated so that no joint moves more than ``max_step`` between rows.
        waypoints: (k, 6) its vertices before interpolation (after simplification).
        solved: RRT-Connect found an exact solution within ``time_limit``; when False, ``q`` is
            OMPL's approximate path (it stops short of the goal) or the start alone.
        simplified: ``q`` is the simplified path (False: the raw one, see ``docs/notes/rrt.md``).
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


def _state(space, q: np.ndarray):
    """An OMPL state of ``space`` holding ``q`` (6,)."""
    state = space.allocState()
    for j in range(6):
        state[j] = float(q[j])
    return state


def _rows(waypoints: np.ndarray, max_step: np.ndarray) -> np.ndarray:
    """The path through ``waypoints`` (k, 6), each edge cut into pieces of at most
    ``max_step`` per joint (:func:`_interpolate`)."""
    return np.concatenate([waypoints[:1]] + [_interpolate(a, b, max_step)[1:]
                                             for a, b in zip(waypoints[:-1], waypoints[1:],
                                                             strict=True)])


def _seed(seed) -> int:
    """``seed`` as an int in [0, _MAX_SEED] (``seed + 1`` seeds OMPL), else a named error."""
    if isinstance(seed, bool) or not isinstance(seed, int | np.integer) or not (
            0 <= seed <= _MAX_SEED):
        raise PlanningInputError(f"seed must be an integer in [0, {_MAX_SEED}], got {seed!r}")
    return int(seed)


def _simplified(ss, path, raw: np.ndarray, validator) -> tuple[np.ndarray, bool]:
    """``(waypoints, True)`` of OMPL's simplification of ``path`` when it is no longer than
    ``raw`` and passes the edge check once more, else ``(raw, False)``."""
    _simplify(ss.getPathSimplifier(), path)
    candidate = _states(path)
    if joint_path_length(candidate) <= joint_path_length(raw) and validator.path_valid(candidate):
        return candidate, True
    return raw, False


def _solve(space, ss, validator, q_start: np.ndarray, q_goal: np.ndarray, time_limit: float,
           simplify: bool):
    """Run the set-up planner ``ss`` from ``q_start`` to ``q_goal``: ``(status, solved, raw
    states, waypoints, simplified, solve time [s], planning time [s])``, the planning time
    counting the simplification and the final edge check."""
    start, goal = _state(space, q_start), _state(space, q_goal)  # held while planning
    ss.setStartAndGoalStates(start, goal)
    t0 = time.perf_counter()
    status = ss.solve(time_limit)
    solve_time = time.perf_counter() - t0
    solved = bool(ss.haveExactSolutionPath())
    path = ss.getSolutionPath() if ss.haveSolutionPath() else None
    raw = _states(path) if path is not None else q_start[None]
    waypoints, simplified = raw, False
    if solved and simplify and len(raw) > 2:
        waypoints, simplified = _simplified(ss, path, raw, validator)
    if solved and not simplified and not validator.path_valid(raw):
        # cannot happen (every tree edge was checked as the path runs), but is cheap to see
        solved, status = False, f"{status} (rejected by the final edge check)"
    return status, solved, raw, waypoints, simplified, solve_time, time.perf_counter() - t0


def plan_rrt_connect(cell: Scene, q_start, q_goal, spool_pos, *, time_limit: float = 1.0,
                     range_: float | None = None, resolution: float = DEFAULT_RESOLUTION,
                     max_step=None, simplify: bool = True, seed: int = 0,
                     data: mujoco.MjData | None = None) -> RRTPlan:
    """Plan a collision-free joint path from ``q_start`` to ``q_goal`` with OMPL's RRT-Connect.

    The validity and motion checks, the simplification and the choice of the defaults:
    ``docs/notes/rrt.md``.

    Args:
        cell: the loaded scene.
        q_start, q_goal: (6,) joint angles [rad], inside the joint range and collision-free.
        spool_pos: (3,) spool body origin [m] (``joint_space.spool_position`` of B).
        time_limit: RRT-Connect's budget [s] (it stops at the first solution).
        range_: longest tree edge [rad] (Euclidean); default ``DEFAULT_RANGE`` (1 rad).
        resolution: largest joint motion between checked configurations [rad]; default
            ``DEFAULT_RESOLUTION`` (0.005 rad, ``native_replay``'s: about 1.8e-4 of the
            space's 27.5 rad extent).
        max_step: largest joint motion between rows of ``q`` [rad], a number or (6,);
            default :func:`default_max_step` (Table 2 speed x the env's control step).
        simplify: shorten the path with OMPL's simplifier (``docs/notes/rrt.md``).
        seed: integer in [0, 2**32 - 2]; the same seed gives the same path (the conditions:
            ``docs/notes/rrt.md``).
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
    seed = _seed(seed)
    data = mujoco.MjData(cell.model) if data is None else data
    validity = _Validity(cell, spool_pos, data)
    q_start = _endpoint("q_start", q_start, validity)
    q_goal = _endpoint("q_goal", q_goal, validity)

    with _ompl_log_level(ou.LOG_WARN):
        with _ompl_log_level(ou.LOG_NONE):  # "changing the seed now ..." (docs/notes/rrt.md)
            ou.RNG.setSeed(seed + 1)
        space, ss, validator = _setup(cell, validity, max_step, resolution, range_)
        (status, solved, raw, waypoints, simplified, solve_time,
         planning_time) = _solve(space, ss, validator, q_start, q_goal, time_limit, simplify)
    q = _rows(waypoints, max_step)
    return RRTPlan(q=q, waypoints=waypoints, solved=solved, simplified=simplified,
                   planning_time=planning_time, solve_time=solve_time, raw_states=len(raw),
                   raw_length=joint_path_length(raw), length=joint_path_length(q),
                   collision_checks=validity.calls, status=str(status))
