"""Closed-form inverse kinematics of the spherical-wrist 6R arm, and a global solve built on it.

The paper's "multiple-solution conflict" (Section 4, Fig. 3): one TCP pose has up to eight
joint solutions -- shoulder front/back (J1, J1 + pi), elbow up/down, wrist flip (sign of J5) --
and further 2 pi copies where a range exceeds one turn (J6: +-720 deg). :func:`ik_branches`
returns all eight; :func:`textile_mjx.ik.global_solve.solve_global` refines them (and the
start) with the differential IK and keeps the reached one closest to the start.

:func:`build_analytic_ik` reads the geometry from a :class:`~textile_mjx.ik.chain.Chain` at the
zero pose, checks the structure (raising :class:`ArmGeometryError`) and checks numerically that
the solutions of a few FK targets reproduce them (float64). Position: the wrist centre
``c = p + R w`` fixes J1 by its azimuth and J2, J3 by the planar two-link triangle (beyond reach
the branch is flagged, not NaN). Orientation: ``M = R3^T R F^T`` is an X-Y-X Euler product in
the wrist-axes frame; at a wrist singularity (J5 = 0) J4 is taken from ``q_ref``. What is read
and checked, in full: ``docs/notes/ik.md``.

Example:
    >>> import jax.numpy as jnp
    >>> from textile_mjx import scene
    >>> from textile_mjx.ik import analytic, chain
    >>> cell = scene.load_scene()
    >>> aik = analytic.cell_analytic_ik(cell)
    >>> ch = chain.build_chain(cell.model, cell.ids.tcp_site)
    >>> home = jnp.asarray(cell.task.home_qpos, jnp.float32)
    >>> br = analytic.ik_branches(aik, chain.chain_kinematics(ch, home)[0])
    >>> br.q.shape, bool(jnp.abs(br.q - home).max(axis=1).min() < 1e-4)  # home is one branch
    ((8, 6), True)
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from textile_mjx.ik.chain import Chain, ChainError, build_chain, link_frames
from textile_mjx.ik.lie import Pose, mat_to_quat, quat_to_mat
from textile_mjx.ik.solve import pose_errors

__all__ = [
    "BRANCH_LABELS",
    "AnalyticIK",
    "ArmGeometryError",
    "IKBranches",
    "build_analytic_ik",
    "cell_analytic_ik",
    "ik_branches",
]

_STRUCT_TOL = 1e-9  # [m] / [-]: geometric checks of the model (float64)
_FK_TOL = 1e-9  # [m] / [rad]: numerical check of the solutions at build time (float64)
#: Branch ``b = 4 * back + 2 * elbow_down + wrist_flip``: (shoulder, elbow, wrist) labels.
BRANCH_LABELS = tuple(
    (s, e, w) for s in ("front", "back") for e in ("up", "down") for w in ("J5+", "J5-")
)


class ArmGeometryError(ChainError):
    """The chain is not a 6R arm with parallel J2/J3 and a spherical wrist (or fails the check)."""


class AnalyticIK(NamedTuple):
    """Geometry of the closed-form IK (numpy float64, from the model; close over it under jit).

    Attributes:
        chain: the serial chain it was derived from (FK and the link-3 frame).
        lower, upper: (6,) joint range [rad].
        base_origin: (3,) [m] a point of the J1 axis; ``base_axes`` (3, 3) rows ``x, y, z``:
            ``z`` the J1 axis, ``x`` towards the wrist centre at the zero pose, ``y = z x x``.
        shoulder: (2,) [m] J2 axis in the arm plane ``(x, z)`` at J1 = 0; ``upper_arm`` (2,) J2 to
            J3 axis, ``forearm`` (2,) J3 axis to the wrist centre, both at the zero pose [m].
        signs: (3,) ``+-1``: J2 and J3 axes along ``y``, J6 axis along J4's (zero pose).
        elbow_up: ``+-1``, the sign of the elbow angle of the elbow-up branches.
        wrist_in_tcp: (3,) [m] the wrist centre in the TCP frame.
        wrist_axes: (3, 3) columns J4, J5, J4 x J5 axes in the link-3 frame (zero wrist).
        wrist_fixed: (3, 3) product of the fixed wrist/tool rotations (link 3 to TCP at zero wrist).
        reach_tol: [m] slack on the arm's reach before a branch is flagged unreachable.
    """

    chain: Chain
    lower: np.ndarray
    upper: np.ndarray
    base_origin: np.ndarray
    base_axes: np.ndarray
    shoulder: np.ndarray
    upper_arm: np.ndarray
    forearm: np.ndarray
    signs: np.ndarray
    elbow_up: float
    wrist_in_tcp: np.ndarray
    wrist_axes: np.ndarray
    wrist_fixed: np.ndarray
    reach_tol: float


class IKBranches(NamedTuple):
    """The eight closed-form solutions of one TCP pose (order of :data:`BRANCH_LABELS`).

    ``q`` (8, 6) [rad], wrapped into the joint range by multiples of 2 pi where possible (the copy
    nearest ``q_ref``); ``reachable`` (8,): the wrist centre is within the arm's reach;
    ``within_limits`` (8,): every angle in range; ``valid = reachable & within_limits``.
    """

    q: jax.Array
    reachable: jax.Array
    within_limits: jax.Array
    valid: jax.Array


# ---------------------------------------------------------------------------------------------
# Build time (numpy float64)


def _zero_pose(chain: Chain):
    """World hinge axes (6, 3), anchors (6, 3), body rotations (6, 3, 3), TCP rot/pos at qpos0."""
    rot, pos = np.eye(3), np.zeros(3)
    axes, anchors, rots = [], [], []
    for i in range(chain.n):
        pos = pos + rot @ chain.offset_pos[i]
        rot = rot @ chain.offset_rot[i]
        axes.append(rot @ chain.axis[i])
        anchors.append(pos + rot @ chain.anchor[i])
        rots.append(rot)
    tcp = (rot @ chain.tip_rot, pos + rot @ chain.tip_pos)
    return np.stack(axes), np.stack(anchors), np.stack(rots), *tcp


def _require(ok, what: str) -> None:
    if not bool(ok):
        raise ArmGeometryError(f"not a spherical-wrist 6R arm of the supported kind: {what}")


def _line_point(p, a, x) -> float:
    """Distance of point ``x`` from the line through ``p`` along unit ``a``."""
    d = x - p
    return float(np.linalg.norm(d - (d @ a) * a))


def _wrist_centre(axes, anchors) -> np.ndarray:
    """Closest point of the J4 axis to the J5 axis; checks that J4, J5, J6 meet there."""
    p4, a4, p5, a5 = anchors[3], axes[3], anchors[4], axes[4]
    _require(abs(a4 @ a5) < _STRUCT_TOL, "J4 and J5 axes are not perpendicular")
    _require(abs(a5 @ axes[5]) < _STRUCT_TOL, "J5 and J6 axes are not perpendicular")
    n = np.cross(a4, a5)
    t = np.linalg.solve(np.stack([a4, -a5, n], axis=1), p5 - p4)
    c = p4 + t[0] * a4
    for i in (3, 4, 5):
        _require(_line_point(anchors[i], axes[i], c) < _STRUCT_TOL,
                 f"the J4/J5/J6 axes do not meet at one point (J{i + 1} off by "
                 f"{_line_point(anchors[i], axes[i], c):.3g} m)")
    return c


def _geometry(chain: Chain, lower, upper, reach_tol: float) -> AnalyticIK:
    _require(chain.n == 6, f"{chain.n} joints instead of 6")
    axes, anchors, rots, tcp_rot, tcp_pos = _zero_pose(chain)
    c = _wrist_centre(axes, anchors)
    z = axes[0]
    radial = (c - anchors[0]) - ((c - anchors[0]) @ z) * z
    _require(np.linalg.norm(radial) > 1e-3, "the wrist centre is on the J1 axis at the zero pose")
    x = radial / np.linalg.norm(radial)
    y = np.cross(z, x)
    s2, s3 = float(axes[1] @ y), float(axes[2] @ y)
    _require(abs(abs(s2) - 1) < _STRUCT_TOL and abs(abs(s3) - 1) < _STRUCT_TOL,
             "J2 and J3 axes are not both perpendicular to the plane of J1 and the wrist centre")
    plane = lambda p: np.array([(p - anchors[0]) @ x, (p - anchors[0]) @ z])  # noqa: E731
    s, e, w = plane(anchors[1]), plane(anchors[2]), plane(c)
    r3 = rots[2]
    b = [r3.T @ axes[i] for i in (3, 4, 5)]
    s6 = float(b[2] @ b[0])
    _require(abs(abs(s6) - 1) < _STRUCT_TOL, "J4 and J6 axes are not parallel at the zero pose")
    upper_arm, forearm = e - s, w - e
    _require(min(np.linalg.norm(upper_arm), np.linalg.norm(forearm)) > 1e-3, "zero link length")
    bend = np.arctan2(-forearm[1], forearm[0]) - np.arctan2(-upper_arm[1], upper_arm[0])
    return AnalyticIK(
        chain=chain, lower=np.asarray(lower, np.float64), upper=np.asarray(upper, np.float64),
        base_origin=anchors[0], base_axes=np.stack([x, y, z]), shoulder=s, upper_arm=upper_arm,
        forearm=forearm, signs=np.array([s2, s3, s6]),
        elbow_up=float(np.sign(np.sin(bend)) or 1.0),
        wrist_in_tcp=tcp_rot.T @ (c - tcp_pos),
        wrist_axes=np.stack([b[0], b[1], np.cross(b[0], b[1])], axis=1),
        wrist_fixed=r3.T @ tcp_rot, reach_tol=float(reach_tol),
    )


def _verify(aik: AnalyticIK, n_cases: int = 16) -> None:
    """FK of the valid solutions of a few FK targets reproduces them (float64) and contains q."""
    rng = np.random.default_rng(0)
    lo, hi = np.maximum(aik.lower, -np.pi), np.minimum(aik.upper, np.pi)
    qs = np.concatenate([aik.chain.qpos0[None], rng.uniform(lo, hi, (n_cases, 6))])

    def fk(q):
        f = link_frames(aik.chain, q)
        return Pose(mat_to_quat(f.site_rot), f.site_pos)

    def case(q):
        target = fk(q)
        br = ik_branches(aik, target, q)
        pe, oe = jax.vmap(lambda qb: pose_errors(fk(qb), target))(br.q)
        err = jnp.where(br.valid, jnp.maximum(pe, oe), 0.0)
        return err.max(), jnp.abs(br.q - q).max(axis=1).min()

    with jax.enable_x64(True):
        err, hit = (np.asarray(x) for x in jax.jit(jax.vmap(case))(jnp.asarray(qs)))
    _require(err.max() < _FK_TOL, f"FK check failed (error {err.max():.3g} m or rad): joint "
             "signs or zero pose not as assumed")
    _require(hit.max() < 1e-7, f"the solutions of FK(q) miss q by {hit.max():.3g} rad")


def build_analytic_ik(chain: Chain, lower, upper, reach_tol: float = 1e-6) -> AnalyticIK:
    """Derive and check the closed-form IK geometry of ``chain`` (once, at load time).

    Args:
        chain: from :func:`~textile_mjx.ik.chain.build_chain` (6 hinges to the TCP site).
        lower, upper: (6,) joint range [rad] (e.g. ``cell.task.joint_lower/upper``).
        reach_tol: [m] slack on the reach before a branch counts as unreachable.

    Raises:
        ArmGeometryError: the chain is not of the supported kind, or the solutions of FK targets
            fail to reproduce them to 1e-9 (float64).

    Example:
        >>> from textile_mjx import scene
        >>> from textile_mjx.ik import analytic, chain
        >>> cell = scene.load_scene()
        >>> ch = chain.build_chain(cell.model, cell.ids.tcp_site)
        >>> aik = analytic.build_analytic_ik(ch, cell.task.joint_lower, cell.task.joint_upper)
        >>> round(float(abs(aik.upper_arm[1])), 4)  # the upper arm, vertical at the zero pose
        0.9311
    """
    aik = _geometry(chain, lower, upper, reach_tol)
    _verify(aik)
    return aik


def cell_analytic_ik(cell) -> AnalyticIK:
    """:func:`build_analytic_ik` for the cell's TCP site and joint range (a ``scene.Scene``)."""
    ch = build_chain(cell.model, cell.ids.tcp_site)
    return build_analytic_ik(ch, cell.task.joint_lower, cell.task.joint_upper)


# ---------------------------------------------------------------------------------------------
# Traced code (pure JAX, float32 or float64 after the inputs)


def _ang(v):
    """Angle of planar vectors ``(x, z)`` (..., 2) in the sense of a rotation about +y."""
    return jnp.arctan2(-v[..., 1], v[..., 0])


def _rot(a, v):
    """Rotate planar ``(x, z)`` vectors (..., 2) by ``a`` (...) [rad] about +y."""
    c, s = jnp.cos(a), jnp.sin(a)
    return jnp.stack([c * v[..., 0] + s * v[..., 1], -s * v[..., 0] + c * v[..., 1]], -1)


def _arm(aik: AnalyticIK, centre, dt):
    """(theta1, theta2, theta3) (4,) each [rad] and reachable (4,) for shoulder x elbow."""
    cast = lambda x: jnp.asarray(x, dt)  # noqa: E731
    v = cast(aik.base_axes) @ (centre - cast(aik.base_origin))
    phi = jnp.arctan2(v[1], v[0])
    t1 = jnp.stack([phi, phi + jnp.pi])[:, None] * jnp.ones(2, dt)  # (shoulder, elbow)
    r = jnp.cos(t1) * v[0] + jnp.sin(t1) * v[1]
    d = jnp.stack([r, jnp.broadcast_to(v[2], r.shape)], -1) - cast(aik.shoulder)
    l2, l3 = np.linalg.norm(aik.upper_arm), np.linalg.norm(aik.forearm)
    dist = jnp.sqrt(jnp.sum(d * d, -1))
    reach = (dist <= l2 + l3 + aik.reach_tol) & (dist >= abs(l2 - l3) - aik.reach_tol)
    cos_g = (dist * dist - l2 * l2 - l3 * l3) / (2.0 * l2 * l3)
    elbow = cast([aik.elbow_up, -aik.elbow_up])
    gamma = elbow * jnp.arccos(jnp.clip(cos_g, -1.0, 1.0))
    a3 = gamma - (_ang(aik.forearm) - _ang(aik.upper_arm))
    w = cast(aik.upper_arm) + _rot(a3, cast(aik.forearm))
    a2 = _ang(d) - _ang(w)
    s2, s3 = aik.signs[0], aik.signs[1]
    return (t1.reshape(4), (s2 * a2).reshape(4), (s3 * a3).reshape(4)), reach.reshape(4)


def _wrist(aik: AnalyticIK, m, t4_ref):
    """X-Y-X Euler angles (theta4, theta5, theta6) (2,) each of ``m`` (3, 3) for J5 >= 0 / <= 0."""
    dt = m.dtype
    e = jnp.asarray(aik.wrist_axes, dt)
    mm = e.T @ m @ e
    sigma = jnp.array([1.0, -1.0], dt)
    sb = jnp.sqrt(mm[0, 1] ** 2 + mm[0, 2] ** 2)
    t5 = sigma * jnp.arctan2(sb, mm[0, 0])
    t4 = jnp.arctan2(sigma * mm[1, 0], -sigma * mm[2, 0])
    t4 = jnp.where(sb < 100 * jnp.finfo(dt).eps, t4_ref, t4)  # singular wrist: keep J4

    def rest(a, b):  # Rx(c) = Ry(b)^T Rx(a)^T M'
        ca, sa, cb, sb_ = jnp.cos(a), jnp.sin(a), jnp.cos(b), jnp.sin(b)
        rx = jnp.array([[1, 0, 0], [0, ca, -sa], [0, sa, ca]], dt)
        ry = jnp.array([[cb, 0, sb_], [0, 1, 0], [-sb_, 0, cb]], dt)
        n = ry.T @ rx.T @ mm
        return jnp.arctan2(n[2, 1] - n[1, 2], n[1, 1] + n[2, 2])

    t6 = jax.vmap(rest)(t4, t5) * aik.signs[2]
    return t4, t5, t6


def _wrap(aik: AnalyticIK, q, ref):
    """Add multiples of 2 pi to ``q`` (..., 6): in range if possible, then nearest ``ref``."""
    dt = q.dtype
    span = float(np.max(np.abs(np.concatenate([aik.lower, aik.upper]))))
    k = np.arange(-int(np.ceil(span / (2 * np.pi))) - 2, int(np.ceil(span / (2 * np.pi))) + 3)
    cand = q[..., None] + jnp.asarray(2 * np.pi * k, dt)
    lo, hi = jnp.asarray(aik.lower, dt)[:, None], jnp.asarray(aik.upper, dt)[:, None]
    outside = jnp.maximum(lo - cand, 0) + jnp.maximum(cand - hi, 0)
    cost = 1e3 * outside + jnp.abs(cand - ref[..., None])
    best = jnp.argmin(cost, axis=-1)
    return jnp.take_along_axis(cand, best[..., None], axis=-1)[..., 0]


def ik_branches(aik: AnalyticIK, target: Pose, q_ref=None) -> IKBranches:
    """All eight closed-form solutions of the TCP ``target`` (the paper's Fig. 3 conflict).

    Args:
        aik: from :func:`build_analytic_ik` (closed over).
        target: TCP :class:`Pose` in the world (quat (4,) wxyz, pos (3,) [m]); its dtype is used.
        q_ref: (6,) [rad] picks the 2 pi copy of each angle (nearest in range) and J4 at a wrist
            singularity; default ``chain.qpos0``.

    Returns:
        :class:`IKBranches` (q (8, 6) [rad] and flags (8,)), never NaN.

    Example:
        >>> import jax, jax.numpy as jnp
        >>> from textile_mjx import scene
        >>> from textile_mjx.ik import analytic, solve
        >>> cell = scene.load_scene()
        >>> aik = analytic.cell_analytic_ik(cell)
        >>> target = solve.tool_down_pose(jnp.asarray(cell.task.B, jnp.float32), cell)
        >>> br = jax.jit(lambda t: analytic.ik_branches(aik, t))(target)
        >>> [analytic.BRANCH_LABELS[i] for i in jnp.flatnonzero(br.valid).tolist()]
        [('front', 'up', 'J5-'), ('back', 'down', 'J5+')]
    """
    pos, rot = jnp.asarray(target.pos), quat_to_mat(jnp.asarray(target.quat))
    dt = pos.dtype
    q0 = jnp.asarray(aik.chain.qpos0, dt)
    ref = q0 if q_ref is None else jnp.asarray(q_ref, dt)
    centre = pos + rot @ jnp.asarray(aik.wrist_in_tcp, dt)
    (t1, t2, t3), reach = _arm(aik, centre, dt)

    def per_arm(a, b, c):
        z = jnp.zeros_like(a)
        f = link_frames(aik.chain, q0 + jnp.stack([a, b, c, z, z, z]))
        m = f.rot[2].T @ rot @ jnp.asarray(aik.wrist_fixed, dt).T
        return _wrist(aik, m, ref[3] - q0[3])

    t4, t5, t6 = jax.vmap(per_arm)(t1, t2, t3)  # (4, 2) each
    rep = lambda t: jnp.repeat(t, 2)  # noqa: E731
    theta = jnp.stack([rep(t1), rep(t2), rep(t3), t4.reshape(8), t5.reshape(8), t6.reshape(8)], 1)
    q = _wrap(aik, theta + q0, ref)
    lo, hi = jnp.asarray(aik.lower, dt), jnp.asarray(aik.upper, dt)
    tol = 8 * jnp.finfo(dt).eps * (1 + jnp.maximum(jnp.abs(lo), jnp.abs(hi)))
    inside = jnp.all((q >= lo - tol) & (q <= hi + tol), axis=1)
    reachable = jnp.repeat(reach, 2)
    return IKBranches(q, reachable, inside, reachable & inside)

