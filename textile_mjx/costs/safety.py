"""Safety sub-costs C_r, C_v, C_a, C_d (Eqs 17-20) and the path safety cost f3 (Eq 16)."""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
from jax.typing import ArrayLike

from textile_mjx.costs._util import (
    N_JOINTS,
    as_float,
    capped_exp,
    check_last,
    check_ndim,
    check_scalar,
    check_shape,
    per_joint,
    weight_vector,
)


class SafetyParams(NamedTuple):
    """Parameters of the safety cost f3 (Eqs 16-20), a pytree.

    Field names equal the keyword arguments of :func:`safety`, so
    ``safety(theta, dt, d_min, **params._asdict())`` works. The arm-specific limits have no
    default (take them from the scene); the rest are documented, untuned defaults (the paper
    gives no values).

    Example:
        >>> import jax.numpy as jnp
        >>> from textile_mjx import costs
        >>> p = costs.SafetyParams(lower=jnp.full(6, -3.0), upper=jnp.full(6, 3.0),
        ...                        vmax=2.0 * jnp.ones(6), amax=10.0 * jnp.ones(6))
        >>> theta, d_min = jnp.zeros((4, 6)), jnp.full((4,), 1.0)
        >>> round(float(costs.safety(theta, 0.1, d_min, **p._asdict())), 4)
        0.0
    """

    lower: ArrayLike
    """``(6,)`` (or scalar) lower joint limits theta_min [rad]."""
    upper: ArrayLike
    """``(6,)`` (or scalar) upper joint limits theta_max [rad]."""
    vmax: ArrayLike
    """``(6,)`` (or scalar) maximum joint speeds [rad/s]."""
    amax: ArrayLike
    """``(6,)`` (or scalar) maximum joint accelerations [rad/s^2]."""
    sigma: ArrayLike = 0.5
    """Range-cost width sigma [rad]: C_r per joint ~ exp(-margin * range / sigma^2)."""
    d_safe: ArrayLike = 0.05
    """Safe clearance d_safe [m], where C_d = 0.5."""
    delta: ArrayLike = 0.01
    """Clearance-cost width delta [m]: C_d falls from 0.5 to ~0.007 at d_safe + 5 delta."""
    w: ArrayLike = (1.0, 1.0, 1.0, 1.0)
    """``(4,)`` safety weights ``(w1, w2, w3, w4)`` of C_r, C_v, C_a, C_d in Eq 16."""


def range_cost(theta: ArrayLike, lower: ArrayLike, upper: ArrayLike, sigma: ArrayLike):
    """Joint-range cost C_r (Eq. 17), summed over the 6 joints.

    ``C_r = sum_j exp(-(upper_j - theta_j)(theta_j - lower_j) / sigma_j^2)``: near 0 mid-range,
    1 per joint at a limit, growing beyond. Where the exponent exceeds ``EXP_CAP = 30``
    (far outside the limits) the exponential continues linearly (value and slope continuous),
    so the cost and its gradient stay finite in float32.

    Args:
        theta: ``(..., 6)`` joint angles [rad]; leading axes are batch axes.
        lower, upper: ``(6,)`` or scalar joint limits [rad].
        sigma: ``(6,)`` or scalar width [rad], > 0.

    Returns:
        ``(...,)`` cost [-].

    Example:
        >>> import jax.numpy as jnp
        >>> from textile_mjx import costs
        >>> at_limit = jnp.array([1.0, 0.0, 0.0, 0.0, 0.0, 0.0])
        >>> round(float(costs.range_cost(at_limit, -1.0, 1.0, 0.1)), 4)
        1.0
    """
    theta = as_float(theta)
    check_last(theta, N_JOINTS, "theta", f"(..., {N_JOINTS})")
    lower, upper = per_joint(lower, "lower"), per_joint(upper, "upper")
    sigma = per_joint(sigma, "sigma")
    z = -(upper - theta) * (theta - lower) / jnp.square(sigma)
    return jnp.sum(capped_exp(z), axis=-1)


def _normalised_square(q: ArrayLike, qmax: ArrayLike, name: str, max_name: str) -> jax.Array:
    q = as_float(q)
    check_last(q, N_JOINTS, name, f"(..., {N_JOINTS})")
    return jnp.sum(jnp.square(q / per_joint(qmax, max_name)), axis=-1)


def velocity_cost(qvel: ArrayLike, vmax: ArrayLike) -> jax.Array:
    """Joint-velocity cost C_v (Eq. 18): ``sum_j (qvel_j / vmax_j)^2`` over the 6 joints.

    Args:
        qvel: ``(..., 6)`` joint velocities [rad/s].
        vmax: ``(6,)`` or scalar maximum joint speeds [rad/s], > 0.

    Returns:
        ``(...,)`` cost [-]; 1 per joint at its speed limit.

    Example:
        >>> import jax.numpy as jnp
        >>> from textile_mjx import costs
        >>> round(float(costs.velocity_cost(jnp.full((6,), 1.0), 2.0)), 4)
        1.5
    """
    return _normalised_square(qvel, vmax, "qvel", "vmax")


def acceleration_cost(qacc: ArrayLike, amax: ArrayLike) -> jax.Array:
    """Joint-acceleration cost C_a (Eq. 19): ``sum_j (qacc_j / amax_j)^2`` over the 6 joints.

    Args:
        qacc: ``(..., 6)`` joint accelerations [rad/s^2].
        amax: ``(6,)`` or scalar maximum joint accelerations [rad/s^2], > 0.

    Returns:
        ``(...,)`` cost [-]; 1 per joint at its acceleration limit.

    Example:
        >>> import jax.numpy as jnp
        >>> from textile_mjx import costs
        >>> round(float(costs.acceleration_cost(jnp.full((6,), 5.0), 10.0)), 4)
        1.5
    """
    return _normalised_square(qacc, amax, "qacc", "amax")


def distance_cost(d_min: ArrayLike, d_safe: ArrayLike, delta: ArrayLike) -> jax.Array:
    """Clearance cost C_d (Eq. 20): ``1 / (1 + exp((d_min - d_safe) / delta))``, summed.

    Computed as ``sigmoid((d_safe - d_min) / delta)``, stable for any distance.

    Args:
        d_min: ``(..., k)`` minimum distances to the nearest obstacle [m], summed over the last
            axis (e.g. the ``n`` configurations of a path), or a scalar (one distance).
        d_safe: scalar safe distance [m]. delta: scalar width [m], > 0.

    Returns:
        ``(...,)`` cost [-] (scalar for ``(k,)`` or scalar input); 0.5 per distance at d_safe.

    Example:
        >>> import jax.numpy as jnp
        >>> from textile_mjx import costs
        >>> round(float(costs.distance_cost(jnp.array([0.05, 1.0]), 0.05, 0.01)), 4)
        0.5
    """
    d_min, d_safe, delta = as_float(d_min), as_float(d_safe), as_float(delta)
    check_scalar(d_safe, "d_safe")
    check_scalar(delta, "delta")
    c = jax.nn.sigmoid((d_safe - d_min) / delta)
    return c if c.ndim == 0 else jnp.sum(c, axis=-1)


def safety(theta, dt, d_min, lower, upper, sigma, vmax, amax, d_safe, delta, w) -> jax.Array:
    """Safety cost f3 (Eq. 16) of a path.

    ``f3 = w1 sum_i C_r(theta_i) + w2 sum_i C_v(qvel_i) + w3 sum_i C_a(qacc_i)
    + w4 sum_i C_d(d_min_i)`` with forward differences ``qvel_i = (theta_{i+1} - theta_i) / dt``
    (``n - 1`` of them) and ``qacc_i = (qvel_{i+1} - qvel_i) / dt`` (``n - 2``).

    Args:
        theta: ``(n, 6)`` joint angles [rad]. dt: scalar time step [s], > 0.
        d_min: ``(n,)`` minimum obstacle distance of each configuration [m].
        lower, upper, sigma, vmax, amax: as in :func:`range_cost`, :func:`velocity_cost`,
            :func:`acceleration_cost`. d_safe, delta: as in :func:`distance_cost`.
        w: ``(4,)`` weights of C_r, C_v, C_a, C_d.

    Returns:
        Scalar cost [-]; empty velocity/acceleration sums (``n < 2``/``n < 3``) give 0.

    Example:
        >>> import jax.numpy as jnp
        >>> from textile_mjx import costs
        >>> theta = jnp.zeros((2, 6)).at[1, 0].set(0.1)
        >>> c = costs.safety(theta, 0.1, jnp.array([1.0, 1.0]), lower=-3.0, upper=3.0,
        ...                  sigma=0.5, vmax=2.0, amax=10.0, d_safe=0.05, delta=0.01,
        ...                  w=jnp.array([0.0, 1.0, 0.0, 0.0]))
        >>> round(float(c), 4)
        0.25
    """
    theta, dt, d_min = as_float(theta), as_float(dt), as_float(d_min)
    check_ndim(theta, 2, "theta", f"(n, {N_JOINTS})")
    check_last(theta, N_JOINTS, "theta", f"(n, {N_JOINTS})")
    check_scalar(dt, "dt")
    check_shape(d_min, ((theta.shape[0],),), "d_min")
    w = weight_vector(w, 4, "w")
    qvel = (theta[1:] - theta[:-1]) / dt
    qacc = (qvel[1:] - qvel[:-1]) / dt
    terms = jnp.stack([
        jnp.sum(range_cost(theta, lower, upper, sigma)),
        jnp.sum(velocity_cost(qvel, vmax)),
        jnp.sum(acceleration_cost(qacc, amax)),
        distance_cost(d_min, d_safe, delta),
    ])
    return jnp.sum(w * terms)
