"""Clearance of the arm holding the spool (segment 2 of the yarn cycle).

A held spool moves with the gripper and collides with the environment and with the arm's own links:
:func:`clearance_holding` adds its distances to every box and plane of
:mod:`textile_mjx.collision`'s model and to the capsules of the links that move relative to the
gripper (link1 to link5; :func:`held_spool_arm_distances`), with the spool as the solid upright
cylinder through the ring geoms' outer corners (``ClearanceModel.held_dims``; so never closer than
the ring: a lower bound, at most ``spool_ring_error`` below MuJoCo's distance for an upright
spool). Cylinder-box is exact for upright cylinders and boxes yawed about the vertical
(:func:`.sdf.cylinder_box_distance`); a spool tilted by phi is bounded by the upright
cylinder of radius r + h sin(phi) and half height h cos(phi) + r sin(phi) (h its half height), so
the bound stays a bound.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from textile_mjx.collision.arm import Clearance, _arrays, _capsule_ends, _check, pair_distances
from textile_mjx.collision.certified import _certified
from textile_mjx.collision.model import ClearanceInputError, ClearanceModel, ClearanceModelError
from textile_mjx.collision.sdf import cylinder_box_distance, segment_cylinder_distance
from textile_mjx.precision import highest

__all__ = ["clearance_holding", "held_spool_arm_distances", "held_spool_distances"]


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
    _check_pose(spool_pos, spool_rot)
    return _held_spool_distances(cm, spool_pos, spool_rot)


@jax.jit
def _held_spool_distances(cm, spool_pos, spool_rot):
    dt, arr, spool_pos, spool_rot = _arrays(cm, spool_pos, spool_rot)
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


def _check_pose(spool_pos, spool_rot):
    for name, x, shape in (("spool_pos", spool_pos, (3,)), ("spool_rot", spool_rot, (3, 3))):
        if tuple(jnp.shape(x)) != shape:
            raise ClearanceInputError(f"{name} must have shape {shape}, got {jnp.shape(x)} "
                                      "(use jax.vmap for batches)")


@highest
def held_spool_arm_distances(cm: ClearanceModel, xpos, xmat, spool_pos, spool_rot) -> jax.Array:
    """Signed distances [m] from the arm's capsules to the spool it holds, one configuration.

    The spool is the solid cylinder of ``ClearanceModel.held_dims`` in its own frame (a lower
    bound of the distance to its ring geoms, at most ``spool_ring_error`` below it), each
    capsule against it by :func:`.sdf.segment_cylinder_distance`. Only the capsules
    of ``ClearanceModel.held_pairs`` are evaluated: those rigidly attached to the grasp (the
    gripper holding the spool) never move relative to it
    (:func:`textile_mjx.collision.spool_ring.held_spool_capsules`).

    Args: ``xpos``, ``xmat`` as :func:`textile_mjx.collision.pair_distances`; ``spool_pos``
    (3,), ``spool_rot`` (3, 3) the held spool's pose.

    Returns:
        (n_cap,) distances, +inf for the capsules not evaluated.
    """
    _check(cm, xpos, xmat)
    _check_pose(spool_pos, spool_rot)
    return _held_spool_arm_distances(cm, xpos, xmat, spool_pos, spool_rot)


@jax.jit
def _held_spool_arm_distances(cm, xpos, xmat, spool_pos, spool_rot):
    dt, arr, xpos, xmat, spool_pos, spool_rot = _arrays(cm, xpos, xmat, spool_pos, spool_rot)
    ci = arr["held_pairs"]
    ends = _capsule_ends(arr, xpos, xmat)[ci]
    local = jnp.einsum("ji,pej->pei", spool_rot, ends - spool_pos)
    radius, z_bottom, z_top = arr["held_dims"]
    d = jax.vmap(lambda a, b: segment_cylinder_distance(a, b, radius, z_bottom, z_top))(
        local[:, 0], local[:, 1])
    out = jnp.full((len(cm.capsule_names),), jnp.inf, dt)
    return out.at[ci].set(d - arr["cap_radius"][ci])


@highest
def clearance_holding(cm: ClearanceModel, xpos, xmat, spool_pos, spool_rot,
                      certified: bool = False) -> Clearance:
    """Clearance [m] of the arm holding the spool: the arm's capsules and the held spool
    against every obstacle (:func:`held_spool_distances`), and the arm's capsules against the
    held spool (:func:`held_spool_arm_distances`, the spool's column).

    Args: ``xpos``, ``xmat`` as :func:`pair_distances`; ``spool_pos`` (3,), ``spool_rot``
    (3, 3) the held spool's pose; ``certified`` (static): the arm's capsule-box pairs by
    :func:`textile_mjx.collision.clearance_certified` (same ``d_min``; ``per_obstacle`` exact
    below ``exact_below``). ``capsule`` of the result is ``len(cm.capsule_names)`` where
    the held spool is the closest to an obstacle (:func:`pair_names` names it ``"spool
    (held)"``); a link closest to the held spool gives that link and the obstacle ``"spool"``.
    """
    column = held_spool_arm_distances(cm, xpos, xmat, spool_pos, spool_rot)
    row = held_spool_distances(cm, spool_pos, spool_rot)
    if certified:
        return _certified_holding(cm, xpos, xmat, spool_pos, column, row)
    arm = pair_distances(cm, xpos, xmat, spool_pos, False)
    arm = arm.at[:, cm.spool_obstacle].set(column)
    pairs = jnp.concatenate([arm, row[None]])
    flat = jnp.argmin(pairs)
    per = jnp.min(pairs, axis=0)
    return Clearance(jnp.min(per), per, flat // cm.n_obstacles, flat % cm.n_obstacles)


def _certified_holding(cm, xpos, xmat, spool_pos, column, row) -> Clearance:
    r = _certified(cm, xpos, xmat, spool_pos, False)
    per = r.per.at[cm.spool_obstacle].set(jnp.min(column))
    winner = r.winner.at[cm.spool_obstacle].set(jnp.argmin(column))
    held = row < per
    per = jnp.where(held, row, per)
    winner = jnp.where(held, len(cm.capsule_names), winner)
    k = jnp.argmin(per)
    return Clearance(per[k], per, winner[k], k, r.exact_below)
