"""Native-MuJoCo helpers: collision queries and a mink IK path follower (CPU, not jit-able).

These are the references the JAX code is checked against, and what replays a planned path in
plain MuJoCo. The follower uses mink (``mink.solve_ik`` with daqp) on the native model.

Example:
    >>> from textile_mjx import native, scene
    >>> cell = scene.load_scene()
    >>> follower = native.MinkFollower(cell)
    >>> q, err = follower.reach(cell.task.B, cell.task.home_qpos)
    >>> bool(err < 1e-4), native.arm_contacts(cell, q)
    (True, [])
"""

from __future__ import annotations

from typing import NamedTuple

import mink
import mujoco
import numpy as np

from textile_mjx.scene import Scene

__all__ = ["Contact", "MinkFollower", "arm_contacts", "densify", "tool_down_rotation"]


class Contact(NamedTuple):
    """A penetrating arm-environment contact: geom names and signed distance [m] (< 0)."""

    arm_geom: str
    env_geom: str
    dist: float


def tool_down_rotation(target: np.ndarray) -> np.ndarray:
    """(3, 3) TCP orientation with the tool axis along world -z, yawed with the target's azimuth.

    The yaw follows the azimuth of ``target`` (3,) [m] about the J1 axis, so that J6 stays near 0
    as the arm turns; at A this is the home orientation.
    """
    yaw = np.arctan2(target[1], target[0]) + np.pi
    c, s = np.cos(yaw), np.sin(yaw)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]]) @ np.diag([1.0, -1.0, -1.0])


def arm_contacts(
    cell: Scene, qpos: np.ndarray, spool_pos: np.ndarray | None = None,
    data: mujoco.MjData | None = None,
) -> list[Contact]:
    """Penetrating arm-environment contacts (signed distance < 0) at ``qpos``, in native MuJoCo.

    Args:
        cell: the loaded scene.
        qpos: (6,) arm joint angles [rad].
        spool_pos: (3,) spool body origin (bottom centre) [m]; default: the model's (or, with
            ``data``, where ``data`` has it).
        data: an ``MjData`` of ``cell.model`` to reuse (its arm qpos and spool are overwritten);
            default: a fresh one. Reusing one saves the allocation (most of the cost of a call)
            when many configurations are checked.
    """
    model = cell.model
    data = mujoco.MjData(model) if data is None else data
    data.qpos[cell.ids.arm_qpos] = qpos
    if spool_pos is not None:
        data.mocap_pos[cell.ids.spool_mocap] = spool_pos
    mujoco.mj_forward(model, data)
    arm = set(cell.ids.arm_collision_geoms.tolist())
    out = []
    for c in data.contact[: data.ncon]:
        if c.dist >= 0.0:
            continue
        g_arm, g_env = (c.geom1, c.geom2) if c.geom1 in arm else (c.geom2, c.geom1)
        out.append(Contact(model.geom(g_arm).name, model.geom(g_env).name, float(c.dist)))
    return out


def densify(waypoints: np.ndarray, step: float = 0.01) -> np.ndarray:
    """Points (n, 3) along the polyline ``waypoints`` (k, 3), at most ``step`` [m] apart."""
    waypoints = np.asarray(waypoints, dtype=float)
    points = [waypoints[0]]
    for a, b in zip(waypoints[:-1], waypoints[1:], strict=True):
        n = max(1, int(np.ceil(np.linalg.norm(b - a) / step)))
        points.extend(a + (b - a) * (k / n) for k in range(1, n + 1))
    return np.array(points)


class MinkFollower:
    """Follows TCP targets with the tool vertical-down, by mink differential IK on the native model.

    Args:
        cell: the loaded scene.
        dt: integration step of each differential IK iteration [s].
        iterations: IK iterations per target.
        posture_cost: weight of the pull toward the start posture (redundancy resolution).
    """

    def __init__(self, cell: Scene, dt: float = 0.05, iterations: int = 30, posture_cost=1e-3):
        self.cell, self.dt, self.iterations = cell, dt, iterations
        model = cell.model
        tcp = model.site(cell.ids.tcp_site).name
        self.frame = mink.FrameTask(tcp, "site", position_cost=1.0, orientation_cost=1.0,
                                    lm_damping=1e-3)
        self.posture = mink.PostureTask(model, cost=posture_cost)
        self.limits = [mink.ConfigurationLimit(model)]

    def _set_target(self, target: np.ndarray) -> None:
        rot = mink.SO3.from_matrix(tool_down_rotation(target))
        self.frame.set_target(mink.SE3.from_rotation_and_translation(rot, np.asarray(target)))

    def reach(self, target: np.ndarray, q0: np.ndarray) -> tuple[np.ndarray, float]:
        """Joint angles (6,) reaching ``target`` (3,) from ``q0``, and the final pose error norm."""
        q, errs = self.follow(np.asarray(target)[None], q0)
        return q[-1], float(errs[-1])

    def follow(self, targets: np.ndarray, q0: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Track ``targets`` (n, 3) in order from ``q0`` (6,).

        Returns:
            (n, 6) joint angles after each target, and (n,) SE(3) error norms (position [m] and
            orientation [rad] stacked) left at each target.
        """
        cfg = mink.Configuration(self.cell.model, np.asarray(q0, dtype=float).copy())
        self.posture.set_target(cfg.q.copy())
        qs, errs = [], []
        for target in targets:
            self._set_target(target)
            for _ in range(self.iterations):
                v = mink.solve_ik(cfg, [self.frame, self.posture], self.dt, "daqp",
                                  damping=1e-4, limits=self.limits)
                cfg.integrate_inplace(v, self.dt)
            qs.append(cfg.q.copy())
            errs.append(np.linalg.norm(self.frame.compute_error(cfg)))
        return np.array(qs), np.array(errs)
