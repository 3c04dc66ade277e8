"""Clearance of the arm holding the spool (segment 2 of the yarn cycle).

A held spool moves with the gripper and collides with the environment itself:
:func:`clearance_holding` adds its distances to every box and plane of
:mod:`textile_mjx.clearance`'s model, with the spool as the solid upright cylinder through the
ring geoms' outer corners (``ClearanceModel.held_dims``; so never closer than the ring: a lower
bound, at most ``spool_ring_error`` below MuJoCo's distance for an upright spool).
Cylinder-box is exact for upright cylinders and boxes yawed about the vertical
(:func:`textile_mjx.sdf.cylinder_box_distance`); a spool tilted by phi is bounded by the upright
cylinder of radius r + h sin(phi) and half height h cos(phi) + r sin(phi) (h its half height),
so the bound stays a bound.
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp

from textile_mjx.clearance import (
    Clearance,
    ClearanceInputError,
    ClearanceModel,
    ClearanceModelError,
    _cast,
    pair_distances,
)
from textile_mjx.precision import highest
from textile_mjx.sdf import cylinder_box_distance

__all__ = ["clearance_holding", "held_spool_distances"]


@highest
def held_spool_distances(cm: ClearanceModel, spool_pos, spool_rot) -> jax.Array:
    """Signed distances [m] from a held spool to every obstacle, one configuration.

    Args:
        cm: from :func:`build`.
        spool_pos: (3,) the held spool's origin (bottom centre) [m].
        spool_rot: (3, 3) its world rotation (z = its axis, pointing up).

    Returns:
        (n_obstacles,) distances (a lower bound, see the module docstring), +inf in the spool's
        own column.

    Raises:
        ClearanceModelError: a box of the cell is not upright (yawed about the vertical only).
    """
    if not cm.boxes_upright:
        raise ClearanceModelError("a held spool's clearance needs boxes yawed about the "
                                  "vertical only")
    for name, x, shape in (("spool_pos", spool_pos, (3,)), ("spool_rot", spool_rot, (3, 3))):
        if tuple(jnp.shape(x)) != shape:
            raise ClearanceInputError(f"{name} must have shape {shape}, got {jnp.shape(x)} "
                                      "(use jax.vmap for batches)")
    return _held_spool_distances(cm, spool_pos, spool_rot)


@jax.jit
def _held_spool_distances(cm, spool_pos, spool_rot):
    spool_pos = jnp.asarray(spool_pos)
    dt = spool_pos.dtype if jnp.issubdtype(spool_pos.dtype, jnp.floating) else jnp.float32
    spool_pos, spool_rot = jnp.asarray(spool_pos, dt), jnp.asarray(spool_rot, dt)
    arr = {f.name: _cast(getattr(cm, f.name), dt) for f in dataclasses.fields(cm)
           if not f.metadata.get("static")}
    radius, z_bottom, z_top = arr["held_dims"]
    axis = spool_rot[:, 2]
    center = spool_pos + axis * (z_bottom + z_top) / 2
    half = (z_top - z_bottom) / 2
    sin = jnp.sqrt(jnp.maximum(1.0 - axis[2] ** 2, 0.0))  # the bound's tilt: |axis_xy|
    cos = jnp.abs(axis[2])
    r_up, h_up = radius + half * sin, half * cos + radius * sin
    local = jnp.einsum("bji,bj->bi", arr["box_rot"], center - arr["box_center"])
    d_box = cylinder_box_distance(local, r_up, h_up, arr["box_half"])
    n = arr["plane_normal"]
    d_plane = (n @ center - h_up * jnp.abs(n[:, 2])
               - r_up * jnp.sqrt(jnp.maximum(1.0 - n[:, 2] ** 2, 0.0)) - arr["plane_offset"])
    out = jnp.full((cm.n_obstacles,), jnp.inf, dt)
    out = out.at[arr["box_obstacle"]].set(d_box)
    return out.at[arr["plane_obstacle"]].set(d_plane)


@highest
def clearance_holding(cm: ClearanceModel, xpos, xmat, spool_pos, spool_rot) -> Clearance:
    """Clearance [m] of the arm holding the spool: the arm's capsules and the held spool
    against every obstacle but the spool itself (:func:`held_spool_distances`).

    Args: ``xpos``, ``xmat`` as :func:`pair_distances`; ``spool_pos`` (3,), ``spool_rot``
    (3, 3) the held spool's pose. ``capsule`` of the result is ``len(cm.capsule_names)`` where
    the held spool is the closest (:func:`pair_names` names it ``"spool (held)"``).
    """
    arm = pair_distances(cm, xpos, xmat, spool_pos, False)
    pairs = jnp.concatenate([arm, held_spool_distances(cm, spool_pos, spool_rot)[None]])
    flat = jnp.argmin(pairs)
    per = jnp.min(pairs, axis=0)
    return Clearance(jnp.min(per), per, flat // cm.n_obstacles, flat % cm.n_obstacles)
