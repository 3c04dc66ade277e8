"""All of f1..f4 at once, for a whole path (``path_costs``) or per step (``step_costs``)."""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
from jax.typing import ArrayLike

from textile_mjx.costs._util import (
    N_JOINTS,
    abs0,
    as_float,
    check_ndim,
    check_scalar,
    check_shape,
    safe_norm,
    weight_vector,
)
from textile_mjx.costs.objectives import CostWeights, energy, motion_time, smoothness
from textile_mjx.costs.safety import (
    SafetyParams,
    acceleration_cost,
    distance_cost,
    range_cost,
    safety,
    velocity_cost,
)


class PathCosts(NamedTuple):
    """The four MIEGO path objectives f1..f4 (Eqs 14-21), a pytree of equal-shape arrays.

    Example:
        >>> from textile_mjx import costs
        >>> f = costs.PathCosts(time=2.0, energy=1.0, safety=0.5, smoothness=0.1)
        >>> round(float(f.total(costs.CostWeights(smoothness=10.0))), 4)
        4.5
    """

    time: jax.Array
    """f1, motion time [s] (Eq 14)."""
    energy: jax.Array
    """f2, joint-angle mileage [rad] (Eq 15)."""
    safety: jax.Array
    """f3, safety cost [-] (Eq 16)."""
    smoothness: jax.Array
    """f4, TCP smoothness cost [m^2] (Eq 21)."""

    def as_array(self) -> jax.Array:
        """``(..., 4)`` array ``[f1, f2, f3, f4]``."""
        return jnp.stack([as_float(v) for v in self], axis=-1)

    def total(self, weights: CostWeights | ArrayLike | None = None) -> jax.Array:
        """Weighted sum ``F = w1 f1 + w2 f2 + w3 f3 + w4 f4`` (Eq. 22); no entropy term.

        ``weights`` is a ``CostWeights`` (``entropy`` is ignored; default ``CostWeights()``)
        or a ``(4,)`` array.
        """
        weights = CostWeights() if weights is None else weights
        if isinstance(weights, CostWeights):
            weights = weights.as_array()[:4]
        return jnp.sum(self.as_array() * weight_vector(weights, 4, "weights"), axis=-1)


def path_costs(x, v, theta, dt, d_min, params: SafetyParams) -> PathCosts:
    """f1..f4 (Eqs 14, 15, 16, 21) of one path.

    Args:
        x: ``(n, d)`` TCP path [m]. v: ``(n - 1,)`` or scalar step speed [m/s].
        theta: ``(n, 6)`` joint angles [rad]. dt: scalar time step [s].
        d_min: ``(n,)`` minimum obstacle distances [m]. params: the safety parameters.

    Returns:
        ``PathCosts`` of scalars; use ``jax.vmap`` for a batch of paths.

    Example:
        >>> import jax.numpy as jnp
        >>> from textile_mjx import costs
        >>> x = jnp.array([[0.0, 0.0, 0.0], [0.03, 0.0, 0.0], [0.06, 0.0, 0.0]])
        >>> theta = jnp.zeros((3, 6)).at[:, 0].set(jnp.array([0.0, 0.02, 0.04]))
        >>> p = costs.SafetyParams(lower=-3.0, upper=3.0, vmax=2.0, amax=10.0)
        >>> f = costs.path_costs(x, 0.3, theta, 0.1, jnp.ones(3), p)
        >>> [round(float(c), 4) for c in f]
        [0.2, 0.04, 0.02, 0.0]
        >>> round(float(f.total(costs.CostWeights(time=10.0))), 4)
        2.06
    """
    x, theta = as_float(x), as_float(theta)
    check_ndim(x, 2, "x", "(n, d)")
    check_ndim(theta, 2, "theta", f"(n, {N_JOINTS})")
    if x.shape[0] != theta.shape[0]:
        raise ValueError(f"x and theta must have the same n, got shapes {x.shape}, {theta.shape}")
    return PathCosts(
        time=motion_time(x, v),
        energy=energy(theta),
        safety=safety(theta, dt, d_min, **params._asdict()),
        smoothness=smoothness(x),
    )


class CostCarry(NamedTuple):
    """History for :func:`step_costs` (Eqs 14-21): the last two TCP points and configurations.

    A fixed-shape pytree, so it can live in an environment's state and be vmapped.

    Example:
        >>> from textile_mjx import costs
        >>> carry = costs.empty_carry(3)
        >>> carry.x_prev.shape, carry.theta_prev.shape, int(carry.count)
        ((3,), (6,), 0)
    """

    x_prev: jax.Array
    """``(d,)`` last TCP point x_i [m]."""
    x_prev2: jax.Array
    """``(d,)`` TCP point before it, x_{i-1} [m]."""
    theta_prev: jax.Array
    """``(6,)`` last joint angles [rad]."""
    theta_prev2: jax.Array
    """``(6,)`` joint angles before them [rad]."""
    count: jax.Array
    """``()`` int32 number of points appended so far, saturating at 2."""


def empty_carry(x_dim: int = 3, dtype=None) -> CostCarry:
    """An empty :class:`CostCarry` for :func:`step_costs` (Eqs 14-21): no points yet.

    Args:
        x_dim: length ``d`` of a TCP point (3 for positions [m]).
        dtype: float dtype of the carry; defaults to JAX's default float (float32 unless x64).

    Returns:
        A ``CostCarry`` of zeros with ``count = 0``.

    Example:
        >>> from textile_mjx import costs
        >>> int(costs.empty_carry(3).count)
        0
    """
    dtype = jnp.result_type(float) if dtype is None else dtype
    zx, zt = jnp.zeros((x_dim,), dtype), jnp.zeros((N_JOINTS,), dtype)
    return CostCarry(zx, zx, zt, zt, jnp.zeros((), jnp.int32))


def _step_safety(carry: CostCarry, theta, dt, d_min, params: SafetyParams) -> jax.Array:
    """The f3 increment: C_r, C_d of the new point, C_v once 2 points, C_a once 3 exist."""
    w = weight_vector(params.w, 4, "params.w")
    qvel = (theta - carry.theta_prev) / dt
    qacc = (qvel - (carry.theta_prev - carry.theta_prev2) / dt) / dt
    terms = jnp.stack([
        range_cost(theta, params.lower, params.upper, params.sigma),
        jnp.where(carry.count >= 1, velocity_cost(qvel, params.vmax), 0.0),
        jnp.where(carry.count >= 2, acceleration_cost(qacc, params.amax), 0.0),
        distance_cost(d_min, params.d_safe, params.delta),
    ])
    return jnp.sum(w * terms)


def step_costs(carry: CostCarry, x, theta, v, dt, d_min, params: SafetyParams):
    """Per-step increments of f1..f4 (Eqs 14-21) from appending one point to a path.

    Summing the increments of ``x_1 .. x_n`` appended in order to :func:`empty_carry`
    gives :func:`path_costs` of the path (equal up to float summation order). The first
    point contributes only ``w1 C_r + w4 C_d`` (f3); the second adds its step's f1, f2 and
    ``w2 C_v``; from the third on also ``w3 C_a`` and f4. For reward shaping an environment
    appends the reset pose at ``reset`` (discarding or counting that increment) and then one
    point per step; the carry has a fixed shape, so this is jit/vmap/scan-able.

    Args:
        carry: the history (``CostCarry``). x: ``(d,)`` new TCP point [m].
        theta: ``(6,)`` new joint angles [rad]. v: scalar speed of the step into ``x`` [m/s]
            (ignored for the first point). dt: scalar time step [s]. d_min: scalar minimum
            obstacle distance at ``theta`` [m]. params: the safety parameters.

    Returns:
        ``(new_carry, increments)``, ``increments`` a ``PathCosts`` of scalars.

    Example:
        >>> import jax
        >>> import jax.numpy as jnp
        >>> from textile_mjx import costs
        >>> p = costs.SafetyParams(lower=-3.0, upper=3.0, vmax=2.0, amax=10.0)
        >>> step = jax.jit(costs.step_costs)
        >>> carry, total = costs.empty_carry(3), 0.0
        >>> for i in range(3):
        ...     x, th = jnp.array([0.03 * i, 0.0, 0.0]), jnp.zeros(6).at[0].set(0.02 * i)
        ...     carry, inc = step(carry, x, th, 0.3, 0.1, 1.0, p)
        ...     total = total + inc.energy
        >>> round(float(total), 4)
        0.04
    """
    dtype = carry.x_prev.dtype
    x, theta = as_float(x).astype(dtype), as_float(theta).astype(dtype)
    v, dt, d_min = as_float(v), as_float(dt), as_float(d_min)
    check_shape(x, (carry.x_prev.shape,), "x")
    check_shape(theta, ((N_JOINTS,),), "theta")
    for name, val in (("v", v), ("dt", dt), ("d_min", d_min)):
        check_scalar(val, name)
    has1, has2 = carry.count >= 1, carry.count >= 2
    step = theta - carry.theta_prev
    inc = PathCosts(
        time=jnp.where(has1, safe_norm(x - carry.x_prev) / jnp.where(has1, v, 1.0), 0.0),
        energy=jnp.where(has1, jnp.sum(abs0(step)), 0.0),
        safety=_step_safety(carry, theta, dt, d_min, params),
        smoothness=jnp.where(
            has2, jnp.sum(jnp.square(x - 2.0 * carry.x_prev + carry.x_prev2)), 0.0
        ),
    )
    count = jnp.minimum(carry.count + 1, 2).astype(jnp.int32)
    return CostCarry(x, carry.x_prev, theta, carry.theta_prev, count), inc
