"""The spool's ring geoms and the links a held spool can touch, read from the compiled MJCF.

NumPy, run once when :func:`textile_mjx.collision.build` builds its model: the ring's annulus
(radii, height, and how far the 12 boxes stray from it), the upright cylinder through the
boxes' corners (a held spool's envelope), and the arm's collision geoms that move relative to
the grasp site.
"""

from __future__ import annotations

import mujoco
import numpy as np

from textile_mjx.scene import Scene

__all__ = ["RingGeometryError", "held_spool_capsules", "quat_mat", "ring_dims", "ring_envelope"]

_GEOMETRY_TOL = 1e-4  # [m] tolerance of the ring-geometry checks (the MJCF has 4 digits)


class RingGeometryError(ValueError):
    """The spool's geoms are not one upright ring of equal radial boxes."""


def quat_mat(quat: np.ndarray) -> np.ndarray:
    mat = np.zeros(9)
    mujoco.mju_quat2Mat(mat, np.asarray(quat, dtype=float))
    return mat.reshape(3, 3)


def ring_dims(model: mujoco.MjModel, geoms: np.ndarray):
    """(r_in, r_out, z_bottom, z_top) of a ring of boxes about the body z axis, and its error."""
    dims, tangential = [], []
    for g in geoms:
        rot, half, pos = quat_mat(model.geom_quat[g]), model.geom_size[g], model.geom_pos[g]
        rho = np.hypot(pos[0], pos[1])
        if model.geom_type[g] != mujoco.mjtGeom.mjGEOM_BOX or rho < _GEOMETRY_TOL:
            raise RingGeometryError(f"spool geom {model.geom(g).name!r} is no off-axis box")
        radial = np.array([pos[0] / rho, pos[1] / rho, 0.0])
        along = np.abs(rot.T @ radial)
        k = int(np.argmax(along))
        if abs(rot[2, 2]) < 1 - _GEOMETRY_TOL or k == 2 or along[k] < 1 - _GEOMETRY_TOL:
            raise RingGeometryError(f"spool geom {model.geom(g).name!r} is not radial, upright")
        dims.append([rho - half[k], rho + half[k], pos[2] - half[2], pos[2] + half[2]])
        tangential.append(half[1 - k])
    dims = np.array(dims)
    if np.ptp(dims, axis=0).max() > _GEOMETRY_TOL or len(geoms) < 3:
        raise RingGeometryError("the spool geoms do not form one ring of equal boxes")
    mean = dims.mean(axis=0)  # Hausdorff distance ring <-> annulus: corners, hole, rounding
    error = max(np.max(np.hypot(dims[:, 1], tangential)) - mean[1],
                np.max(dims[:, 0]) / np.cos(np.pi / len(geoms)) - mean[0],
                np.abs(dims - mean).max())
    return mean, float(error)


def ring_envelope(model: mujoco.MjModel, geoms: np.ndarray) -> np.ndarray:
    """(radius, z_bottom, z_top) of the upright cylinder through the ring boxes' corners."""
    signs = np.array(np.meshgrid([-1, 1], [-1, 1], [-1, 1])).reshape(3, -1).T
    corners = np.concatenate([model.geom_pos[g] + (signs * model.geom_size[g]) @
                              quat_mat(model.geom_quat[g]).T for g in geoms])
    return np.array([np.hypot(corners[:, 0], corners[:, 1]).max(), corners[:, 2].min(),
                     corners[:, 2].max()])


def held_spool_capsules(cell: Scene) -> np.ndarray:
    """The arm's collision geoms that a spool held at the grasp site can touch.

    Those on bodies joined to the grasp site's body through at least one joint; the geoms of
    the bodies rigidly attached to it (the gripper holding the spool, and any body welded to
    it) keep their pose relative to the spool, so they are left out.
    """
    model, ids = cell.model, cell.ids
    rigid, body = set(), int(model.site_bodyid[ids.grasp_site])
    while body > 0:  # up to the first body with a joint, that one included
        rigid.add(body)
        if model.body_jntnum[body] > 0:
            break
        body = int(model.body_parentid[body])
    grown = True
    while grown:  # welded children
        kids = {b for b in range(1, model.nbody) if model.body_parentid[b] in rigid
                and model.body_jntnum[b] == 0} - rigid
        rigid |= kids
        grown = bool(kids)
    geoms = np.asarray(ids.arm_collision_geoms)
    return geoms[~np.isin(model.geom_bodyid[geoms], sorted(rigid))]
