"""Signed distances [m] between the arm (and a held spool) and the cell, read from the MJCF.

One concept in seven small modules, imports pointing down:

    held        the arm holding the spool (segment 2 of the cycle): :func:`clearance_holding`
    certified   the same d_min from a broadphase and a few exact pairs: :func:`clearance_certified`
    arm         the arm's clearance d_min and every pair's distance: :func:`clearance`
    model       the capsules, obstacles and pairs read once from the MJCF: :func:`build`
    spool_ring  the spool's ring of boxes as one annulus; the links a held spool can touch
    broad       lower bounds of the segment-box and segment-annulus distances
    sdf         segment-box, segment-annulus, segment-cylinder and cylinder-box distances

This package presents the API the rest of the project calls (``collision.build``,
``collision.clearance``, ...); the primitives stay in :mod:`.sdf`.

Example:
    >>> from textile_mjx import collision, scene
    >>> cell = scene.load_scene()
    >>> cm = collision.build(cell)
    >>> len(cm.capsule_names), cm.obstacle_names[-1]
    (11, 'spool')
"""

from textile_mjx.collision.arm import (
    Clearance,
    arm_poses,
    capsules,
    clearance,
    pair_distances,
    pair_names,
)
from textile_mjx.collision.certified import clearance_certified, fallback_steps
from textile_mjx.collision.held import (
    clearance_holding,
    held_spool_arm_distances,
    held_spool_distances,
)
from textile_mjx.collision.model import (
    SPOOL_NAME,
    ClearanceConfig,
    ClearanceConfigError,
    ClearanceError,
    ClearanceInputError,
    ClearanceModel,
    ClearanceModelError,
    build,
)

__all__ = [
    "SPOOL_NAME",
    "Clearance",
    "ClearanceConfig",
    "ClearanceConfigError",
    "ClearanceError",
    "ClearanceInputError",
    "ClearanceModel",
    "ClearanceModelError",
    "arm_poses",
    "build",
    "capsules",
    "clearance",
    "clearance_certified",
    "clearance_holding",
    "fallback_steps",
    "held_spool_arm_distances",
    "held_spool_distances",
    "pair_distances",
    "pair_names",
]
