"""EA stability measure S (Eq 12) and the EA reward (Eq 13)."""

from __future__ import annotations

import jax
from jax.typing import ArrayLike

from textile_mjx.costs._util import (
    N_JOINTS,
    as_float,
    check_last,
    check_same,
    check_shape,
    safe_norm,
)


def stability(theta_prev: ArrayLike, theta: ArrayLike, k: ArrayLike, d: ArrayLike) -> jax.Array:
    """Solution stability S (Eq. 12): ``sigmoid(k (J - d))``, ``J = ||theta - theta_prev||_2``.

    ``J`` is the Euclidean norm of the change of the IK solution over one step; S is near 0 for
    small changes and near 1 for jumps (e.g. an IK branch flip). Batched over leading axes.

    Args:
        theta_prev, theta: ``(..., 6)`` joint angles at steps t-1 and t [rad], same shape.
        k: slope [1/rad], > 0. d: centre [rad]. Scalars, or arrays of shape ``(...,)``.

    Returns:
        ``(...,)`` S in ``(0, 1)``; its gradient is finite (0) when ``theta == theta_prev``.

    Example:
        >>> import jax.numpy as jnp
        >>> from textile_mjx import costs
        >>> t0 = jnp.zeros(6)
        >>> round(float(costs.stability(t0, t0.at[0].set(0.1), k=50.0, d=0.1)), 4)
        0.5
    """
    theta_prev, theta = as_float(theta_prev), as_float(theta)
    check_last(theta_prev, N_JOINTS, "theta_prev", f"(..., {N_JOINTS})")
    check_last(theta, N_JOINTS, "theta", f"(..., {N_JOINTS})")
    if theta_prev.shape != theta.shape:
        raise ValueError(
            f"theta_prev and theta must have the same shape, got {theta_prev.shape} and "
            f"{theta.shape}"
        )
    j, k, d = safe_norm(theta - theta_prev), as_float(k), as_float(d)
    check_shape(k, ((), j.shape), "k")
    check_shape(d, ((), j.shape), "d")
    return jax.nn.sigmoid(k * (j - d))


def ea_reward(r_base: ArrayLike, s: ArrayLike, alpha: ArrayLike) -> jax.Array:
    """EA reward (Eq. 13): ``R = r_base - alpha * S``.

    Args:
        r_base: base task reward [-], any shape. s: stability measure S from
            :func:`stability`, the same shape as ``r_base`` (or either one a scalar).
        alpha: scalar weight (or an array of the reward's shape), >= 0.

    Returns:
        The EA reward, with the common shape of ``r_base`` and ``s``.

    Example:
        >>> from textile_mjx import costs
        >>> round(float(costs.ea_reward(1.0, 0.5, alpha=0.2)), 4)
        0.9
    """
    r_base, s, alpha = as_float(r_base), as_float(s), as_float(alpha)
    check_same(r_base, s, "r_base", "s")
    check_shape(alpha, ((), max(r_base.shape, s.shape, key=len)), "alpha")
    return r_base - alpha * s
