"""Rotations and rigid transforms in JAX: unit quaternions and SE(3), in mink's conventions.

A pose is ``Pose(quat, pos)``: the frame's orientation as a unit quaternion ``(4,)`` [w, x, y, z]
and its origin ``(3,)`` [m], both in the world (parent) frame. Tangent vectors of SE(3) are ordered
``(v, omega)`` -- translation part first, rotation part second -- as in mink's ``SE3``.

The small-angle branches use Taylor series selected with ``jnp.where`` on a safe argument, so
values and gradients are finite everywhere, including at the identity.

Example:
    >>> import jax.numpy as jnp
    >>> from textile_mjx.ik import lie
    >>> q = lie.axis_angle_quat(jnp.array([0.0, 0.0, 1.0]), jnp.pi / 2)
    >>> lie.quat_rotate(q, jnp.array([1.0, 0.0, 0.0])).round(6).tolist()
    [0.0, 1.0, 0.0]
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp

__all__ = [
    "Pose",
    "axis_angle_quat",
    "mat_to_quat",
    "pose_inverse",
    "pose_mul",
    "quat_conj",
    "quat_mul",
    "quat_rotate",
    "quat_to_mat",
    "se3_ljacinv",
    "se3_log",
    "skew",
    "so3_log",
]


class Pose(NamedTuple):
    """Rigid transform: unit quaternion ``quat`` (..., 4) [w, x, y, z], origin ``pos`` (..., 3)."""

    quat: jax.Array
    pos: jax.Array


def quat_mul(a: jax.Array, b: jax.Array) -> jax.Array:
    """Hamilton product ``a * b`` of quaternions (..., 4) [w, x, y, z]."""
    aw, ax, ay, az = a[..., 0], a[..., 1], a[..., 2], a[..., 3]
    bw, bx, by, bz = b[..., 0], b[..., 1], b[..., 2], b[..., 3]
    return jnp.stack(
        [
            aw * bw - ax * bx - ay * by - az * bz,
            aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx,
            aw * bz + ax * by - ay * bx + az * bw,
        ],
        axis=-1,
    )


def quat_conj(q: jax.Array) -> jax.Array:
    """Conjugate (the inverse of a unit quaternion) (..., 4)."""
    return q * jnp.array([1.0, -1.0, -1.0, -1.0], dtype=q.dtype)


def quat_rotate(q: jax.Array, v: jax.Array) -> jax.Array:
    """Rotate vectors ``v`` (..., 3) by unit quaternions ``q`` (..., 4)."""
    w, u = q[..., :1], q[..., 1:]
    t = 2.0 * jnp.cross(u, v)
    return v + w * t + jnp.cross(u, t)


def quat_to_mat(q: jax.Array) -> jax.Array:
    """Rotation matrix (..., 3, 3) of unit quaternions (..., 4)."""
    eye = jnp.eye(3, dtype=q.dtype)
    cols = [quat_rotate(q, eye[i]) for i in range(3)]
    return jnp.stack(cols, axis=-1)


def mat_to_quat(r: jax.Array) -> jax.Array:
    """Unit quaternion (..., 4), ``w >= 0``, of rotation matrices (..., 3, 3) (Shepperd)."""
    r00, r11, r22 = r[..., 0, 0], r[..., 1, 1], r[..., 2, 2]
    cands = jnp.stack(
        [
            jnp.stack(
                [
                    1 + r00 + r11 + r22,
                    r[..., 2, 1] - r[..., 1, 2],
                    r[..., 0, 2] - r[..., 2, 0],
                    r[..., 1, 0] - r[..., 0, 1],
                ],
                -1,
            ),
            jnp.stack(
                [
                    r[..., 2, 1] - r[..., 1, 2],
                    1 + r00 - r11 - r22,
                    r[..., 0, 1] + r[..., 1, 0],
                    r[..., 0, 2] + r[..., 2, 0],
                ],
                -1,
            ),
            jnp.stack(
                [
                    r[..., 0, 2] - r[..., 2, 0],
                    r[..., 0, 1] + r[..., 1, 0],
                    1 - r00 + r11 - r22,
                    r[..., 1, 2] + r[..., 2, 1],
                ],
                -1,
            ),
            jnp.stack(
                [
                    r[..., 1, 0] - r[..., 0, 1],
                    r[..., 0, 2] + r[..., 2, 0],
                    r[..., 1, 2] + r[..., 2, 1],
                    1 - r00 - r11 + r22,
                ],
                -1,
            ),
        ],
        axis=-2,
    )  # (..., 4 candidates, 4); candidate k has component k equal to 4 q_k^2
    k = jnp.argmax(
        jnp.stack(
            [1 + r00 + r11 + r22, 1 + r00 - r11 - r22, 1 - r00 + r11 - r22, 1 - r00 - r11 + r22], -1
        ),
        axis=-1,
    )
    best = jnp.take_along_axis(cands, k[..., None, None], axis=-2)[..., 0, :]
    q = best / jnp.linalg.norm(best, axis=-1, keepdims=True)
    return jnp.where(q[..., :1] < 0, -q, q)


def axis_angle_quat(axis: jax.Array, angle: jax.Array) -> jax.Array:
    """Quaternion (..., 4) of a rotation by ``angle`` (...) [rad] about unit ``axis`` (..., 3)."""
    half = 0.5 * jnp.asarray(angle)[..., None]
    return jnp.concatenate([jnp.cos(half), jnp.sin(half) * axis], axis=-1)


def pose_mul(a: Pose, b: Pose) -> Pose:
    """Composition ``a @ b`` (b expressed in a's frame)."""
    return Pose(quat_mul(a.quat, b.quat), a.pos + quat_rotate(a.quat, b.pos))


def pose_inverse(a: Pose) -> Pose:
    """Inverse transform ``a^-1``."""
    qi = quat_conj(a.quat)
    return Pose(qi, -quat_rotate(qi, a.pos))


def skew(w: jax.Array) -> jax.Array:
    """Cross-product matrix (3, 3) of ``w`` (3,): ``skew(w) @ v == w x v``."""
    z = jnp.zeros_like(w[0])
    return jnp.array([[z, -w[2], w[1]], [w[2], z, -w[0]], [-w[1], w[0], z]])


def _horner(coeffs: tuple[float, ...], x: jax.Array) -> jax.Array:
    out = jnp.full_like(x, coeffs[-1])
    for a in coeffs[-2::-1]:
        out = out * x + a
    return out


def so3_log(q: jax.Array) -> jax.Array:
    """Rotation vector (3,) [rad] of a unit quaternion (4,), angle in [0, pi] (``SO3.log``)."""
    q = jnp.where(q[0] < 0, -q, q)
    w, u = q[0], q[1:]
    n2 = u @ u
    small = n2 < 1e-12
    n = jnp.sqrt(jnp.where(small, 1.0, n2))
    scale = jnp.where(small, 2.0 / w * (1.0 - n2 / (3.0 * w * w)), 2.0 * jnp.arctan2(n, w) / n)
    return scale * u


# Series of (1 - (t/2) cot(t/2)) / t^2 in t^2: |B_{2k+2}| / (2k+2)!  (Bernoulli numbers).
_BETA = (1 / 12, 1 / 720, 1 / 30240, 1 / 1209600, 1 / 47900160)


def _beta(t2: jax.Array) -> jax.Array:
    """(1 - (t/2) cot(t/2)) / t^2, the coefficient of skew(w)^2 in SO(3)'s inverse left Jacobian."""
    small = t2 < 0.25
    t2s = jnp.where(small, 1.0, t2)
    t = jnp.sqrt(t2s)
    direct = (1.0 - 0.5 * t * jnp.cos(0.5 * t) / jnp.sin(0.5 * t)) / t2s
    return jnp.where(small, _horner(_BETA, t2), direct)


def _so3_ljacinv(w: jax.Array) -> jax.Array:
    sw = skew(w)
    return jnp.eye(3, dtype=w.dtype) - 0.5 * sw + _beta(w @ w) * (sw @ sw)


def se3_log(pose: Pose) -> jax.Array:
    """Tangent vector (6,) ``(v, omega)`` of a pose (mink's ``SE3.log``)."""
    omega = so3_log(pose.quat)
    return jnp.concatenate([_so3_ljacinv(omega) @ pose.pos, omega])


def _factorial(k: int) -> float:
    out = 1.0
    for i in range(2, k + 1):
        out *= i
    return out


_NTERMS = 9
_B = tuple((-1) ** k / _factorial(2 * k + 3) for k in range(_NTERMS))  # (t - sin t) / t^3
_C = tuple((-1) ** (k + 1) / _factorial(2 * k + 4) for k in range(_NTERMS))  # (1-t²/2-cos t)/t⁴
_D = tuple((-1) ** k * (k + 1) / _factorial(2 * k + 5) for k in range(_NTERMS))  # see _q_coeffs


def _q_coeffs(t2: jax.Array) -> tuple[jax.Array, jax.Array, jax.Array]:
    """The coefficients B, C, D of mink's ``_getQ`` (Sola et al., Eq. 180), series below t = 1."""
    small = t2 < 1.0
    t2s = jnp.where(small, 1.0, t2)
    t = jnp.sqrt(t2s)
    s, co = jnp.sin(t), jnp.cos(t)
    t4 = t2s * t2s
    b = (t - s) / (t2s * t)
    c = (1.0 - 0.5 * t2s - co) / t4
    d = (2.0 * t - 3.0 * s + t * co) / (2.0 * t4 * t)
    pick = lambda series, direct: jnp.where(small, _horner(series, t2), direct)  # noqa: E731
    return pick(_B, b), pick(_C, c), pick(_D, d)


def se3_ljacinv(xi: jax.Array) -> jax.Array:
    """Inverse left Jacobian (6, 6) of SE(3) at ``xi`` (6,) ``(v, omega)`` (mink's ``ljacinv``).

    ``SE3.jlog(T) == se3_ljacinv(-log(T))`` (mink's right Jacobian of the log).
    """
    v, w = xi[:3], xi[3:]
    big_v, big_w = skew(v), skew(w)
    b, c, d = _q_coeffs(w @ w)
    vw = big_v @ big_w
    wv = vw.T
    wvw = wv @ big_w
    vww = vw @ big_w
    q = (
        0.5 * big_v
        + b * (wv + vw + wvw)
        - c * (vww - vww.T - 3.0 * wvw)
        + d * (wvw @ big_w + big_w @ wvw)
    )
    jinv = _so3_ljacinv(w)
    top = jnp.concatenate([jinv, -jinv @ q @ jinv], axis=1)
    bottom = jnp.concatenate([jnp.zeros_like(jinv), jinv], axis=1)
    return jnp.concatenate([top, bottom], axis=0)
