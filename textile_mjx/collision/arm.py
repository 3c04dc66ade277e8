"""Differentiable arm-obstacle clearance d_min (the distance in MIEGO's safety cost, Eq. 20).

MJX reports no distance for separated capsule-box pairs (a 1.0 sentinel with zero gradient), so
this module computes real signed distances [m] (negative = penetration) analytically in JAX, from
a :class:`~textile_mjx.collision.model.ClearanceModel` built once from the compiled MJCF
(:func:`textile_mjx.collision.build`):

* arm: every collision capsule (contype 1) as a segment in its body frame plus a radius;
* environment: every box, every plane (the floor), and the spool as ONE hollow cylinder whose
  radii and height come from its ring of box geoms.

Capsule-box and capsule-plane distances are exact (:mod:`.sdf`; < 1e-6 m from
``mujoco.mj_geomDistance`` for separated pairs); capsule-spool samples and refines the
annulus SDF, which differs from MuJoCo's 12-box ring by at most
``ClearanceModel.spool_ring_error``. A held spool adds its own distances
(:mod:`textile_mjx.collision.held`). The methods, their accuracy against MuJoCo and the cost per
configuration (0.11 MFLOP for the value on the CPU): ``docs/notes/clearance.md``.

Example:
    >>> import jax.numpy as jnp
    >>> from textile_mjx import collision, scene
    >>> cell = scene.load_scene()
    >>> cm = collision.build(cell)
    >>> data = cell.make_data()                       # home: the TCP at A
    >>> xpos, xmat = collision.arm_poses(cm, data.xpos, data.xmat)
    >>> spool = jnp.asarray(data.xpos[cell.ids.spool_body])
    >>> c = collision.clearance(cm, xpos, xmat, spool)
    >>> round(float(c.d_min), 3), collision.pair_names(cm, c)
    (0.09, ('er10_link1_collision', 'pedestal'))
"""

from __future__ import annotations

import dataclasses
import functools
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from textile_mjx.collision.model import ClearanceInputError, ClearanceModel
from textile_mjx.collision.sdf import segment_annulus_distance, segment_box_distances
from textile_mjx.precision import highest

__all__ = ["Clearance", "arm_poses", "capsules", "clearance", "pair_distances", "pair_names"]


class Clearance(NamedTuple):
    """Clearance of one configuration [m] (negative = penetration depth).

    ``d_min`` () is the minimum over all evaluated pairs, ``per_obstacle`` (n_obstacles,) the
    minimum over capsules for each obstacle (+inf where no pair is evaluated, e.g. the spool
    when excluded), ``capsule`` / ``obstacle`` () int the indices of the closest pair.
    ``exact_below`` () [m]: ``per_obstacle`` is exact where it is below this, a lower bound of
    the exact value elsewhere (+inf, every value exact, from :func:`clearance`; finite from
    :func:`textile_mjx.collision.clearance_certified`, whose ``d_min`` is exact all the same).
    """

    d_min: jax.Array
    per_obstacle: jax.Array
    capsule: jax.Array
    obstacle: jax.Array
    exact_below: jax.Array | float = float("inf")


def arm_poses(cm: ClearanceModel, xpos, xmat) -> tuple[jax.Array, jax.Array]:
    """The 7 arm bodies' poses from full body arrays (native ``MjData`` or ``mjx.Data``).

    Args:
        xpos: (nbody, 3) body positions [m]; xmat: (nbody, 9) or (nbody, 3, 3) rotations.

    Returns:
        xpos (7, 3) and xmat (7, 3, 3) of link1..link6 + gripper.
    """
    idx = np.array(cm.arm_bodies, dtype=np.int32)
    return jnp.asarray(xpos)[idx], jnp.asarray(xmat).reshape(-1, 3, 3)[idx]


def capsules(cm: ClearanceModel, xpos, xmat) -> tuple[jax.Array, jax.Array]:
    """The arm's capsules in the world at one configuration: ``ends`` (n_cap, 2, 3) their
    segments' end points [m] and ``radius`` (n_cap,) [m], from the arm bodies' poses ``xpos``
    (7, 3), ``xmat`` (7, 3, 3)."""
    _check(cm, xpos, xmat)
    _, arr, xpos, xmat = _arrays(cm, xpos, xmat)
    return _capsule_ends(arr, xpos, xmat), arr["cap_radius"]


def _check(cm, xpos, xmat, spool_pos=None):
    n = len(cm.arm_bodies)
    for name, x, shape in (("xpos", xpos, (n, 3)), ("xmat", xmat, (n, 3, 3)),
                           ("spool_pos", spool_pos, (3,))):
        if x is not None and tuple(jnp.shape(x)) != shape:
            raise ClearanceInputError(f"{name} must have shape {shape}, got {jnp.shape(x)} "
                                      "(use jax.vmap for batches)")


def _cast(x, dt):
    return jnp.asarray(x, dt if jnp.issubdtype(jnp.result_type(x), jnp.floating) else None)


@highest
def pair_distances(cm: ClearanceModel, xpos, xmat, spool_pos, include_spool=True) -> jax.Array:
    """Signed distances [m] of every (capsule, obstacle) pair of one configuration.

    Args:
        cm: from :func:`build`.
        xpos: (7, 3) world positions [m] of the arm bodies (``cell.ids.arm_bodies`` order).
        xmat: (7, 3, 3) their world rotations.
        spool_pos: (3,) spool body origin (bottom centre) [m].
        include_spool: bool (may be traced); False puts +inf in the spool column (a Python
            False skips the spool pairs' search altogether).

    Returns:
        (n_cap, n_obstacles) distances, +inf for pairs excluded by the config.
    """
    _check(cm, xpos, xmat, spool_pos)
    return _pair_distances(cm, xpos, xmat, spool_pos, include_spool, include_spool is False)


def _arrays(cm, xpos, *more):
    """The model's arrays and the inputs, all in the dtype of ``xpos`` (float32 if not float)."""
    xpos = jnp.asarray(xpos)
    dt = xpos.dtype if jnp.issubdtype(xpos.dtype, jnp.floating) else jnp.float32
    arr = {f.name: _cast(getattr(cm, f.name), dt) for f in dataclasses.fields(cm)
           if not f.metadata.get("static")}
    return dt, arr, *(jnp.asarray(x, dt) for x in (xpos, *more))


def _capsule_ends(arr, xpos, xmat):
    """(n_cap, 2, 3) world end points of the capsules' segments."""
    body, local = arr["cap_body"], arr["cap_ends"]
    rot = xmat[body][:, None]  # (n_cap, 1, 3, 3)
    # element-wise, not an einsum: the sum fuses with its consumers, a batched matmul does not
    return xpos[body, None] + sum(rot[..., j] * local[..., j, None] for j in range(3))


@functools.partial(jax.jit, static_argnames="skip_spool")
def _pair_distances(cm, xpos, xmat, spool_pos, include_spool, skip_spool):
    dt, arr, xpos, xmat, spool_pos = _arrays(cm, xpos, xmat, spool_pos)
    ends, radius = _capsule_ends(arr, xpos, xmat), arr["cap_radius"]
    out = jnp.full((len(cm.capsule_names), cm.n_obstacles), jnp.inf, dt)
    ci, bi = arr["box_pairs"][:, 0], arr["box_pairs"][:, 1]
    local = jnp.einsum("pji,pej->pei", arr["box_rot"][bi], ends[ci] - arr["box_center"][bi, None])
    d_box = segment_box_distances(local[:, 0], local[:, 1], arr["box_half"][bi],
                                  cm.box_inside) - radius[ci]
    out = out.at[ci, arr["box_obstacle"][bi]].set(d_box)
    ci, pi = arr["plane_pairs"][:, 0], arr["plane_pairs"][:, 1]
    height = jnp.einsum("pej,pj->pe", ends[ci], arr["plane_normal"][pi])
    d_plane = jnp.min(height, axis=1) - arr["plane_offset"][pi] - radius[ci]
    out = out.at[ci, arr["plane_obstacle"][pi]].set(d_plane)
    if skip_spool:
        return out
    ci = arr["spool_pairs"]
    local = jnp.einsum("ji,pej->pei", arr["spool_rot"], ends[ci] - spool_pos)
    d_spool = jax.vmap(lambda a, b: segment_annulus_distance(
        a, b, arr["spool_dims"], samples=cm.spool_samples, iters=cm.spool_iters))(
        local[:, 0], local[:, 1])
    d_spool = jnp.where(include_spool, d_spool - radius[ci], jnp.inf)
    return out.at[ci, cm.spool_obstacle].set(d_spool)


@highest
def clearance(cm: ClearanceModel, xpos, xmat, spool_pos, include_spool=True) -> Clearance:
    """Clearance d_min [m] between the arm and the obstacles (Eq. 20's d_min), one configuration.

    Args: as :func:`pair_distances` (jit, vmap and grad all work).

    Returns:
        :class:`Clearance`; ``d_min`` < 0 means a collision (penetration depth).

    Example:
        >>> import jax
        >>> from textile_mjx import collision, scene
        >>> cell = scene.load_scene(); cm = collision.build(cell)
        >>> xpos, xmat = collision.arm_poses(cm, *(lambda d: (d.xpos, d.xmat))(cell.make_data()))
        >>> spool = cell.task.B - cell.task.spool_to_B
        >>> g = jax.grad(lambda x: collision.clearance(cm, x, xmat, spool).d_min)(xpos)
        >>> g.shape, bool(abs(g[0, 2] - 1.0) < 1e-6)       # link1 lifts off the pedestal
        ((7, 3), True)
    """
    pairs = pair_distances(cm, xpos, xmat, spool_pos, include_spool)
    flat = jnp.argmin(pairs)
    per = jnp.min(pairs, axis=0)
    return Clearance(jnp.min(per), per, flat // cm.n_obstacles, flat % cm.n_obstacles)


def pair_names(cm: ClearanceModel, c: Clearance) -> tuple[str, str]:
    """(capsule geom name, obstacle name) of the closest pair of one (unbatched) result."""
    capsule = int(c.capsule)
    name = cm.capsule_names[capsule] if capsule < len(cm.capsule_names) else "spool (held)"
    return name, cm.obstacle_names[int(c.obstacle)]
