"""The arm's kinematics in the env: TCP pose and Jacobian for the IK, link poses for clearance.

Both come from one serial chain built from the MjModel at load time
(:func:`textile_mjx.ik.chain.build_chain`): the link frames of the chain's hinges, plus the
arm's fixed bodies (the gripper) at their compiled offsets from their parent link. The result
is the same as MuJoCo's ``xpos``/``xmat`` of ``cell.ids.arm_bodies`` (checked in the tests).

Example:
    >>> import jax.numpy as jnp
    >>> from textile_mjx import scene
    >>> from textile_mjx.envs.kinematics import ArmKinematics
    >>> cell = scene.load_scene()
    >>> arm = ArmKinematics(cell)
    >>> xpos, xmat, tcp, tcp_rot = arm.body_poses(jnp.asarray(cell.task.home_qpos))
    >>> xpos.shape, xmat.shape, bool(jnp.allclose(tcp, cell.task.A, atol=1e-5))
    ((7, 3), (7, 3, 3), True)
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import mujoco
import numpy as np

from textile_mjx.ik import chain as chain_mod
from textile_mjx.ik.solve import cell_kinematics
from textile_mjx.scene import Scene

__all__ = ["ArmKinematics"]


class ArmKinematics:
    """TCP kinematics (for the IK) and the 7 arm bodies' world poses (for clearance)."""

    def __init__(self, cell: Scene):
        model = cell.model
        self.chain = chain_mod.build_chain(model, cell.ids.tcp_site)
        self.tcp_kinematics = cell_kinematics(cell)
        joint_bodies = [int(model.jnt_bodyid[j]) for j in cell.ids.arm_joints]
        # each arm body is a chain link or a fixed child of one (the gripper)
        self._source: list[tuple[int, np.ndarray, np.ndarray]] = []
        for b in cell.ids.arm_bodies:
            b = int(b)
            if b in joint_bodies:
                self._source.append((joint_bodies.index(b), np.zeros(3), np.eye(3)))
                continue
            parent = int(model.body_parentid[b])
            if parent not in joint_bodies or model.body_jntnum[b] != 0:
                raise chain_mod.ChainError(f"arm body {model.body(b).name!r} is not a fixed "
                                           "child of a chain link")
            link = joint_bodies.index(parent)
            rot = np.empty(9)
            mujoco.mju_quat2Mat(rot, model.body_quat[b])
            self._source.append((link, model.body_pos[b].copy(), rot.reshape(3, 3)))

    def body_poses(self, q: jax.Array):
        """Poses at ``q`` (6,) [rad]: ``xpos`` (7, 3), ``xmat`` (7, 3, 3), TCP pos and rot."""
        f = chain_mod.link_frames(self.chain, q)
        dt = q.dtype
        xmat = jnp.stack([f.rot[i] @ jnp.asarray(rot, dt) for i, _, rot in self._source])
        xpos = jnp.stack([f.pos[i] + f.rot[i] @ jnp.asarray(pos, dt) for i, pos, _ in self._source])
        return xpos, xmat, f.site_pos, f.site_rot
