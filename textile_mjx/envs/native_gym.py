"""The reach task on a conventional CPU stack: mink IK and native MuJoCo geometry per step.

:class:`NativeReachGym` is the Gymnasium adapter of :mod:`textile_mjx.envs.gym_adapter` with the
two expensive parts of a step done the way a MuJoCo + mink user would do them, one environment
at a time on the CPU, instead of by the JAX env:

* IK: ``ik_steps`` iterations of ``mink.solve_ik`` (daqp) on the native ``MjModel``, each over
  ``control_dt / ik_steps`` seconds, with the same tasks and limits as the JAX IK
  (:func:`textile_mjx.ik.default_spec`: TCP frame task with the env's Levenberg-Marquardt
  damping, posture task toward home with the env's cost, joint range with gain 0.95, Table 2's
  joint speeds) and the same target (the TCP moved by the scaled action, tool vertical-down,
  yawed with the target's azimuth);
* geometry: ``mj_kinematics`` at the IK's joint angles, the TCP site's pose, and the clearance
  to every obstacle as ``mujoco.mj_geomDistance`` over the arm's collision capsules and the real
  geoms (the spool: its 12 ring boxes), the very distances the JAX clearance model is
  validated against.

Flags, costs, reward, observation and termination come from the env's own
:meth:`~textile_mjx.envs.reach.ReachEnv.step_from`, and resets (start states, spool draws,
held-out targets) from its ``reset``/``reset_at``, so both adapters pose exactly the same task
and differ only where the IK solver and the collision geometry differ. This is the stack of a
stable-baselines3 user (the peer that ``textile_mjx.bench.peer`` trains).

Example:
    >>> import numpy as np
    >>> from textile_mjx.envs.native_gym import NativeReachGym
    >>> env = NativeReachGym("reach_ea")
    >>> obs, info = env.reset(seed=0)
    >>> obs, r, terminated, truncated, info = env.step(np.array([-1.0, 0.0, 0.0], np.float32))
    >>> bool(terminated or truncated), round(info["d_min"], 2) > 0
    (False, True)
"""

from __future__ import annotations

import jax
import mink
import mujoco
import numpy as np

from textile_mjx import native
from textile_mjx.envs.gym_adapter import TextileReachGym

__all__ = ["NativeReachGym", "NativeStep"]

#: mj_geomDistance reports real distances below this [m] (the cell is ~3 m across)
DIST_MAX = 10.0
#: ``solve_ik``'s uniform regularisation: ``ik.default_spec``'s ``damping``
QP_DAMPING = 1e-6


class NativeStep:
    """mink IK and native MuJoCo geometry of one step of ``env`` (a kinematic-mode ReachEnv).

    Args:
        env: the :class:`~textile_mjx.envs.reach.ReachEnv` whose task and config to follow.
    """

    def __init__(self, env):
        cfg, cell = env.cfg, env.cell
        model = cell.model
        self.env, self.model = env, model
        self.tcp_site = int(cell.ids.tcp_site)
        self.frame = mink.FrameTask(model.site(self.tcp_site).name, "site", position_cost=1.0,
                                    orientation_cost=1.0, lm_damping=cfg.ik_lm_damping)
        self.posture = mink.PostureTask(model, cost=cfg.ik_posture_cost)
        self.posture.set_target(np.asarray(cell.task.home_qpos, dtype=float))
        speeds = {model.joint(int(j)).name: float(v)
                  for j, v in zip(cell.ids.arm_joints, cell.task.max_joint_speed, strict=True)}
        self.limits = [mink.ConfigurationLimit(model, gain=0.95),
                       mink.VelocityLimit(model, speeds)]
        self.configuration = mink.Configuration(model)
        self.dt = cfg.control_dt / cfg.ik_steps
        self.iterations = cfg.ik_steps
        self.data = mujoco.MjData(model)
        cm = env.clearance_model
        arm = [int(g) for g in cell.ids.arm_collision_geoms]
        self.pairs = [[(a, int(g)) for g in geoms for a in arm] for geoms in cm.obstacle_geoms]
        self.arm_qpos, self.spool_mocap = cell.ids.arm_qpos, cell.ids.spool_mocap

    def ik(self, q: np.ndarray, target: np.ndarray) -> np.ndarray:
        """Joint angles (6,) [rad] after the step's IK iterations from ``q`` toward the TCP
        position ``target`` (3,) [m], tool vertical-down."""
        rot = mink.SO3.from_matrix(native.tool_down_rotation(target))
        self.frame.set_target(mink.SE3.from_rotation_and_translation(rot, np.asarray(target)))
        cfg = self.configuration
        cfg.update(np.asarray(q, dtype=float))
        for _ in range(self.iterations):
            v = mink.solve_ik(cfg, [self.frame, self.posture], self.dt, "daqp",
                              damping=QP_DAMPING, limits=self.limits)
            cfg.integrate_inplace(v, self.dt)
        return cfg.q.copy()

    def geometry(self, q: np.ndarray, spool_pos: np.ndarray):
        """``(tcp (3,), tcp_rot (3, 3), per_obstacle (n_obstacles,))`` at ``q`` with the spool
        at ``spool_pos`` (3,): the TCP site's pose and ``mj_geomDistance`` minima [m]."""
        model, data = self.model, self.data
        data.qpos[self.arm_qpos] = q
        data.mocap_pos[self.spool_mocap] = spool_pos
        mujoco.mj_kinematics(model, data)
        per = [min(mujoco.mj_geomDistance(model, data, a, g, DIST_MAX, None) for a, g in pairs)
               for pairs in self.pairs]
        return (data.site_xpos[self.tcp_site].copy(),
                data.site_xmat[self.tcp_site].reshape(3, 3).copy(), np.array(per))


class NativeReachGym(TextileReachGym):
    """Gymnasium view of a registered reach env whose steps run on mink + native MuJoCo.

    The same arguments as :class:`~textile_mjx.envs.gym_adapter.TextileReachGym`; the env must
    be in kinematic mode (the default).
    """

    def __init__(self, name: str = "reach", render_mode: str | None = None, env=None,
                 **overrides):
        super().__init__(name, render_mode=render_mode, env=env, **overrides)
        if self.env.cfg.mode != "kinematic":
            raise ValueError(f"NativeReachGym steps in kinematic mode, not {self.env.cfg.mode!r}")
        self.native = NativeStep(self.env)
        self._step_from = jax.jit(self.env.step_from)

    def step(self, action):
        action = self._checked(action)
        state, cfg = self._state, self.env.cfg
        q_prev = np.asarray(state.info["qpos"], dtype=float)
        tcp_prev = np.asarray(state.info["tcp"], dtype=float)
        move = cfg.max_step * action / max(1.0, float(np.linalg.norm(action)))
        q = self.native.ik(q_prev, tcp_prev + move)
        tcp, rot, per = self.native.geometry(q, np.asarray(state.info["spool_pos"], float))
        f32 = np.float32
        self._state = self._step_from(state, q.astype(f32), tcp.astype(f32), rot.astype(f32),
                                      per.astype(f32))
        return self._outcome()
