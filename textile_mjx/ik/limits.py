"""Joint limits of the differential IK as per-joint bounds on the displacement ``dq``.

For a chain of hinges both of mink's limits are boxes on ``dq`` (n,) [rad]:

- configuration limit (``mink.ConfigurationLimit``):
  ``-gain (q - q_min) <= dq <= gain (q_max - q)``, with the range shrunk by
  ``min_distance_from_limits`` [rad] on each side;
- velocity limit (``mink.VelocityLimit``): ``|dq| <= v_max dt`` (Table 2 speeds [rad/s]).

:func:`combine_bounds` intersects boxes. When ``q`` lies outside its range the configuration
box can leave the velocity box; then the configuration bound is clipped into the velocity box
(move back at full speed) and ``feasible`` is False. :func:`as_constraint` gives the general
``G dq <= h`` form (mink's ``Constraint``).

Example:
    >>> import numpy as np
    >>> from textile_mjx.ik import limits
    >>> cfg = limits.configuration_limit(-np.ones(2), np.ones(2))
    >>> b = limits.configuration_bounds(cfg, np.array([0.0, 0.9]))
    >>> [round(float(u), 3) for u in b.upper]
    [0.95, 0.095]
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

__all__ = [
    "Bounds",
    "ConfigurationLimit",
    "Constraint",
    "InvalidLimitError",
    "VelocityLimit",
    "as_constraint",
    "combine_bounds",
    "configuration_bounds",
    "configuration_limit",
    "velocity_bounds",
    "velocity_limit",
]


class InvalidLimitError(ValueError):
    """A limit parameter is out of range or has the wrong shape."""


class Bounds(NamedTuple):
    """Box ``lower <= dq <= upper`` (n,) [rad] (entries may be infinite)."""

    lower: jax.Array
    upper: jax.Array


class Constraint(NamedTuple):
    """Inequalities ``G dq <= h``: ``G`` (m, n), ``h`` (m,)."""

    G: jax.Array
    h: jax.Array


class ConfigurationLimit(NamedTuple):
    """Joint range ``lower``/``upper`` (n,) [rad], shrunk by the margin; ``gain`` in (0, 1]."""

    lower: np.ndarray
    upper: np.ndarray
    gain: float = 0.95


def configuration_limit(
    lower, upper, gain=0.95, min_distance_from_limits=0.0
) -> ConfigurationLimit:
    """A :class:`ConfigurationLimit` from the joint range (e.g. ``cell.task.joint_lower/upper``).

    Raises:
        InvalidLimitError: gain outside (0, 1], shapes differ, or the shrunk range is empty.
    """
    lo = np.asarray(lower, np.float64) + min_distance_from_limits
    hi = np.asarray(upper, np.float64) - min_distance_from_limits
    if not 0.0 < gain <= 1.0:
        raise InvalidLimitError(f"configuration limit gain must be in (0, 1], got {gain}")
    if lo.shape != hi.shape or lo.ndim != 1:
        raise InvalidLimitError(f"lower/upper must be (n,) vectors, got {lo.shape} and {hi.shape}")
    if np.any(lo > hi):
        raise InvalidLimitError("joint range is empty after subtracting min_distance_from_limits")
    return ConfigurationLimit(lo, hi, float(gain))


class VelocityLimit(NamedTuple):
    """Maximum joint speeds ``max_velocity`` (n,) [rad/s] (``inf`` = unlimited)."""

    max_velocity: np.ndarray


def velocity_limit(max_velocity) -> VelocityLimit:
    """A :class:`VelocityLimit` (e.g. ``cell.task.max_joint_speed``, Table 2).

    Raises:
        InvalidLimitError: a speed is not positive, or the input is not a vector.
    """
    v = np.asarray(max_velocity, np.float64)
    if v.ndim != 1 or np.any(~(v > 0)):
        raise InvalidLimitError(f"max_velocity must be an (n,) vector of speeds > 0, got {v}")
    return VelocityLimit(v)


def configuration_bounds(limit: ConfigurationLimit, q: jax.Array) -> Bounds:
    """Bounds on ``dq`` (n,) [rad] keeping ``q + dq`` inside the range (mink's gain rule)."""
    q = jnp.asarray(q)
    lo, hi = jnp.asarray(limit.lower, q.dtype), jnp.asarray(limit.upper, q.dtype)
    return Bounds(-limit.gain * (q - lo), limit.gain * (hi - q))


def velocity_bounds(limit: VelocityLimit, dt: float | jax.Array, dtype=jnp.float32) -> Bounds:
    """Bounds ``|dq| <= max_velocity dt`` (n,) [rad] for a step of ``dt`` [s]."""
    v = jnp.asarray(limit.max_velocity, dtype) * dt
    return Bounds(-v, v)


def combine_bounds(config: Bounds, velocity: Bounds) -> tuple[Bounds, jax.Array]:
    """Intersect a configuration box with a velocity box; returns ``(bounds, feasible)``.

    ``feasible`` (scalar bool) is False where the boxes do not overlap (``q`` out of range);
    there the configuration bounds are clipped into the velocity box.
    """
    lo = jnp.clip(config.lower, velocity.lower, velocity.upper)
    hi = jnp.clip(config.upper, velocity.lower, velocity.upper)
    feasible = jnp.all(config.lower <= config.upper) & jnp.all(
        (config.lower <= velocity.upper) & (config.upper >= velocity.lower)
    )
    return Bounds(lo, jnp.maximum(hi, lo)), feasible


def as_constraint(bounds: Bounds) -> Constraint:
    """The box as ``G dq <= h`` with ``G = [I; -I]`` (2n, n), ``h = [upper; -lower]``."""
    n = bounds.lower.shape[-1]
    eye = jnp.eye(n, dtype=bounds.lower.dtype)
    return Constraint(jnp.concatenate([eye, -eye]), jnp.concatenate([bounds.upper, -bounds.lower]))
