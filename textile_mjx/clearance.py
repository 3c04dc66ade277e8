"""Differentiable arm-obstacle clearance d_min (the distance in MIEGO's safety cost, Eq. 20).

MJX reports no distance for separated capsule-box pairs (a 1.0 sentinel with zero gradient), so
this module computes real signed distances [m] (negative = penetration) analytically in JAX, from
a :class:`ClearanceModel` built once from the compiled MJCF (never from hand-typed numbers):

* arm: every collision capsule (contype 1) as a segment in its body frame plus a radius;
* environment: every box (world centre, rotation, half sizes), every plane (the floor), and the
  spool as ONE hollow cylinder whose radii and height come from its ring of box geoms.

Methods (:mod:`textile_mjx.sdf`): capsule-box is exact (a closed-form minimiser along the segment;
the search for the deepest point inside a box runs on the 16 pairs deepest at it,
``ClearanceConfig.box_inside``, which covers every configuration where at most 16 capsule axes meet
boxes; 4,000 random ones had at most 9); capsule-plane is exact (the lower end point);
capsule-spool samples and refines the non-convex annulus SDF (< 2e-5 m from a dense float64
search). The annulus differs from the 12-box ring that MuJoCo collides with: the ring's outer
corners stick out 4.0 mm beyond r_out = 0.11 m and its hole is a 12-gon whose corners lie 1.2 mm
beyond r_in = 0.035 m (``ClearanceModel.spool_ring_error``). Against ``mujoco.mj_geomDistance``
separated capsule-box and capsule-plane pairs agree to < 1e-6 m, shallow penetrations too; deeper,
MuJoCo's depth is not the segment's deepest point, and its capsule-box misses some capsules
crossing a thin box obliquely (the tests pin one, checked against a float64 reference).

A held spool (segment 2 of the cycle) collides with the cell too:
:mod:`textile_mjx.clearance_held` adds its distances (``ClearanceModel.held_dims``).

Cost per configuration of the cell (11 capsules, 16 obstacles = 14 boxes + floor + spool):
154 capsule-box pairs (~0.5 kFLOP each for the exterior minimiser, ~0.65 kFLOP more for each of
the 16 interior searches), 11 capsule-plane and 11 capsule-spool pairs (~2 kFLOP each, ~90 SDF
evaluations): XLA counts 0.11 MFLOP and 205 kB for the value, 0.14 MFLOP and 329 kB with its
gradient (CPU; with the interior search on all 154 pairs: 0.20 and 0.26 MFLOP). The config
drops pairs (``exclude``), sets the spool pairs' samples and steps and the interior searches.

Example:
    >>> import jax.numpy as jnp
    >>> from textile_mjx import clearance, scene
    >>> cell = scene.load_scene()
    >>> cm = clearance.build(cell)
    >>> data = cell.make_data()                       # home: the TCP at A
    >>> xpos, xmat = clearance.arm_poses(cm, data.xpos, data.xmat)
    >>> spool = jnp.asarray(data.xpos[cell.ids.spool_body])
    >>> c = clearance.clearance(cm, xpos, xmat, spool)
    >>> round(float(c.d_min), 3), clearance.pair_names(cm, c)
    (0.09, ('er10_link1_collision', 'pedestal'))
"""

from __future__ import annotations

import dataclasses
import fnmatch
import functools
from typing import NamedTuple

import jax
import jax.numpy as jnp
import mujoco
import numpy as np

from textile_mjx.precision import highest
from textile_mjx.scene import Scene
from textile_mjx.sdf import segment_annulus_distance, segment_box_distances
from textile_mjx.spool_ring import (
    RingGeometryError,
    held_spool_capsules,
    quat_mat,
    ring_dims,
    ring_envelope,
)

__all__ = [
    "Clearance",
    "ClearanceConfig",
    "ClearanceConfigError",
    "ClearanceError",
    "ClearanceInputError",
    "ClearanceModel",
    "ClearanceModelError",
    "arm_poses",
    "build",
    "clearance",
    "held_spool_capsules",
    "pair_distances",
    "pair_names",
]

SPOOL_NAME = "spool"


class ClearanceError(Exception):
    """Base class of the errors of this module."""


class ClearanceModelError(ClearanceError, ValueError):
    """The MJCF holds geometry the clearance model does not support."""


class ClearanceConfigError(ClearanceError, ValueError):
    """A :class:`ClearanceConfig` value is invalid."""


class ClearanceInputError(ClearanceError, ValueError):
    """Poses or positions given to :func:`clearance` have the wrong shape."""


@dataclasses.dataclass(frozen=True)
class ClearanceConfig:
    """Which pairs to evaluate and how hard to search the spool pairs.

    Args:
        exclude: (capsule pattern, obstacle pattern) ``fnmatch`` pairs of names to drop, e.g.
            ``(("er10_link1_*", "beam_*"),)``; every pattern pair must match some pair.
        spool_samples: samples K >= 3 along each capsule axis for the spool pairs.
        spool_iters: golden-section and bisection steps >= 0 of the spool pairs.
        box_inside: capsule-box pairs >= 1 per configuration that get the interior search
            (:func:`textile_mjx.sdf.segment_box_distances`): the box distances are exact while
            at most this many capsule axes meet a box (at most 9 did over 4,000 random
            configurations of the cell); 154 (every pair) is always exact.
    """

    exclude: tuple[tuple[str, str], ...] = ()
    spool_samples: int = 16
    spool_iters: int = 12
    box_inside: int = 16

    def __post_init__(self):
        if self.spool_samples < 3 or self.spool_iters < 0:
            raise ClearanceConfigError("need spool_samples >= 3 and spool_iters >= 0")
        if self.box_inside < 1:
            raise ClearanceConfigError(f"need box_inside >= 1, got {self.box_inside}")
        if any(len(p) != 2 for p in self.exclude):
            raise ClearanceConfigError("exclude holds (capsule pattern, obstacle pattern) pairs")


@dataclasses.dataclass(frozen=True)
class ClearanceModel:
    """Arm capsules, obstacles and pair lists, a pytree (arrays are leaves, names are static).

    Obstacles are numbered in the order of ``scene.SceneIds.env_geoms``, the spool's ring geoms
    collapsed into one obstacle named ``"spool"``; ``obstacle_geoms`` lists their MuJoCo geoms.
    """

    cap_body: np.ndarray  # (n_cap,) index into the 7 arm bodies
    cap_ends: np.ndarray  # (n_cap, 2, 3) segment end points in the body frame [m]
    cap_radius: np.ndarray  # (n_cap,) [m]
    box_center: np.ndarray  # (n_box, 3) world [m]
    box_rot: np.ndarray  # (n_box, 3, 3) world-from-box rotation
    box_half: np.ndarray  # (n_box, 3) half sizes [m]
    plane_normal: np.ndarray  # (n_plane, 3) world unit normals
    plane_offset: np.ndarray  # (n_plane,) normal . point [m]
    spool_rot: np.ndarray  # (3, 3) world-from-spool rotation (axis = its z)
    spool_dims: np.ndarray  # (4,) r_in, r_out, z_bottom, z_top [m] in the spool frame
    held_dims: np.ndarray  # (3,) radius through the ring's corners, z_bottom, z_top [m]
    box_pairs: np.ndarray  # (P_box, 2) capsule index, box index
    plane_pairs: np.ndarray  # (P_plane, 2) capsule index, plane index
    spool_pairs: np.ndarray  # (P_spool,) capsule index
    held_pairs: np.ndarray  # (P_held,) capsules a held spool can hit (not rigid with the grasp)
    box_obstacle: np.ndarray  # (n_box,) obstacle index of each box
    plane_obstacle: np.ndarray  # (n_plane,) obstacle index of each plane
    spool_obstacle: int = dataclasses.field(metadata={"static": True})
    capsule_names: tuple[str, ...] = dataclasses.field(metadata={"static": True})
    obstacle_names: tuple[str, ...] = dataclasses.field(metadata={"static": True})
    obstacle_geoms: tuple[tuple[int, ...], ...] = dataclasses.field(metadata={"static": True})
    capsule_geoms: tuple[int, ...] = dataclasses.field(metadata={"static": True})
    arm_bodies: tuple[int, ...] = dataclasses.field(metadata={"static": True})
    spool_samples: int = dataclasses.field(metadata={"static": True})
    spool_iters: int = dataclasses.field(metadata={"static": True})
    box_inside: int = dataclasses.field(metadata={"static": True})
    spool_ring_error: float = dataclasses.field(metadata={"static": True})
    boxes_upright: bool = dataclasses.field(metadata={"static": True})  # all box z axes vertical

    @property
    def n_obstacles(self) -> int:
        return len(self.obstacle_names)


_STATIC = [f.name for f in dataclasses.fields(ClearanceModel) if f.metadata.get("static")]
jax.tree_util.register_dataclass(
    ClearanceModel,
    data_fields=[f.name for f in dataclasses.fields(ClearanceModel) if f.name not in _STATIC],
    meta_fields=_STATIC,
)


class Clearance(NamedTuple):
    """Clearance of one configuration [m] (negative = penetration depth).

    ``d_min`` () is the minimum over all evaluated pairs, ``per_obstacle`` (n_obstacles,) the
    minimum over capsules for each obstacle (+inf where no pair is evaluated, e.g. the spool
    when excluded), ``capsule`` / ``obstacle`` () int the indices of the closest pair.
    """

    d_min: jax.Array
    per_obstacle: jax.Array
    capsule: jax.Array
    obstacle: jax.Array


# ----------------------------------------------------------------------------- model building


def _capsules(cell: Scene):
    model, arm_bodies = cell.model, list(cell.ids.arm_bodies)
    body, ends, radius, names = [], [], [], []
    for g in cell.ids.arm_collision_geoms:
        if model.geom_type[g] != mujoco.mjtGeom.mjGEOM_CAPSULE:
            raise ClearanceModelError(f"arm collision geom {model.geom(g).name!r} is no capsule")
        half = quat_mat(model.geom_quat[g])[:, 2] * model.geom_size[g, 1]
        body.append(arm_bodies.index(model.geom_bodyid[g]))
        ends.append([model.geom_pos[g] - half, model.geom_pos[g] + half])
        radius.append(model.geom_size[g, 0])
        names.append(model.geom(g).name)
    return np.array(body), np.array(ends), np.array(radius), tuple(names)


def _pairs(names_c, names_o, kinds, exclude):
    keep = np.ones((len(names_c), len(names_o)), dtype=bool)
    for pc, po in exclude:
        hit = np.array([[fnmatch.fnmatch(c, pc) and fnmatch.fnmatch(o, po) for o in names_o]
                        for c in names_c])
        if not hit.any():
            raise ClearanceConfigError(f"exclude pattern {(pc, po)!r} matches no pair")
        keep &= ~hit
    return [np.argwhere(keep[:, kinds == k]) for k in range(3)]


def _obstacles(cell: Scene) -> tuple[list, list, np.ndarray]:
    """The environment's obstacles: names, geom ids (the spool's ring geoms as one obstacle)
    and kinds (0 box, 1 plane, 2 spool)."""
    model, ids = cell.model, cell.ids
    spool_set = set(ids.spool_geoms.tolist())
    names, geoms, kinds = [], [], []
    for g in ids.env_geoms:
        if g in spool_set:
            if SPOOL_NAME not in names:
                names.append(SPOOL_NAME)
                geoms.append(tuple(ids.spool_geoms.tolist()))
                kinds.append(2)
            continue
        kind = {int(mujoco.mjtGeom.mjGEOM_BOX): 0, int(mujoco.mjtGeom.mjGEOM_PLANE): 1}.get(
            int(model.geom_type[g]))
        if kind is None:
            raise ClearanceModelError(f"environment geom {model.geom(g).name!r}: only boxes, "
                                      "planes and the spool ring are supported")
        names.append(model.geom(g).name)
        geoms.append((int(g),))
        kinds.append(kind)
    kinds = np.array(kinds)
    if (kinds == 2).sum() != 1 or np.any(model.geom_bodyid[ids.spool_geoms] != ids.spool_body):
        raise ClearanceModelError("expected one spool obstacle: the ring geoms of body 'spool'")
    return names, geoms, kinds


def build(cell: Scene, config: ClearanceConfig = ClearanceConfig()) -> ClearanceModel:
    """Build the clearance model of the loaded cell (once, at load time; NumPy, not jitted).

    Raises:
        ClearanceModelError: an arm collision geom is no capsule, an environment geom is neither
            box nor plane, or the spool geoms are not one upright ring of equal radial boxes.
        ClearanceConfigError: an ``exclude`` pattern pair matches nothing.
    """
    model, ids = cell.model, cell.ids
    data = mujoco.MjData(model)
    mujoco.mj_kinematics(model, data)
    cap_body, cap_ends, cap_radius, cap_names = _capsules(cell)
    names, geoms, kinds = _obstacles(cell)
    first = np.array([gs[0] for gs in geoms])
    boxes, planes = first[kinds == 0], first[kinds == 1]
    box_p, plane_p, spool_p = _pairs(cap_names, names, kinds, config.exclude)
    try:
        spool_dims, ring_error = ring_dims(model, ids.spool_geoms)
    except RingGeometryError as e:
        raise ClearanceModelError(str(e)) from e
    xmat = data.geom_xmat.reshape(-1, 3, 3)
    normals = xmat[planes, :, 2].reshape(-1, 3)
    return ClearanceModel(
        cap_body=cap_body, cap_ends=cap_ends, cap_radius=cap_radius,
        box_center=data.geom_xpos[boxes].reshape(-1, 3), box_rot=xmat[boxes].reshape(-1, 3, 3),
        box_half=model.geom_size[boxes].reshape(-1, 3),
        plane_normal=normals,
        plane_offset=np.einsum("ij,ij->i", normals, data.geom_xpos[planes].reshape(-1, 3)),
        spool_rot=data.xmat[ids.spool_body].reshape(3, 3).copy(), spool_dims=spool_dims,
        held_dims=ring_envelope(model, ids.spool_geoms),
        box_pairs=box_p.reshape(-1, 2), plane_pairs=plane_p.reshape(-1, 2),
        spool_pairs=spool_p[:, 0],
        held_pairs=spool_p[np.isin(ids.arm_collision_geoms[spool_p[:, 0]],
                                   held_spool_capsules(cell)), 0],
        box_obstacle=np.flatnonzero(kinds == 0), plane_obstacle=np.flatnonzero(kinds == 1),
        spool_obstacle=int(np.flatnonzero(kinds == 2)[0]),
        capsule_names=cap_names, obstacle_names=tuple(names), obstacle_geoms=tuple(geoms),
        capsule_geoms=tuple(int(g) for g in ids.arm_collision_geoms),
        arm_bodies=tuple(int(b) for b in ids.arm_bodies),
        spool_samples=config.spool_samples, spool_iters=config.spool_iters,
        box_inside=config.box_inside,
        spool_ring_error=ring_error,
        boxes_upright=bool(np.all(np.abs(xmat[boxes, 2, 2]) > 1 - 1e-9)),
    )


# ----------------------------------------------------------------------------- the cell


def arm_poses(cm: ClearanceModel, xpos, xmat) -> tuple[jax.Array, jax.Array]:
    """The 7 arm bodies' poses from full body arrays (native ``MjData`` or ``mjx.Data``).

    Args:
        xpos: (nbody, 3) body positions [m]; xmat: (nbody, 9) or (nbody, 3, 3) rotations.

    Returns:
        xpos (7, 3) and xmat (7, 3, 3) of link1..link6 + gripper.
    """
    idx = np.array(cm.arm_bodies, dtype=np.int32)
    return jnp.asarray(xpos)[idx], jnp.asarray(xmat).reshape(-1, 3, 3)[idx]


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
    body = arr["cap_body"]
    return xpos[body, None] + jnp.einsum("cij,cej->cei", xmat[body], arr["cap_ends"])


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
        >>> from textile_mjx import clearance, scene
        >>> cell = scene.load_scene(); cm = clearance.build(cell)
        >>> xpos, xmat = clearance.arm_poses(cm, *(lambda d: (d.xpos, d.xmat))(cell.make_data()))
        >>> spool = cell.task.B - cell.task.spool_to_B
        >>> g = jax.grad(lambda x: clearance.clearance(cm, x, xmat, spool).d_min)(xpos)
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
