"""Conservative lower bounds [m] of segment-box and segment-annulus signed distances (broadphase).

Both bound the SDF over a segment by the SDF's monotone form evaluated at per-axis gaps. A box
SDF is ``|max(q, 0)| + min(max_i q_i, 0)`` with ``q_i = |p_i| - h_i``, non-decreasing in every
``q_i``; over a segment, ``|p_i| >= dist(0, [lo_i, hi_i])`` (the segment's extent along axis i
in the box frame), so the form at ``g_i = dist(0, [lo_i, hi_i]) - h_i`` bounds it from below:
the distance between the segment's bounding box and the box, exact for a segment along a box
axis, negative (a depth bound) where they overlap. The annulus SDF is the same form in the
meridian plane, ``q = (|rho - r_mid| - r_half, |z - z_mid| - z_half)``; along a segment ``rho``
lies in ``[rho_min, rho_max]`` (the distance from the axis to the segment's projection, and the
larger end radius: ``rho`` is convex along a segment), ``z`` between the end heights.

Each bound costs a few dozen FLOPs, against ~1 kFLOP (box) and ~2 kFLOP (annulus) for the exact
distances of :mod:`.sdf`, which they never exceed (tests/test_clearance.py checks them against
those). :mod:`.certified` uses them to skip pairs that cannot be the nearest.

Example:
    >>> import jax.numpy as jnp
    >>> from textile_mjx.collision import broad
    >>> a, b = jnp.array([2.0, -1.0, 0.0]), jnp.array([2.0, 1.0, 0.0])
    >>> float(broad.segment_box_bound(a, b, jnp.ones(3)))   # exact: the segment is axis-aligned
    1.0
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

__all__ = ["annulus_bound_xyz", "box_bound_xyz", "segment_annulus_bound", "segment_box_bound"]


def _form(q) -> jax.Array:
    """``|max(q, 0)| + min(max_i q_i, 0)`` of components ``q`` (a list), NaN-safe gradient at 0."""
    n2, top = 0.0, q[0]
    for x in q:
        n2, top = n2 + jnp.maximum(x, 0.0) ** 2, jnp.maximum(top, x)
    ok = n2 > 0
    return jnp.where(ok, jnp.sqrt(jnp.where(ok, n2, 1.0)), 0.0) + jnp.minimum(top, 0.0)


def _gap(lo, hi, centre=0.0):
    """Distance from ``centre`` to the interval [lo, hi] (0 inside)."""
    return jnp.maximum(jnp.maximum(lo - centre, centre - hi), 0.0)


def _xyz(v):
    return [v[..., i] for i in range(v.shape[-1])]


def box_bound_xyz(a, b, half) -> jax.Array:
    """:func:`segment_box_bound` of components: ``a``, ``b``, ``half`` lists of 3 arrays.

    Component-wise code (no trailing axis of size 3) is one fused loop on every XLA backend,
    which moves only its inputs and its result through memory."""
    return _form([_gap(jnp.minimum(x, y), jnp.maximum(x, y)) - h
                  for x, y, h in zip(a, b, half, strict=True)])


def segment_box_bound(a: jax.Array, b: jax.Array, half: jax.Array) -> jax.Array:
    """Lower bound [m] of :func:`.sdf.segment_box_distance` (same arguments, (..., 3) each).

    Returns:
        (...,) the signed distance between the box and the segment's bounding box in its frame.
    """
    return box_bound_xyz(_xyz(a), _xyz(b), _xyz(half))


def annulus_bound_xyz(a, b, dims) -> jax.Array:
    """:func:`segment_annulus_bound` of components: ``a``, ``b`` lists of 3 arrays."""
    dx, dy = b[0] - a[0], b[1] - a[1]
    dd = dx * dx + dy * dy
    t = jnp.clip(-(a[0] * dx + a[1] * dy) / jnp.where(dd > 0, dd, 1.0), 0.0, 1.0)

    def rho(x, y):
        return jnp.sqrt(jnp.maximum(x * x + y * y, jnp.finfo(jnp.result_type(x)).tiny))

    rho_min = rho(a[0] + t * dx, a[1] + t * dy)
    rho_max = jnp.maximum(rho(a[0], a[1]), rho(b[0], b[1]))
    r_mid, r_half = 0.5 * (dims[0] + dims[1]), 0.5 * (dims[1] - dims[0])
    z_mid, z_half = 0.5 * (dims[2] + dims[3]), 0.5 * (dims[3] - dims[2])
    return _form([_gap(rho_min, rho_max, r_mid) - r_half,
                  _gap(jnp.minimum(a[2], b[2]), jnp.maximum(a[2], b[2]), z_mid) - z_half])


def segment_annulus_bound(a: jax.Array, b: jax.Array, dims: jax.Array) -> jax.Array:
    """Lower bound [m] of :func:`.sdf.segment_annulus_distance`, batched.

    Args:
        a, b: (..., 3) segment end points in the cylinder frame [m].
        dims: (4,) r_in, r_out, z_bottom, z_top [m].

    Returns:
        (...,) the annulus SDF's form at the segment's radial and axial extents.
    """
    return annulus_bound_xyz(_xyz(a), _xyz(b), dims)
