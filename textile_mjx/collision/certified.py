"""The certified clearance: :func:`.arm.clearance`'s d_min from a few exact pairs and a proof.

Per configuration: a lower bound of every capsule-box and capsule-spool pair's distance
(:mod:`.broad`; the box bound on each half of the capsule's axis), the exact distance (:mod:`.sdf`)
of the ``narrow_box`` box pairs and ``narrow_spool`` spool pairs of smallest bound (capsule-plane
pairs are exact and cheap: all evaluated), then the certificate: no skipped pair's bound is below
the computed minimum, over all obstacles and over all but the spool. Where it fails, the next
round evaluates the next ``narrow_box`` box and ``narrow_spool`` spool pairs in the order of
their bounds, until it holds: one ``lax.while_loop`` whose first round is the narrowphase (most
configurations need no second; every round evaluates a pair, so it ends). So ``d_min``, the
spool-excluded minimum and the collision flag are those of every pair evaluated exactly, for a
fraction of the bytes (docs/notes/broadphase.md).

``per_obstacle[j]`` is the minimum over obstacle j's pairs of their exact values (evaluated) and
bounds (skipped): exact where below ``exact_below`` (the smallest skipped bound), a lower bound
of the exact value elsewhere. Gradients (a custom JVP, so ``jax.grad`` works through the loop):
each obstacle's nearest pair's exact distance differentiated (its bound's where it is a bound),
so d_min's is that of :func:`.arm.clearance`, the nearest pair's.

Example:
    >>> from textile_mjx import collision, scene
    >>> cell = scene.load_scene(); cm = collision.build(cell); data = cell.make_data()
    >>> xpos, xmat = collision.arm_poses(cm, data.xpos, data.xmat)
    >>> spool = cell.task.B - cell.task.spool_to_B
    >>> fast, full = (f(cm, xpos, xmat, spool) for f in (collision.clearance_certified,
    ...                                                   collision.clearance))
    >>> abs(float(fast.d_min - full.d_min)) < 1e-6, int(fast.obstacle) == int(full.obstacle)
    (True, True)
"""

from __future__ import annotations

import functools
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from textile_mjx.collision.arm import Clearance, _arrays, _capsule_ends, _check
from textile_mjx.collision.broad import annulus_bound_xyz, box_bound_xyz
from textile_mjx.collision.model import ClearanceModel
from textile_mjx.collision.sdf import segment_annulus_distance, segment_box_distances
from textile_mjx.precision import highest

__all__ = ["clearance_certified", "fallback_steps"]

#: [m] taken off every bound, so that float32 rounding cannot lift a bound above the exact value
SLACK = 1e-5


class _Spec(NamedTuple):
    """The static part of a certified evaluation (hashable)."""

    narrow_box: int
    narrow_spool: int
    box_inside: int
    samples: int
    iters: int
    spool_obstacle: int
    n_cap: int
    n_obs: int
    skip_spool: bool


class _Reduced(NamedTuple):
    per: jax.Array  # (n_obs,) exact where < exact_below, else a lower bound
    winner: jax.Array  # (n_obs,) int capsule of each obstacle's smallest value
    winner_exact: jax.Array  # (n_obs,) bool that value is an exact distance
    exact_below: jax.Array  # () the smallest skipped bound
    steps: jax.Array  # () int the fallback loop's steps


def _spec(cm: ClearanceModel, skip_spool: bool) -> _Spec:
    return _Spec(cm.narrow_box, cm.narrow_spool, cm.box_inside, cm.spool_samples,
                 cm.spool_iters, cm.spool_obstacle, len(cm.capsule_names), cm.n_obstacles,
                 bool(skip_spool))


#: the capsule axes of the exact pairs into their obstacles' frames: a matmul (True),
#: element-wise (False), or None: a matmul on the CPU, element-wise on an accelerator. On the
#: CPU the matmul's result is written once and read by each of the exact distance's loops
#: (element-wise, each of them recomputes it from the gathered frames: 48.0 -> 43.9 KB per
#: env of the reach step in XLA's count); on the H100 element-wise is 2-6% faster.
#: BENCHMARKS.md, "The env step's bytes below 40 KB".
_FRAMES_MATMUL: bool | None = None


def _into(p, rot, centre):
    """``rot^T (p - centre)`` (..., 3) for points ``p`` (..., 3), frames ``rot`` (..., 3, 3)
    and ``centre`` (..., 3) broadcast against them (:data:`_FRAMES_MATMUL`)."""
    d = p - centre
    matmul = jax.default_backend() == "cpu" if _FRAMES_MATMUL is None else _FRAMES_MATMUL
    if matmul:
        return jnp.einsum("...j,...ji->...i", d, rot)
    return (d[..., 0:1] * rot[..., 0, :] + d[..., 1:2] * rot[..., 1, :]
            + d[..., 2:3] * rot[..., 2, :])


def _into_xyz(p, rot, centre):
    """The components (a list of 3 arrays) of ``rot^T (p - centre)`` for points ``p`` (..., 3)
    and frames ``rot`` (..., 3, 3), ``centre`` (..., 3) broadcast against them: component-wise
    code fuses into one loop (see :func:`.broad.box_bound_xyz`)."""
    d = [p[..., j] - centre[..., j] for j in range(3)]
    return [d[0] * rot[..., 0, i] + d[1] * rot[..., 1, i] + d[2] * rot[..., 2, i]
            for i in range(3)]


def _box_bound(a, b, half):
    """The bound of :mod:`.broad` on each half of the segment a-b (component lists)."""
    m = [0.5 * (x + y) for x, y in zip(a, b, strict=True)]
    return jnp.minimum(box_bound_xyz(a, m, half), box_bound_xyz(m, b, half)) - SLACK


def _box_bounds(arr, ends, cap, box):
    """Bounds of the pairs (cap, box) (index arrays broadcast against each other)."""
    rot, centre = arr["box_rot"][box], arr["box_center"][box]
    a, b = (_into_xyz(ends[cap, e], rot, centre) for e in (0, 1))
    half = arr["box_half"][box]
    return _box_bound(a, b, [half[..., i] for i in range(3)]) - arr["cap_radius"][cap]


def _box_ends(arr, ends, cap, box):
    """(..., 2, 3) capsule ``cap``'s axis in box ``box``'s frame (index arrays of one shape)."""
    return _into(ends[cap], arr["box_rot"][box][..., None, :, :],
                 arr["box_center"][box][..., None, :])


def _box_exact(spec, arr, ends, cap, box):
    loc = _box_ends(arr, ends, cap, box)
    inside = min(cap.shape[0], spec.box_inside)
    return (segment_box_distances(loc[:, 0], loc[:, 1], arr["box_half"][box], inside)
            - arr["cap_radius"][cap])


def _spool_exact(spec, arr, ends, cap, spool_pos):
    loc = _into(ends[cap], arr["spool_rot"], spool_pos)
    d = jax.vmap(lambda a, b: segment_annulus_distance(
        a, b, arr["spool_dims"], samples=spec.samples, iters=spec.iters))(loc[:, 0], loc[:, 1])
    return d - arr["cap_radius"][cap]


def _spool_bound(arr, ends, cap, spool_pos):
    a, b = (_into_xyz(ends[cap, e], arr["spool_rot"], spool_pos) for e in (0, 1))
    return annulus_bound_xyz(a, b, arr["spool_dims"]) - arr["cap_radius"][cap] - SLACK


def _plane_distances(arr, ends, cap, plane):
    """(...) capsule ``cap`` to plane ``plane`` (index arrays broadcast together), exact."""
    n = arr["plane_normal"][plane]
    a, b = ends[cap, 0], ends[cap, 1]
    height = [sum(e[..., j] * n[..., j] for j in range(3)) for e in (a, b)]
    return (jnp.minimum(height[0], height[1]) - arr["plane_offset"][plane]
            - arr["cap_radius"][cap])


def _masks(spec, arr):
    """Which (capsule, column) are pairs: columns = boxes, planes, then the spool (unbatched)."""
    n_box, n_plane = arr["box_half"].shape[0], arr["plane_offset"].shape[0]
    box = jnp.zeros((spec.n_cap, n_box), bool).at[
        arr["box_pairs"][:, 0], arr["box_pairs"][:, 1]].set(True)
    plane = jnp.zeros((spec.n_cap, n_plane), bool).at[
        arr["plane_pairs"][:, 0], arr["plane_pairs"][:, 1]].set(True)
    spool = jnp.zeros((spec.n_cap,), bool)
    if not spec.skip_spool:
        spool = spool.at[arr["spool_pairs"]].set(True)
    return box, plane, spool


def _bounds(spec, arr, ends, spool_pos, include):
    """Box bounds (n_cap, n_box), exact plane distances (n_cap, n_plane) and spool bounds
    (n_cap,); inf: no pair."""
    box_mask, plane_mask, spool_mask = _masks(spec, arr)
    n_box, n_plane = box_mask.shape[1], plane_mask.shape[1]
    cap = jnp.arange(spec.n_cap)
    box = _box_bounds(arr, ends, cap[:, None], jnp.arange(n_box)[None, :])
    plane = _plane_distances(arr, ends, cap[:, None], jnp.arange(n_plane)[None, :])
    spool = jnp.where(spool_mask & include, _spool_bound(arr, ends, cap, spool_pos), jnp.inf)
    # written once: without the barrier XLA recomputes parts of them in each consumer
    return jax.lax.optimization_barrier((jnp.where(box_mask, box, jnp.inf),
                                         jnp.where(plane_mask, plane, jnp.inf), spool))


def _merge(col_min, col_win, d, cap, col):
    """Column minima (n_col,) and their capsules, updated with values d (k,) at (cap, col)."""
    cand = jnp.where(col[:, None] == jnp.arange(col_min.shape[0]), d[:, None], jnp.inf)
    better = jnp.min(cand, axis=0) < col_min
    return (jnp.where(better, jnp.min(cand, axis=0), col_min),
            jnp.where(better, cap[jnp.argmin(cand, axis=0)], col_win))


def _after(value, t, i):
    """Where the (value, flat index) of ``value`` comes after (t, i): not yet evaluated."""
    idx = jnp.arange(value.size).reshape(value.shape)
    return (value > t) | ((value == t) & (idx > i))


def _take(value, t, i, k):
    """The first ``k`` (value, flat index) of ``value`` after (t, i), in that order: their flat
    indices (k,) int32 and values (k,) (inf where fewer are left)."""
    cand = jnp.where(_after(value, t, i), value, jnp.inf).reshape(-1)
    neg, idx = jax.lax.top_k(-cand, k)
    return idx.astype(jnp.int32), -neg


def _last(t, i, vals, idx, done):
    """The (value, index) marker once the pairs ``idx`` of ascending ``vals`` are evaluated
    (those finite, when ``done``); (t, i) when none is."""
    n = jnp.sum(done & jnp.isfinite(vals)) - 1
    j = jnp.maximum(n, 0)
    return jnp.where(n >= 0, vals[j], t), jnp.where(n >= 0, idx[j], i)


def _primal(spec: _Spec, arr, ends, spool_pos, include) -> _Reduced:
    """Pairs are evaluated in the order of their (bound, index), box and spool pairs apart, in
    rounds of ``narrow_box`` box and ``narrow_spool`` spool pairs (one ``lax.while_loop``): the
    first round always, every further one while a pair not yet evaluated can still be the
    minimum (over all obstacles for the spool pairs, over all but the spool for the box pairs,
    so that the spool-excluded minimum is certified too)."""
    arr, ends, spool_pos = jax.lax.stop_gradient((arr, ends, spool_pos))
    box, plane, spool = _bounds(spec, arr, ends, spool_pos, include)
    n_box, dtype = box.shape[1], box.dtype
    n_col = n_box + plane.shape[1] + 1
    col_min = jnp.concatenate([jnp.full((n_box,), jnp.inf, dtype), jnp.min(plane, axis=0),
                               jnp.full((1,), jnp.inf, dtype)])
    col_win = jnp.concatenate([jnp.zeros((n_box,), jnp.int32),
                               jnp.argmin(plane, axis=0).astype(jnp.int32),
                               jnp.zeros((1,), jnp.int32)])
    k_box, k_spool = min(spec.narrow_box, box.size), min(spec.narrow_spool, spec.n_cap)
    spool_col = jnp.full((k_spool,), n_col - 1, jnp.int32)

    n_plane = plane.shape[1]

    def left(tb, ib, ts, is_, col_min):
        """The skipped pairs' smallest bound per column and its capsule (the box and spool
        columns; the planes are all evaluated), and whether a box pair and a spool pair not
        yet evaluated can still be the minimum."""
        box_left = jnp.where(_after(box, tb, ib), box, jnp.inf)
        spool_left = jnp.where(_after(spool, ts, is_), spool, jnp.inf)
        bound = jnp.concatenate([jnp.min(box_left, axis=0), jnp.full((n_plane,), jnp.inf, dtype),
                                 jnp.min(spool_left)[None]])
        bound_cap = jnp.concatenate([jnp.argmin(box_left, axis=0).astype(jnp.int32),
                                     jnp.zeros((n_plane,), jnp.int32),
                                     jnp.argmin(spool_left).astype(jnp.int32)[None]])
        others = jnp.min(col_min[:-1])
        more_b = jnp.min(bound[:n_box]) < others
        more_s = (bound[-1] < jnp.minimum(others, col_min[-1])) & (not spec.skip_spool)
        return bound, bound_cap, more_b, more_s

    def cond(s):
        return (s[0] < box.size + spool.size) & (s[-2] | s[-1])

    def body(s):
        n, tb, ib, ts, is_, col_min, col_win, _, _, do_b, do_s = s
        idx, vals = _take(box, tb, ib, k_box)
        cap, col = idx // n_box, idx % n_box
        d = jnp.where(do_b & jnp.isfinite(vals), _box_exact(spec, arr, ends, cap, col), jnp.inf)
        col_min, col_win = _merge(col_min, col_win, d, cap, col)
        tb, ib = _last(tb, ib, vals, idx, do_b)
        if not spec.skip_spool:
            cap, vals = _take(spool, ts, is_, k_spool)
            d = jnp.where(do_s & jnp.isfinite(vals),
                          _spool_exact(spec, arr, ends, cap, spool_pos), jnp.inf)
            col_min, col_win = _merge(col_min, col_win, d, cap, spool_col)
            ts, is_ = _last(ts, is_, vals, cap, do_s)
        marks = (tb, ib, ts, is_, col_min)
        return (n + 1, *marks, col_win, *left(*marks))

    # the first round always runs: the skipped bounds' start values are never read
    start = jnp.asarray(-jnp.inf, dtype), jnp.asarray(-1, jnp.int32)
    state = (jnp.zeros((), jnp.int32), *start, *start, col_min, col_win,
             jnp.full((n_col,), jnp.inf, dtype), jnp.zeros((n_col,), jnp.int32),
             jnp.asarray(True), jnp.asarray(not spec.skip_spool))
    rounds, *_, col_min, col_win, bound, bound_cap, _, _ = jax.lax.while_loop(cond, body, state)
    return _reduce(spec, arr, col_min, col_win, bound, bound_cap, rounds - 1)


def _reduce(spec, arr, col_min, col_win, bound, bound_cap, steps) -> _Reduced:
    """Per-obstacle minima of the exact values (``col_min`` (n_col,), at capsules ``col_win``)
    and the skipped bounds (``bound`` (n_col,), at ``bound_cap``), in obstacle order."""
    n_box, n_plane = arr["box_half"].shape[0], arr["plane_offset"].shape[0]
    column = jnp.zeros((spec.n_obs,), jnp.int32).at[arr["box_obstacle"]].set(
        jnp.arange(n_box)).at[arr["plane_obstacle"]].set(n_box + jnp.arange(n_plane))
    column = column.at[spec.spool_obstacle].set(n_box + n_plane)
    exact = col_min <= bound
    per = jnp.where(exact, col_min, bound)
    winner = jnp.where(exact, col_win, bound_cap)
    return _Reduced(per[column], winner[column], exact[column], jnp.min(bound), steps)


def _winner_values(spec, arr, ends, spool_pos, winner, exact):
    """(n_obs,) the value of each obstacle's winning pair (exact or bound), differentiable."""
    ob, op = arr["box_obstacle"], arr["plane_obstacle"]
    cap, box = winner[ob], jnp.arange(ob.shape[0])
    d = jnp.where(exact[ob], _box_exact(spec._replace(box_inside=ob.shape[0]), arr, ends, cap,
                                        box), _box_bounds(arr, ends, cap, box))
    out = jnp.zeros((spec.n_obs,), ends.dtype).at[ob].set(d).at[op].set(
        _plane_distances(arr, ends, winner[op], jnp.arange(op.shape[0])))
    if not spec.skip_spool:
        cap = winner[spec.spool_obstacle][None]
        d = jnp.where(exact[spec.spool_obstacle], _spool_exact(spec, arr, ends, cap, spool_pos),
                      _spool_bound(arr, ends, cap, spool_pos))
        out = out.at[spec.spool_obstacle].set(d[0])
    return out


@functools.partial(jax.custom_jvp, nondiff_argnums=(0,))
def _reduced(spec, arr, ends, spool_pos, include):
    return _primal(spec, arr, ends, spool_pos, include)


@_reduced.defjvp
def _reduced_jvp(spec, primals, tangents):
    arr, ends, spool_pos, _ = primals
    out = _primal(spec, *primals)
    _, t_per = jax.jvp(lambda a, e, s: _winner_values(spec, a, e, s, out.winner, out.winner_exact),
                       (arr, ends, spool_pos), tuple(tangents[:3]))
    zero = lambda x: np.zeros(np.shape(x), jax.dtypes.float0)  # noqa: E731
    t_out = _Reduced(jnp.where(jnp.isfinite(out.per), t_per, 0.0), zero(out.winner),
                     zero(out.winner_exact), jnp.zeros_like(out.exact_below), zero(out.steps))
    return out, t_out


def _certified(cm, xpos, xmat, spool_pos, include_spool) -> _Reduced:
    """The reduced certified evaluation of one configuration (shapes checked by the caller)."""
    dt, arr, xpos, xmat, spool_pos = _arrays(cm, xpos, xmat, spool_pos)
    ends = _capsule_ends(arr, xpos, xmat)
    return _reduced(_spec(cm, include_spool is False), arr, ends, spool_pos,
                    jnp.asarray(include_spool, bool))


@highest
def clearance_certified(cm: ClearanceModel, xpos, xmat, spool_pos,
                        include_spool=True) -> Clearance:
    """Clearance [m] of one configuration from the broadphase and the certificate (module doc).

    Args: as :func:`textile_mjx.collision.clearance` (jit, vmap and grad all work).

    Returns:
        :class:`Clearance`: ``d_min``, ``capsule``, ``obstacle`` as :func:`.arm.clearance`'s;
        ``per_obstacle`` exact below ``exact_below``, a lower bound above it.
    """
    _check(cm, xpos, xmat, spool_pos)
    r = _certified(cm, xpos, xmat, spool_pos, include_spool)
    obstacle = jnp.argmin(r.per)
    return Clearance(r.per[obstacle], r.per, r.winner[obstacle], obstacle, r.exact_below)


@highest
def fallback_steps(cm: ClearanceModel, xpos, xmat, spool_pos, include_spool=True) -> jax.Array:
    """() int: the rounds after the first that the certificate needed for this configuration
    (0: the first ``narrow_box`` + ``narrow_spool`` exact pairs sufficed; each further round
    evaluates as many again)."""
    _check(cm, xpos, xmat, spool_pos)
    return _certified(cm, xpos, xmat, spool_pos, include_spool).steps
