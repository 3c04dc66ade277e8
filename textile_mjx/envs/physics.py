"""Physics mode: the IK solution is the position servos' set point, ``mjx.step`` moves the arm.

``physics_substeps`` calls of ``mjx.step`` per env step (``control_dt`` = substeps x the model's
timestep is checked). MJX has no gravity compensation flag, so with ``gravity_compensation`` the
bias forces ``qfrc_bias`` (gravity and Coriolis, from the previous substep) are fed forward as
``qfrc_applied``, as an industrial servo drive does. The mjx Model is closed over, never passed as
a jit argument.

Contacts are off by default (``physics_contacts=False``): any contact ends the episode (the
clearance model, not MJX's contact list, decides collisions: MJX 3.17 gives no distance for
separated capsule-box pairs), so contact forces never act on an episode that goes on, and
skipping MJX's collision detection is most of the cost of ``mjx.step``. With
``physics_contacts=True`` the arm's capsules collide with the cell as in the MJCF.

Example:
    >>> import jax
    >>> from textile_mjx import envs
    >>> env = envs.make("reach", mode="physics", physics_substeps=50)
    >>> state = jax.jit(env.reset)(jax.random.PRNGKey(0))
    >>> type(state.pipeline_state).__name__
    'Data'
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from textile_mjx.batching import unbatched_on_cpu
from textile_mjx.envs.config import InvalidConfigError, ReachConfig
from textile_mjx.scene import Scene

__all__ = ["Physics"]


class Physics:
    """Position-servo stepping of the cell in MJX (see the module docstring)."""

    def __init__(self, cell: Scene, cfg: ReachConfig):
        from mujoco import mjx

        timestep = float(cell.model.opt.timestep)
        if not np.isclose(cfg.physics_substeps * timestep, cfg.control_dt, rtol=1e-6):
            raise InvalidConfigError(
                f"physics_substeps x timestep = {cfg.physics_substeps} x {timestep} s must equal "
                f"control_dt = {cfg.control_dt} s"
            )
        self._mjx = mjx
        model = cell.mjx_model
        if not cfg.physics_contacts:
            model = model.replace(opt=model.opt.replace(
                disableflags=model.opt.disableflags | mjx.DisableBit.CONTACT))
        self.model = model
        self.substeps = cfg.physics_substeps
        self.gravity_compensation = cfg.gravity_compensation
        self._qpos_adr = np.asarray(cell.ids.arm_qpos)
        self._ctrl_adr = np.asarray(cell.ids.arm_actuators)
        self._mocap = int(cell.ids.spool_mocap)
        self.init = unbatched_on_cpu(self._init)
        self.step = unbatched_on_cpu(self._step)

    def _init(self, q: jax.Array, spool: jax.Array):
        """``mjx.Data`` at rest at ``q`` (6,) [rad], servos holding it, the spool at ``spool``."""
        mjx = self._mjx
        d = mjx.make_data(self.model)
        d = d.replace(qpos=d.qpos.at[self._qpos_adr].set(q),
                      ctrl=d.ctrl.at[self._ctrl_adr].set(q),
                      mocap_pos=d.mocap_pos.at[self._mocap].set(spool))
        return mjx.forward(self.model, d)

    def arm_qpos(self, data) -> jax.Array:
        """The arm's joint angles (6,) [rad] in ``data``."""
        return data.qpos[self._qpos_adr]

    def _step(self, data, q_set: jax.Array):
        """Advance ``data`` one env step toward the servo set point ``q_set`` (6,) [rad]."""
        mjx = self._mjx
        data = data.replace(ctrl=data.ctrl.at[self._ctrl_adr].set(q_set))
        gc = jnp.asarray(1.0 if self.gravity_compensation else 0.0, data.qpos.dtype)

        def substep(d, _):
            d = d.replace(qfrc_applied=gc * d.qfrc_bias)
            return mjx.step(self.model, d), None

        data, _ = jax.lax.scan(substep, data, None, length=self.substeps)
        return data
