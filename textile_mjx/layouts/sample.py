"""Layouts of the table obstacles: what a layout is, its ranges, and the seeded draw of one.

A layout is up to ``max_boxes`` upright boxes standing on the table top, each with its own half
sizes, place and yaw; the spool stands in Region 1 (its place is the episode's B) at least
``spool_gap`` from every box, so that the tool can still come down over it, and, given the arm
at its goal configuration (``clear_of``), every box is at least ``goal_gap`` from it, so that
the goal can still be reached. The gantry, the
platform, the table, its legs and the pedestal do not move. Boxes may touch or overlap one
another (a union of boxes is one more obstacle shape). A box left out is parked far below the
floor (``PARK``), so every layout has the same shapes and one compiled step serves them all.
"""

from __future__ import annotations

import dataclasses
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

__all__ = ["PARK", "PARK_HALF", "Capsules", "Layout", "LayoutConfig", "LayoutConfigError",
           "Table", "box_clearance", "footprint_gap", "sample"]

#: [m] the centre of a box left out of a layout: 10 m below the floor, out of every pair's reach
PARK = np.array([0.0, 0.0, -10.0])
#: [m] the half sizes of a parked box
PARK_HALF = np.array([0.01, 0.01, 0.01])


class LayoutConfigError(ValueError):
    """A layout range is empty, negative, or does not fit the table or the cell."""


@dataclasses.dataclass(frozen=True)
class LayoutConfig:
    """The ranges a layout is drawn from (all lengths [m]).

    ``min_boxes``..``max_boxes`` boxes (uniform count; ``max_boxes`` at most the cell's
    ``obstacle_*`` boxes, :func:`textile_mjx.layouts.slots`), half sizes uniform in
    ``[half_lo, half_hi]`` per axis (x, y in the box frame, z up), yaw uniform in [0, pi), the
    centre uniform over the table top where the whole footprint stays on it, the bottom on the
    top. A box is kept when its footprint is at least ``spool_gap`` from the spool's outer
    radius and (when :func:`sample` is given the arm's goal configuration) the box at least
    ``goal_gap`` from the arm there; each box takes the first of ``candidates`` draws that
    is, and one with none is left out (its ``Layout.active`` is False: :func:`sample` never
    hides a missing box)."""

    min_boxes: int = 0
    max_boxes: int = 4
    half_lo: tuple[float, float, float] = (0.04, 0.04, 0.04)
    half_hi: tuple[float, float, float] = (0.10, 0.10, 0.17)
    spool_gap: float = 0.10
    goal_gap: float = 0.02
    candidates: int = 32

    def __post_init__(self):
        if not (isinstance(self.min_boxes, int) and isinstance(self.max_boxes, int)
                and 0 <= self.min_boxes <= self.max_boxes and self.max_boxes >= 1):
            raise LayoutConfigError(f"need 0 <= min_boxes <= max_boxes, max_boxes >= 1; got "
                                    f"{self.min_boxes}, {self.max_boxes}")
        lo, hi = np.asarray(self.half_lo, float), np.asarray(self.half_hi, float)
        if lo.shape != (3,) or hi.shape != (3,) or not (np.all(lo > 0) and np.all(hi >= lo)):
            raise LayoutConfigError(f"need 0 < half_lo <= half_hi, three each; got "
                                    f"{self.half_lo}, {self.half_hi}")
        for name in ("spool_gap", "goal_gap"):
            if not getattr(self, name) >= 0:
                raise LayoutConfigError(f"need {name} >= 0, got {getattr(self, name)}")
        if not (isinstance(self.candidates, int) and self.candidates >= 1):
            raise LayoutConfigError(f"need candidates >= 1, got {self.candidates}")


class Table(NamedTuple):
    """The surface the boxes stand on: ``lo``, ``hi`` (2,) its x-y extent and ``top`` its
    height [m] (world); ``spool_radius`` the spool's outer radius [m]."""

    lo: np.ndarray
    hi: np.ndarray
    top: float
    spool_radius: float


class Layout(NamedTuple):
    """One layout (a pytree; a leading batch axis for many): ``center`` (K, 3) world [m],
    ``half`` (K, 3) half sizes [m], ``yaw`` (K,) [rad] about the world z axis, ``active``
    (K,) bool. An inactive box is parked (``PARK``, ``PARK_HALF``, yaw 0)."""

    center: jax.Array
    half: jax.Array
    yaw: jax.Array
    active: jax.Array


def _footprint(half, yaw):
    """Half extents (..., 2) along world x, y of a box's footprint turned by ``yaw``."""
    c, s = jnp.abs(jnp.cos(yaw)), jnp.abs(jnp.sin(yaw))
    return jnp.stack([c * half[..., 0] + s * half[..., 1], s * half[..., 0] + c * half[..., 1]],
                     -1)


def footprint_gap(center_xy, half, yaw, point_xy):
    """Horizontal distance [m] from ``point_xy`` (..., 2) to a box's footprint (0 inside)."""
    d = point_xy - center_xy
    c, s = jnp.cos(yaw), jnp.sin(yaw)
    local = jnp.stack([c * d[..., 0] + s * d[..., 1], -s * d[..., 0] + c * d[..., 1]], -1)
    out = jnp.maximum(jnp.abs(local) - half[..., :2], 0.0)
    return jnp.sqrt(jnp.sum(out * out, -1))


class Capsules(NamedTuple):
    """Capsules in the world: ``ends`` (C, 2, 3) their segments' end points [m], ``radius``
    (C,) [m] (the arm at one configuration: :func:`textile_mjx.collision.capsules`)."""

    ends: jax.Array
    radius: jax.Array


def box_clearance(capsules: Capsules, center, half, yaw) -> jax.Array:
    """Signed distance [m] between ``capsules`` and M upright boxes (``center`` (M, 3),
    ``half`` (M, 3), ``yaw`` (M,)): (M,) the minimum over the capsules, exact
    (:func:`textile_mjx.collision.sdf.segment_box_distance` less each radius)."""
    from textile_mjx.collision.sdf import segment_box_distance

    c, s = jnp.cos(yaw), jnp.sin(yaw)
    d = capsules.ends[:, :, None] - center  # (C, 2, M, 3) from each box centre

    def local(v):  # world -> the box frame (turned by yaw about z)
        return jnp.stack([c * v[..., 0] + s * v[..., 1], -s * v[..., 0] + c * v[..., 1],
                          v[..., 2]], -1)

    a, b = local(d[:, 0]), local(d[:, 1])  # (C, M, 3)
    dist = segment_box_distance(a, b, jnp.broadcast_to(half, a.shape))
    return jnp.min(dist - capsules.radius[:, None], axis=0)


def sample(key: jax.Array, cfg: LayoutConfig, table: Table, spool_xy: jax.Array,
           slots: int, clear_of: Capsules | None = None) -> Layout:
    """One layout of ``slots`` boxes (``slots >= cfg.max_boxes``; the rest parked) drawn from
    ``key`` around the spool at ``spool_xy`` (2,) [m], every box at least ``cfg.goal_gap``
    from ``clear_of`` when given (the arm at the episode's goal). Jittable; ``jax.vmap`` over
    keys and spool places for a batch.

    Raises:
        LayoutConfigError: ``slots`` is below ``cfg.max_boxes``, or the largest footprint does
            not fit on the table.
    """
    if slots < cfg.max_boxes:
        raise LayoutConfigError(f"max_boxes {cfg.max_boxes} > the cell's {slots} obstacle boxes")
    lo, hi = np.asarray(cfg.half_lo), np.asarray(cfg.half_hi)
    reach = float(np.hypot(hi[0], hi[1]))  # the largest footprint's half extent at any yaw
    if np.any(2 * reach >= np.asarray(table.hi) - np.asarray(table.lo)):
        raise LayoutConfigError(f"a box of half sizes {tuple(hi[:2])} does not fit on the table "
                                f"{tuple(table.lo)}..{tuple(table.hi)}")
    k_count, k_boxes = jax.random.split(key)
    count = jax.random.randint(k_count, (), cfg.min_boxes, cfg.max_boxes + 1)

    def one_box(k):
        k_half, k_yaw, k_pos = jax.random.split(k, 3)
        m = cfg.candidates
        half = jax.random.uniform(k_half, (m, 3), minval=lo, maxval=hi)
        yaw = jax.random.uniform(k_yaw, (m,), maxval=jnp.pi)
        ext = _footprint(half, yaw)
        u = jax.random.uniform(k_pos, (m, 2))
        xy = table.lo + ext + u * (table.hi - table.lo - 2 * ext)
        ok = footprint_gap(xy, half, yaw, spool_xy) >= table.spool_radius + cfg.spool_gap
        centers = jnp.concatenate([xy, table.top + half[:, 2:]], axis=-1)
        if clear_of is not None:
            ok &= box_clearance(clear_of, centers, half, yaw) >= cfg.goal_gap
        first = jnp.argmax(ok)
        center = centers[first]
        return center, half[first], yaw[first], ok[first]

    center, half, yaw, ok = jax.vmap(one_box)(jax.random.split(k_boxes, slots))
    active = ok & (jnp.arange(slots) < count)
    keep = active[:, None]
    return Layout(jnp.where(keep, center, PARK), jnp.where(keep, half, PARK_HALF),
                  jnp.where(active, yaw, 0.0), active)
