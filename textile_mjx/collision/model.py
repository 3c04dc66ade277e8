"""The clearance model: the arm's collision capsules, the cell's obstacles and the pairs between
them, read once from the compiled MJCF (:func:`build`; NumPy, not jitted) into a
:class:`ClearanceModel` pytree that :mod:`textile_mjx.collision` evaluates.

The arm's collision geoms (contype 1) must be capsules; the environment's geoms boxes or planes,
except the spool's ring of radial boxes, which becomes one hollow-cylinder obstacle named
``"spool"`` (:mod:`.spool_ring` derives its radii and height and the error of the
annulus against the ring).
"""

from __future__ import annotations

import dataclasses
import fnmatch

import jax
import mujoco
import numpy as np

from textile_mjx.collision.spool_ring import (
    RingGeometryError,
    held_spool_capsules,
    quat_mat,
    ring_dims,
    ring_envelope,
)
from textile_mjx.scene import Scene

__all__ = [
    "ClearanceConfig",
    "ClearanceConfigError",
    "ClearanceError",
    "ClearanceInputError",
    "ClearanceModel",
    "ClearanceModelError",
    "SPOOL_NAME",
    "build",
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
            (:func:`.sdf.segment_box_distances`): the box distances are exact while
            at most this many capsule axes meet a box (at most 9 did over 4,000 random
            configurations of the cell); 154 (every pair) is always exact.
        narrow_box, narrow_spool: capsule-box and capsule-spool pairs >= 1 per configuration
            that :func:`textile_mjx.collision.clearance_certified` evaluates exactly before
            checking its certificate (the pairs of smallest lower bound); more are evaluated
            only where the certificate fails.
    """

    exclude: tuple[tuple[str, str], ...] = ()
    spool_samples: int = 16
    spool_iters: int = 12
    box_inside: int = 16
    narrow_box: int = 4
    narrow_spool: int = 1

    def __post_init__(self):
        if self.spool_samples < 3 or self.spool_iters < 0:
            raise ClearanceConfigError("need spool_samples >= 3 and spool_iters >= 0")
        if self.box_inside < 1:
            raise ClearanceConfigError(f"need box_inside >= 1, got {self.box_inside}")
        if self.narrow_box < 1 or self.narrow_spool < 1:
            raise ClearanceConfigError("need narrow_box >= 1 and narrow_spool >= 1, got "
                                       f"{self.narrow_box} and {self.narrow_spool}")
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
    narrow_box: int = dataclasses.field(metadata={"static": True})
    narrow_spool: int = dataclasses.field(metadata={"static": True})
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
        narrow_box=config.narrow_box, narrow_spool=config.narrow_spool,
        spool_ring_error=ring_error,
        boxes_upright=bool(np.all(np.abs(xmat[boxes, 2, 2]) > 1 - 1e-9)),
    )
