"""Input coercion, static shape checks and numerically safe primitives for the cost modules.

Shapes are static under ``jax.jit``/``jax.vmap``, so every check here runs at trace time and
raises :class:`ValueError` before any computation is staged.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

N_JOINTS = 6
"""Number of arm joints (the ER10-2000 is a 6-DOF arm)."""

EXP_CAP = 30.0
"""Exponent above which the joint-range cost continues linearly instead of exponentially."""


def as_float(a) -> jax.Array:
    """``jnp.asarray(a)``, with integer and boolean input cast to the default float dtype."""
    arr = jnp.asarray(a)
    if not jnp.issubdtype(arr.dtype, jnp.floating):
        arr = arr.astype(jnp.result_type(float))
    return arr


def check_ndim(a: jax.Array, ndim: int, name: str, spec: str) -> None:
    if a.ndim != ndim:
        raise ValueError(f"{name} must have shape {spec}, got shape {a.shape}")


def check_last(a: jax.Array, size: int, name: str, spec: str) -> None:
    if a.ndim < 1 or a.shape[-1] != size:
        raise ValueError(f"{name} must have shape {spec}, got shape {a.shape}")


def check_shape(a: jax.Array, allowed: tuple[tuple[int, ...], ...], name: str) -> None:
    if a.shape not in allowed:
        spec = " or ".join(str(s) for s in allowed)
        raise ValueError(f"{name} must have shape {spec}, got shape {a.shape}")


def check_scalar(a: jax.Array, name: str) -> None:
    check_shape(a, ((),), name)


def check_same(a: jax.Array, b: jax.Array, name_a: str, name_b: str) -> None:
    """Equal shapes, or one side a scalar: no silent broadcasting of mismatched axes."""
    if a.shape != b.shape and a.shape != () and b.shape != ():
        raise ValueError(
            f"{name_a} and {name_b} must have the same shape (or one be a scalar), "
            f"got {a.shape} and {b.shape}"
        )


def per_joint(a, name: str) -> jax.Array:
    """A per-joint parameter: scalar (shared by all joints) or ``(6,)``."""
    arr = as_float(a)
    check_shape(arr, ((), (N_JOINTS,)), name)
    return arr


def weight_vector(w, size: int, name: str) -> jax.Array:
    """Weights as a ``(size,)`` array; NamedTuple weights are stacked in field order."""
    if isinstance(w, tuple) and hasattr(w, "_fields"):
        w = jnp.stack([as_float(v) for v in w])
    arr = as_float(w)
    check_shape(arr, ((size,),), name)
    return arr


def safe_norm(v: jax.Array, axis: int = -1) -> jax.Array:
    """Euclidean norm along ``axis`` whose gradient at ``v = 0`` is 0 instead of NaN."""
    sq = jnp.sum(v * v, axis=axis)
    positive = sq > 0
    return jnp.where(positive, jnp.sqrt(jnp.where(positive, sq, 1.0)), 0.0)


def abs0(v: jax.Array) -> jax.Array:
    """``|v|`` with the minimum-norm subgradient 0 at ``v = 0`` (``jnp.abs`` gives +1 there)."""
    return jnp.sign(v) * v


def capped_exp(z: jax.Array) -> jax.Array:
    """``exp(z)`` for ``z <= EXP_CAP``; beyond it the C1 linear continuation of ``exp``."""
    e = jnp.exp(jnp.minimum(z, EXP_CAP))
    return jnp.where(z <= EXP_CAP, e, e * (1.0 + (z - EXP_CAP)))
