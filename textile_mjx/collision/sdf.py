"""Signed distances [m] from line segments to boxes and hollow cylinders, in pure JAX.

The building blocks of :mod:`textile_mjx.collision` (capsule = segment + radius). Both functions
find the closest segment parameter t* in [0, 1] under ``stop_gradient`` and re-evaluate the SDF
at t*, so gradients follow the envelope theorem (exact where the SDF is smooth in t at t*, i.e.
outside the obstacle); norms are NaN-safe at zero. Inside a box the minimum sits at a kink, where
t* is kept differentiable instead (see ``_interior_t``); inside the spool's material the gradient
is that of the SDF piece active at t*, a one-sided derivative.

* :func:`segment_box_distance` is exact. The squared exterior distance along the segment is a
  convex piecewise quadratic in t; its derivative is monotone, piecewise linear, with 6
  breakpoints (the slab planes), so its sign at {0, 1, breakpoints} brackets the root between two
  consecutive breakpoints and one linear interpolation gives t* (no sort, no iteration). Inside,
  the SDF is max_i(|p_i(t)| - h_i), piecewise linear: its minimum is at an end or at one of the
  15 crossings of its 6 lines, all of which are evaluated. About 1.1 kFLOP per pair.
* :func:`segment_annulus_distance` samples and refines: the annulus is not convex. Its SDF is
  exact (a rectangle in the meridian plane) and the solid cylinder's convex SDF bounds it from
  below by at most r_in, which confines t* to an interval; that interval is split where the
  segment passes closest to the axis (each half crosses the wall at most once), and each half is
  sampled and refined by golden section. About 2 kFLOP per pair with 16 samples and 12 steps.

Example:
    >>> import jax.numpy as jnp
    >>> from textile_mjx.collision import sdf
    >>> a, b = jnp.array([2.0, -1.0, 0.0]), jnp.array([2.0, 1.0, 0.0])
    >>> float(sdf.segment_box_distance(a, b, jnp.ones(3)))
    1.0
"""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp
import numpy as np

__all__ = ["cylinder_box_distance", "segment_annulus_distance", "segment_box_distance",
           "segment_box_distances", "segment_cylinder_distance"]

_INV_PHI = float((np.sqrt(5.0) - 1.0) / 2.0)
_LINE_I, _LINE_J = np.triu_indices(6, 1)  # the 15 pairs of the 6 slab lines
_LINE_I, _LINE_J = _LINE_I.astype(np.int32), _LINE_J.astype(np.int32)
_PARALLEL = 1e-9  # [m] |alpha_j - alpha_i| below which two slab lines count as parallel
#: the spool pairs' golden-section and bisection loops: rolled (1), unrolled (True), or None:
#: unrolled on an accelerator, rolled on the CPU. On the H100 unrolling them made the
#: kinematic step 1.14x faster at batch 65536; on the 2-core CPU it gave 7% at batch 1024 for a
#: second more compile, which the test suite pays in every program (BENCHMARKS.md).
_UNROLL_SEARCH: int | bool | None = None


def _unroll() -> int | bool:
    if _UNROLL_SEARCH is not None:
        return _UNROLL_SEARCH
    return 1 if jax.default_backend() == "cpu" else True


def _safe_norm(v: jax.Array) -> jax.Array:
    """Euclidean norm over the last axis, with a zero (not NaN) gradient at the origin."""
    n2 = jnp.sum(v * v, axis=-1)
    ok = n2 > 0
    return jnp.where(ok, jnp.sqrt(jnp.where(ok, n2, 1.0)), 0.0)


def _xyz(x: jax.Array) -> list:
    """The 3 components of ``x`` (..., 3) as a list: the box code below is written per
    component, so that XLA fuses it into a few loops instead of materialising (..., k, 3)
    intermediates between reductions."""
    return [x[..., i] for i in range(3)]


def _max_all(xs):
    out = xs[0]
    for x in xs[1:]:
        out = jnp.maximum(out, x)
    return out


def _min_all(xs):
    out = xs[0]
    for x in xs[1:]:
        out = jnp.minimum(out, x)
    return out


def _box_sdf(p: list, half: list) -> jax.Array:
    """Box SDF at points ``p`` (components) for half sizes ``half`` (components)."""
    q = [jnp.abs(pi) - hi for pi, hi in zip(p, half, strict=True)]
    n2 = sum(jnp.maximum(qi, 0.0) ** 2 for qi in q)
    ok = n2 > 0
    return jnp.where(ok, jnp.sqrt(jnp.where(ok, n2, 1.0)), 0.0) + jnp.minimum(_max_all(q), 0.0)


def _slope(c, d, half, t):
    """g'(t) / 2 of the squared exterior distance g at t along p(t) = c + d t (box frame)."""
    out = 0.0
    for ci, di, hi in zip(c, d, half, strict=True):
        p = ci + di * t
        out = out + di * jnp.sign(p) * jnp.maximum(jnp.abs(p) - hi, 0.0)
    return out


def _exterior_t(c, d, half):
    """Minimiser in [0, 1] of the exterior distance along p(t) = c + d t (box frame), exact."""
    ts = [jnp.zeros_like(c[0]), jnp.ones_like(c[0])]
    for ci, di, hi in zip(c, d, half, strict=True):
        safe_d = jnp.where(di == 0, 1.0, di)
        for h in (hi, -hi):
            ts.append(jnp.clip(jnp.where(di == 0, 0.0, (h - ci) / safe_d), 0.0, 1.0))
    slopes = [_slope(c, d, half, t) for t in ts]
    lo = _max_all([jnp.where(s <= 0, t, 0.0) for s, t in zip(slopes, ts, strict=True)])
    hi = _min_all([jnp.where(s >= 0, t, 1.0) for s, t in zip(slopes, ts, strict=True)])
    s_lo, s_hi = _slope(c, d, half, lo), _slope(c, d, half, hi)
    den = s_hi - s_lo
    frac = jnp.clip(jnp.where(den > 0, -s_lo / jnp.where(den > 0, den, 1.0), 0.0), 0.0, 1.0)
    return lo + (hi - lo) * frac


def _interior_t(c, d, half):
    """Minimiser of max_k (alpha_k t + beta_k), the 6 lines sigma p_i(t) - h_i, and its value.

    The minimiser is an end or a crossing of two lines, chosen without gradient; the chosen
    crossing is differentiable in (c, d, half), so the depth's gradient follows the crossing as
    it moves (the exact derivative at the kink).
    """
    alpha = [*d, *(-x for x in d)]
    beta = [*(ci - hi for ci, hi in zip(c, half, strict=True)),
            *(-ci - hi for ci, hi in zip(c, half, strict=True))]

    def crossing(i, j):
        den, num = alpha[j] - alpha[i], beta[i] - beta[j]
        # (nearly) parallel lines: no crossing inside the segment that the ends do not cover.
        # The threshold keeps d(num/den)/d(den) = -num/den^2 finite in float32: a segment along
        # a box axis has den ~ 1e-20, den^2 flushes to 0 and the unselected branch's infinite
        # partial times its zero cotangent would make the whole gradient NaN.
        par = jnp.abs(den) <= _PARALLEL
        return jnp.where(par, 0.0, num / jnp.where(par, 1.0, den))

    sg = jax.lax.stop_gradient
    cross = [jnp.clip(crossing(i, j), 0.0, 1.0) for i, j in zip(_LINE_I, _LINE_J, strict=True)]
    cand = [jnp.zeros_like(c[0]), jnp.ones_like(c[0]), *cross]
    a_s, b_s = [sg(x) for x in alpha], [sg(x) for x in beta]
    best, best_t = None, None
    for t in cand:  # the first of the smallest (as argmin)
        worst = _max_all([a * sg(t) + b for a, b in zip(a_s, b_s, strict=True)])
        if best is None:
            best, best_t = worst, t
        else:
            better = worst < best
            best, best_t = jnp.where(better, worst, best), jnp.where(better, t, best_t)
    return best_t, best


@jax.jit
def segment_box_distance(a: jax.Array, b: jax.Array, half: jax.Array) -> jax.Array:
    """Signed distance [m] from segments a-b to boxes centred at the origin, axis-aligned.

    Args:
        a, b: (..., 3) segment end points in the box frame [m] (a == b is a point).
        half: (..., 3) box half sizes [m].

    Returns:
        (...,) min over the segment of the box SDF: exact, negative inside (penetration depth).

    Example:
        >>> import jax.numpy as jnp
        >>> d = segment_box_distance(jnp.array([2.0, -1, 0]), jnp.array([2.0, 1, 0]), jnp.ones(3))
        >>> float(d)
        1.0
    """
    return segment_box_distances(*jnp.broadcast_arrays(a, b, half), inside=-1)


@functools.partial(jax.jit, static_argnames="inside")
def segment_box_distances(a: jax.Array, b: jax.Array, half: jax.Array, inside: int) -> jax.Array:
    """:func:`segment_box_distance` of P pairs, the interior search on ``inside`` of them only.

    The interior candidates (17 parameters x 6 lines per pair) cost about twice the exterior
    minimiser and matter only for a segment that meets its box, which is rare: over 4,000 random
    configurations of the cell within the joint limits at most 9 of the 154 capsule-box pairs
    did. So the exterior minimiser runs on every pair and the interior search on the ``inside``
    pairs that are deepest at it (``lax.top_k``). The result equals :func:`segment_box_distance`
    while at most ``inside`` segments meet their boxes; past that, the other meeting pairs keep
    the SDF at the exterior minimiser, <= 0 up to rounding (the contact stays flagged) but
    possibly shallower than their deepest point.

    Args:
        a, b: (P, 3) segment end points, each in its box's frame [m] (any leading axes when
            every pair gets the interior search).
        half: (P, 3) box half sizes [m].
        inside: pairs (static) that get the interior search; min(inside, P) are used, all of
            them where ``inside`` < 0 or >= P.

    Returns:
        (P,) signed distances [m].
    """
    sg = jax.lax.stop_gradient
    c, d, h = _xyz(a), _xyz(b - a), _xyz(half)
    t_out = sg(_exterior_t(*(sg(x) for x in (c, d, h))))
    if inside < 0 or inside >= a.shape[0]:
        t_in, depth = _interior_t(c, d, h)
        t = jnp.where(depth <= 0, t_in, t_out)
    elif inside == 0:
        t = t_out
    else:
        at = [ci + t_out * di for ci, di in zip(c, d, strict=True)]
        _, idx = jax.lax.top_k(-sg(_box_sdf(at, h)), int(inside))
        t_in, depth = _interior_t(*([x[idx] for x in v] for v in (c, d, h)))
        t = t_out.at[idx].set(jnp.where(depth <= 0, t_in, t_out[idx]))
    return _box_sdf([ci + t * di for ci, di in zip(c, d, strict=True)], h)


def cylinder_box_distance(center: jax.Array, radius: jax.Array, half_height: jax.Array,
                          half: jax.Array) -> jax.Array:
    """Signed distance [m] between upright solid cylinders and boxes, in the box frame.

    The cylinder's axis is the box's z axis (a box yawed about the vertical, a cylinder
    upright). Both are convex, so their distance is the SDF of their Minkowski sum at the
    cylinder's centre; that sum is a product, (rectangle + disc) x interval, whose SDF combines
    a 2-D rounded-rectangle SDF and a 1-D one as a box SDF does its axes: exact, inside too
    (negative: the translational penetration depth).

    Args:
        center: (..., 3) cylinder centres in the box frame [m].
        radius, half_height: (...,) the cylinders' radius and half height [m].
        half: (..., 3) box half sizes [m].

    Example:
        >>> import jax.numpy as jnp
        >>> one = jnp.ones(())
        >>> float(cylinder_box_distance(jnp.array([3.0, 0, 0.5]), one, one, jnp.ones(3)))
        1.0
    """
    q = jnp.abs(center) - half
    q_xy = q[..., :2]
    d_xy = _safe_norm(jnp.maximum(q_xy, 0.0)) + jnp.minimum(jnp.max(q_xy, axis=-1), 0.0) - radius
    d_z = q[..., 2] - half_height
    both = jnp.stack([d_xy, d_z], axis=-1)
    return _safe_norm(jnp.maximum(both, 0.0)) + jnp.minimum(jnp.max(both, axis=-1), 0.0)


def _annulus_sdf(p, dims, solid=False):
    """SDF of the meridian rectangle [r_in, r_out] x [z0, z1] (solid: no hole, convex)."""
    rho, z = _safe_norm(p[..., :2]), p[..., 2]
    radial = rho - dims[1] if solid else jnp.abs(rho - 0.5 * (dims[0] + dims[1])) - 0.5 * (
        dims[1] - dims[0])
    q = jnp.stack([radial, jnp.abs(z - 0.5 * (dims[2] + dims[3])) - 0.5 * (dims[3] - dims[2])], -1)
    return _safe_norm(jnp.maximum(q, 0.0)) + jnp.minimum(jnp.max(q, axis=-1), 0.0)


def _golden(f, lo, hi, iters):
    x1, x2 = hi - _INV_PHI * (hi - lo), lo + _INV_PHI * (hi - lo)

    def step(_, s):
        lo, hi, x1, x2, f1, f2 = s
        left = f1 < f2
        lo, hi = jnp.where(left, lo, x1), jnp.where(left, x2, hi)
        n1 = jnp.where(left, hi - _INV_PHI * (hi - lo), x2)
        n2 = jnp.where(left, x1, lo + _INV_PHI * (hi - lo))
        fn = f(jnp.where(left, n1, n2))
        return lo, hi, n1, n2, jnp.where(left, fn, f2), jnp.where(left, f1, fn)

    _, _, x1, x2, f1, f2 = jax.lax.fori_loop(0, iters, step, (lo, hi, x1, x2, f(x1), f(x2)),
                                             unroll=_unroll())
    return jnp.where(f1 < f2, x1, x2), jnp.minimum(f1, f2)


def _bisect(inside, out, inn, iters):
    """Outer end of a bracket of the boundary of ``inside`` (true at inn) between out and inn."""

    def step(_, s):
        mid = 0.5 * (s[0] + s[1])
        ok = inside(mid)
        return jnp.where(ok, s[0], mid), jnp.where(ok, mid, s[1])

    return jax.lax.fori_loop(0, iters, step, (out, inn), unroll=_unroll())[0]


def _sample_refine(f, lo, hi, samples, iters):
    """Best of ``samples`` uniform samples of f on [lo, hi], refined by golden section."""
    grid = lo + (hi - lo) * jnp.linspace(0.0, 1.0, samples, dtype=lo.dtype)
    vals = f(grid)
    k = jnp.argmin(vals)
    t, v = _golden(f, grid[jnp.maximum(k - 1, 0)], grid[jnp.minimum(k + 1, samples - 1)], iters)
    return jnp.where(v < vals[k], t, grid[k]), jnp.minimum(v, vals[k])


@functools.partial(jax.jit, static_argnames="iters")
def segment_cylinder_distance(a, b, radius, z_bottom, z_top, iters: int = 30) -> jax.Array:
    """Signed distance [m] from segment a-b to a solid cylinder about the z axis.

    The cylinder's SDF is convex, so along the segment it is unimodal: golden section finds
    t* (``iters`` steps shrink its bracket to 0.618^iters of the segment: 5e-7 for 30), under
    ``stop_gradient``, and the SDF is re-evaluated there.

    Args:
        a, b: (3,) segment end points in the cylinder frame [m].
        radius: () [m]; z_bottom, z_top: () the cylinder's extent along z [m].
        iters: golden-section steps.

    Returns:
        () min of the SDF over the segment (negative inside).

    Example:
        >>> import jax.numpy as jnp
        >>> a, b = jnp.array([-1.0, 0.3, 0.2]), jnp.array([1.0, 0.3, 0.2])
        >>> round(float(segment_cylinder_distance(a, b, 0.1, 0.0, 0.28)), 6)
        0.2
    """
    dims = jnp.stack([jnp.zeros_like(radius), radius, z_bottom, z_top])
    c, d, dm = (jax.lax.stop_gradient(x) for x in (a, b - a, dims))
    zero, one = jnp.zeros((), c.dtype), jnp.ones((), c.dtype)
    t = _golden(lambda t: _annulus_sdf(c + t[..., None] * d, dm, solid=True), zero, one, iters)[0]
    return _annulus_sdf(a + jax.lax.stop_gradient(t) * (b - a), dims, solid=True)


@functools.partial(jax.jit, static_argnames=("samples", "iters"))
def segment_annulus_distance(a, b, dims, samples: int = 16, iters: int = 12) -> jax.Array:
    """Signed distance [m] from segment a-b to a hollow cylinder about the z axis.

    The minimiser lies where the solid cylinder's SDF (a convex lower bound, found by golden
    section) is below the annulus SDF at the solid minimiser: an interval, bracketed by
    bisection, split at the point closest to the axis; each half is sampled, then refined.
    Error vs a dense float64 search < 2e-5 m (16 samples, 12 steps), < 0.5 mm with 8 and 8.

    Args:
        a, b: (3,) segment end points in the cylinder frame [m].
        dims: (4,) r_in, r_out, z_bottom, z_top [m]: the meridian rectangle.
        samples, iters: samples of the interval; golden-section and bisection steps.

    Returns:
        () min of the annulus SDF over the segment (negative inside the material).

    Example:
        >>> import jax.numpy as jnp
        >>> dims = jnp.array([0.035, 0.11, 0.0, 0.28])
        >>> a, b = jnp.array([-1.0, 0, 0.38]), jnp.array([1.0, 0, 0.38])
        >>> round(float(segment_annulus_distance(a, b, dims)), 6)
        0.1
    """
    c, d, dm = (jax.lax.stop_gradient(x) for x in (a, b - a, dims))

    def f(t, solid=False):
        return _annulus_sdf(c + t[..., None] * d, dm, solid)

    zero, one = jnp.zeros((), c.dtype), jnp.ones((), c.dtype)
    t_solid = _golden(lambda t: f(t, solid=True), zero, one, iters)[0]
    u = f(t_solid)

    def low(t):
        return f(t, solid=True) <= u

    lo, hi = _bisect(low, zero, t_solid, iters), _bisect(low, one, t_solid, iters)
    dxy = jnp.sum(d[:2] * d[:2])
    t_axis = jnp.clip(-jnp.sum(c[:2] * d[:2]) / jnp.where(dxy > 0, dxy, 1.0), lo, hi)
    t1, f1 = _sample_refine(f, lo, t_axis, (samples + 1) // 2, iters)
    t2, f2 = _sample_refine(f, t_axis, hi, (samples + 1) // 2, iters)
    t = jax.lax.stop_gradient(jnp.where(f1 < f2, t1, t2))
    return _annulus_sdf(a + t * (b - a), dims)
