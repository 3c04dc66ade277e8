"""Full float32 matrix products for the geometry code, on every backend.

On GPUs with tensor cores, XLA's default precision for float32 matrix products is TF32 (a 10-bit
mantissa): rotation-matrix chains then lose ~1e-3 relative accuracy, and batched and unbatched
calls of the same function can round differently. The kinematics, IK, clearance and cost entry
points are decorated with :func:`highest`, which traces them under
``jax.default_matmul_precision("highest")``; the networks of the agents keep the fast default.
On the CPU the decorator changes nothing.

Example:
    >>> import jax.numpy as jnp
    >>> from textile_mjx.precision import highest
    >>> @highest
    ... def rotate(r, v):
    ...     return r @ v
    >>> rotate(jnp.eye(3), jnp.ones(3)).tolist()
    [1.0, 1.0, 1.0]
"""

from __future__ import annotations

import functools

import jax

__all__ = ["highest"]


def highest(fn):
    """``fn`` traced under ``jax.default_matmul_precision("highest")`` (see the module doc)."""

    @functools.wraps(fn)
    def wrapper(*args, **kwargs):
        with jax.default_matmul_precision("highest"):
            return fn(*args, **kwargs)

    return wrapper
