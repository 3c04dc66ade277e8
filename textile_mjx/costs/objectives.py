"""Path objectives f1, f2, f4 (Eqs 14, 15, 21), solution entropy f5 (Eqs 23-24), Eq 25."""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
from jax.typing import ArrayLike

from textile_mjx.costs._util import (
    N_JOINTS,
    abs0,
    as_float,
    check_last,
    check_ndim,
    check_scalar,
    check_shape,
    safe_norm,
    weight_vector,
)


class CostWeights(NamedTuple):
    """Weights ``w1..w5`` of the MIEGO objective (Eqs 22 and 25), a pytree.

    The defaults (all 1) are neutral placeholders, not tuned values: the paper gives
    none, and the objectives have different units (s, rad, -, m^2), so scale them
    for your task. ``jnp.asarray``-able leaves, so a batch of weights can be vmapped.

    Example:
        >>> from textile_mjx import costs
        >>> w = costs.CostWeights(safety=2.0, entropy=0.1)
        >>> [round(float(v), 3) for v in w.as_array()]
        [1.0, 1.0, 2.0, 1.0, 0.1]
    """

    time: ArrayLike = 1.0
    """w1, weight of the motion time f1 [1/s]."""
    energy: ArrayLike = 1.0
    """w2, weight of the joint-angle mileage f2 [1/rad]."""
    safety: ArrayLike = 1.0
    """w3, weight of the safety cost f3 [-]."""
    smoothness: ArrayLike = 1.0
    """w4, weight of the TCP smoothness cost f4 [1/m^2]."""
    entropy: ArrayLike = 1.0
    """w5, weight of the solution entropy f5, which is maximised (subtracted in Eq 25)."""

    def as_array(self) -> jax.Array:
        """The weights as a ``(5,)`` array ``[w1, w2, w3, w4, w5]``."""
        return weight_vector(self, 5, "CostWeights")


def motion_time(x: ArrayLike, v: ArrayLike) -> jax.Array:
    """Motion time f1 (Eq. 14): ``sum_i ||x_{i+1} - x_i|| / v_i``.

    Args:
        x: ``(n, d)`` TCP path, typically positions [m] (``d = 3``); any ``d`` works, the
            user keeps the units of the coordinates consistent with ``v``.
        v: ``(n - 1,)`` speed of each step [m/s], or a scalar for a constant speed; > 0.

    Returns:
        Scalar time [s]; 0 for ``n < 2``. A zero-length step contributes 0 with gradient 0.

    Example:
        >>> import jax.numpy as jnp
        >>> from textile_mjx import costs
        >>> x = jnp.array([[0.0, 0.0, 0.0], [0.03, 0.0, 0.0], [0.03, 0.04, 0.0]])
        >>> round(float(costs.motion_time(x, jnp.array([0.1, 0.2]))), 4)
        0.5
    """
    x, v = as_float(x), as_float(v)
    check_ndim(x, 2, "x", "(n, d)")
    check_shape(v, ((), (max(x.shape[0] - 1, 0),)), "v")
    return jnp.sum(safe_norm(x[1:] - x[:-1]) / v)


def energy(theta: ArrayLike) -> jax.Array:
    """Energy f2 (Eq. 15): total joint-angle mileage ``sum_i sum_j |theta_{i+1,j} - theta_{i,j}|``.

    The gradient uses the subgradient 0 where a joint does not move (``jnp.abs`` would use +1),
    so a stationary joint is not pushed either way.

    Args:
        theta: ``(n, 6)`` joint angles along the path [rad].

    Returns:
        Scalar mileage [rad]; 0 for ``n < 2``.

    Example:
        >>> import jax.numpy as jnp
        >>> from textile_mjx import costs
        >>> theta = jnp.zeros((3, 6)).at[1, 0].set(0.5).at[2, 0].set(0.25)
        >>> round(float(costs.energy(theta)), 4)
        0.75
    """
    theta = as_float(theta)
    check_ndim(theta, 2, "theta", f"(n, {N_JOINTS})")
    check_last(theta, N_JOINTS, "theta", f"(n, {N_JOINTS})")
    return jnp.sum(abs0(theta[1:] - theta[:-1]))


def smoothness(x: ArrayLike) -> jax.Array:
    """Smoothness f4 (Eq. 21): ``sum_{i=2}^{n-1} ||x_{i+1} - 2 x_i + x_{i-1}||^2``.

    Args:
        x: ``(n, d)`` TCP path [m].

    Returns:
        Scalar sum of squared discrete accelerations [m^2]; 0 for ``n < 3``.

    Example:
        >>> import jax.numpy as jnp
        >>> from textile_mjx import costs
        >>> x = jnp.array([[0.0, 0.0], [1.0, 0.0], [1.0, 1.0]])
        >>> round(float(costs.smoothness(x)), 4)
        2.0
    """
    x = as_float(x)
    check_ndim(x, 2, "x", "(n, d)")
    return jnp.sum(jnp.square(x[2:] - 2.0 * x[1:-1] + x[:-2]))


def solution_entropy(f: ArrayLike, temperature: ArrayLike = 1.0) -> jax.Array:
    """Solution entropy f5 (Eqs 23-24) of ``m`` candidate solutions.

    ``P = softmax(-f / T)`` (a Boltzmann distribution: lower cost, higher probability) and
    ``f5 = -sum_i P_i log P_i``, computed from ``log_softmax`` so extreme or infinite costs
    neither overflow nor give NaN (a ``+inf`` cost gets probability 0; ``f`` must be > -inf).

    Args:
        f: ``(..., m)`` objective values (e.g. Eq 22) of ``m >= 1`` candidates; leading
            axes are batch axes.
        temperature: scalar ``T > 0`` in the units of ``f``.

    Returns:
        ``(...,)`` entropy [nats], in ``[0, log m]``; ``log m`` for identical candidates.

    Example:
        >>> import jax.numpy as jnp
        >>> from textile_mjx import costs
        >>> round(float(costs.solution_entropy(jnp.array([2.0, 2.0, 2.0, 2.0]))), 4)
        1.3863
        >>> round(float(costs.solution_entropy(jnp.array([0.0, 1e30]))), 4)
        0.0
    """
    f, temperature = as_float(f), as_float(temperature)
    if f.ndim < 1 or f.shape[-1] < 1:
        raise ValueError(f"f must have shape (..., m) with m >= 1, got shape {f.shape}")
    check_scalar(temperature, "temperature")
    # Shift by the best value *before* scaling: the best candidate's logit is then exactly 0
    # however XLA rewrites the division, so huge f cannot leave a spurious offset.
    shifted = f - jax.lax.stop_gradient(jnp.min(f, axis=-1, keepdims=True))
    logp = jax.nn.log_softmax(-shifted / temperature, axis=-1)
    p = jnp.exp(logp)
    h = -jnp.sum(p * jnp.where(p > 0, logp, 0.0), axis=-1)
    return jnp.maximum(h, 0.0)  # no -0.0 or rounding below 0 for a one-hot P


def miego_objective(f: ArrayLike, f5: ArrayLike, w: ArrayLike) -> jax.Array:
    """MIEGO objective F (Eq. 25): ``w[:4] . f - w[4] * f5``, to be minimised.

    Args:
        f: ``(..., 4)`` objectives ``[f1, f2, f3, f4]`` (or a ``PathCosts``).
        f5: solution entropy [nats]: a scalar (e.g. the entropy of the candidate set that
            ``f`` holds) or an array of ``f``'s leading shape ``(...,)``.
        w: ``(5,)`` weights ``[w1..w5]`` (or a ``CostWeights``).

    Returns:
        ``(...,)`` objective value.

    Example:
        >>> import jax.numpy as jnp
        >>> from textile_mjx import costs
        >>> f = jnp.array([1.0, 2.0, 3.0, 4.0])
        >>> round(float(costs.miego_objective(f, 0.5, jnp.array([1.0, 1.0, 1.0, 1.0, 2.0]))), 4)
        9.0
    """
    if isinstance(f, tuple) and hasattr(f, "as_array"):
        f = f.as_array()
    f, f5 = as_float(f), as_float(f5)
    w = weight_vector(w, 5, "w")
    check_last(f, 4, "f", "(..., 4)")
    check_shape(f5, ((), f.shape[:-1]), "f5")
    return jnp.sum(f * w[:4], axis=-1) - w[4] * f5
