"""A layout in the cell: the clearance model and the MuJoCo model with its boxes.

The boxes of a layout take the places of the cell's ``obstacle_*`` boxes (the slots, in the
clearance model's box order), so the JAX clearance and native MuJoCo see the same cell.
"""

from __future__ import annotations

import copy
import dataclasses
import fnmatch

import jax.numpy as jnp
import mujoco
import numpy as np

from textile_mjx.collision.model import ClearanceModel
from textile_mjx.layouts.sample import Layout, LayoutConfigError, Table

__all__ = ["SLOT_PATTERN", "clearance_model", "mujoco_model", "paper_layout", "slots", "table"]

#: the cell's boxes a layout replaces
SLOT_PATTERN = "obstacle_*"
_TABLE = "table_top"


def slots(cm: ClearanceModel) -> np.ndarray:
    """Indices into ``cm``'s boxes of the ``obstacle_*`` boxes (the layout's slots)."""
    names = [cm.obstacle_names[int(o)] for o in np.asarray(cm.box_obstacle)]
    idx = np.array([i for i, n in enumerate(names) if fnmatch.fnmatch(n, SLOT_PATTERN)], int)
    if idx.size == 0:
        raise LayoutConfigError(f"the cell has no {SLOT_PATTERN!r} boxes to lay out")
    return idx


def table(cm: ClearanceModel) -> Table:
    """The table top the boxes stand on (the cell's ``table_top`` box, upright) and the
    spool's outer radius."""
    names = [cm.obstacle_names[int(o)] for o in np.asarray(cm.box_obstacle)]
    if _TABLE not in names:
        raise LayoutConfigError(f"the cell has no {_TABLE!r} box")
    i = names.index(_TABLE)
    rot, half, center = (np.asarray(a)[i] for a in (cm.box_rot, cm.box_half, cm.box_center))
    if not np.allclose(rot, np.eye(3)):
        raise LayoutConfigError(f"{_TABLE!r} is not an axis-aligned box")
    return Table(center[:2] - half[:2], center[:2] + half[:2], float(center[2] + half[2]),
                 float(np.asarray(cm.spool_dims)[1]))


def paper_layout(cm: ClearanceModel) -> Layout:
    """The cell's own boxes as a layout (every slot active; the paper's cell)."""
    idx = slots(cm)
    rot = np.asarray(cm.box_rot)[idx]
    if not np.allclose(rot[:, 2], [0.0, 0.0, 1.0]):
        raise LayoutConfigError("the cell's obstacle boxes are not upright")
    yaw = np.arctan2(rot[:, 1, 0], rot[:, 0, 0])
    return Layout(jnp.asarray(np.asarray(cm.box_center)[idx], jnp.float32),
                  jnp.asarray(np.asarray(cm.box_half)[idx], jnp.float32),
                  jnp.asarray(yaw, jnp.float32), jnp.ones(len(idx), bool))


def _yaw_rot(yaw):
    c, s, z, o = jnp.cos(yaw), jnp.sin(yaw), jnp.zeros_like(yaw), jnp.ones_like(yaw)
    return jnp.stack([jnp.stack([c, -s, z], -1), jnp.stack([s, c, z], -1),
                      jnp.stack([z, z, o], -1)], -2)


def clearance_model(cm: ClearanceModel, layout: Layout) -> ClearanceModel:
    """``cm`` with its slot boxes replaced by ``layout``'s (traceable; parked boxes too, out of
    reach). Shapes as ``cm``'s; the other obstacles unchanged."""
    idx = jnp.asarray(slots(cm))
    if layout.center.shape[-2] != idx.shape[0]:
        raise LayoutConfigError(f"a layout of {layout.center.shape[-2]} boxes for "
                                f"{idx.shape[0]} slots")
    return dataclasses.replace(
        cm, box_center=jnp.asarray(cm.box_center).at[idx].set(layout.center),
        box_half=jnp.asarray(cm.box_half).at[idx].set(layout.half),
        box_rot=jnp.asarray(cm.box_rot).at[idx].set(_yaw_rot(layout.yaw)))


def mujoco_model(model: mujoco.MjModel, cm: ClearanceModel, layout: Layout) -> mujoco.MjModel:
    """A copy of ``model`` with the slot geoms placed, sized and turned as ``layout``'s boxes
    (one layout, no batch axis; world geoms, so ``geom_pos`` is the world position).

    Its collision mid-phase is off (``mjDSBL_MIDPHASE``): the compiler's bounding-volume
    hierarchy of the world body holds the boxes where the MJCF put them, and would cull the
    contacts of a box moved away from there (``mj_collision`` then misses them; the
    distances of ``mj_geomDistance`` do not use it)."""
    out = copy.deepcopy(model)
    out.opt.disableflags |= mujoco.mjtDisableBit.mjDSBL_MIDPHASE
    center, half, yaw = (np.asarray(a, float) for a in layout[:3])
    for k, i in enumerate(slots(cm)):
        g = cm.obstacle_geoms[int(cm.box_obstacle[i])][0]
        if out.geom_bodyid[g] != 0:
            raise LayoutConfigError(f"slot geom {out.geom(g).name!r} is not a world geom")
        out.geom_pos[g] = center[k]
        out.geom_size[g] = half[k]
        out.geom_quat[g] = [np.cos(yaw[k] / 2), 0.0, 0.0, np.sin(yaw[k] / 2)]
        # the compiler marked an unturned geom as sharing its body's rotation, which would
        # leave the new quaternion unread by mj_kinematics
        out.geom_sameframe[g] = mujoco.mjtSameFrame.mjSAMEFRAME_NONE
        out.geom_rbound[g] = np.linalg.norm(half[k])
        out.geom_aabb[g] = np.concatenate([np.zeros(3), half[k]])
    return out
