"""Factored Tikhonov damping of K-FAC's factors (``damping_type='pi'``): per layer the damped
inverses ``(A + π √λ I)⁻¹`` and ``(G + √λ / π I)⁻¹`` by Cholesky, no eigendecomposition.

``π = sqrt((tr A / dim A) / (tr G / dim G))`` (Martens & Grosse 2015, Sec 6.3; 1 where a trace
is not positive, clipped to ``[1e-6, 1e6]``) is computed with the inverses, from the same
undamped factors. Where a damped factor is not numerically positive definite (its Cholesky
fails: the damping is below the factor's rounding error) its inverse comes from the
eigendecomposition, eigenvalues clamped at 0, as ``Q diag(1 / (max(s, 0) + shift)) Qᵀ``; under
``vmap`` that runs (for the whole batch) only when some member's Cholesky failed. On the CPU a
batched factorisation runs as a loop of unbatched LAPACK calls (:mod:`textile_mjx.batching`).
Why and what it costs: ``docs/notes/kfac-inverses.md``.
"""

from __future__ import annotations

from collections.abc import Mapping

import jax
import jax.numpy as jnp

from textile_mjx.batching import cond_any, unbatched_on_cpu
from textile_mjx.optim._eigen import _eigen_inverse

Array = jax.Array
Path = tuple[str, ...]

_PI_RANGE = (1e-6, 1e6)


def _pi(a: Array, g: Array) -> Array:
    """π of the factored damping from the traces of the undamped factors."""
    t_a, t_g = jnp.trace(a) / a.shape[0], jnp.trace(g) / g.shape[0]
    ok = (t_a > 0) & (t_g > 0)
    return jnp.clip(jnp.sqrt(jnp.where(ok, t_a, 1.0) / jnp.where(ok, t_g, 1.0)), *_PI_RANGE)


def _cholesky_inverse_of(mat: Array, shift: Array) -> Array:
    """``(sym(mat) + shift I)⁻¹`` from its Cholesky factor (NaN where that fails)."""
    eye = jnp.eye(mat.shape[0], dtype=mat.dtype)
    chol = jnp.linalg.cholesky(0.5 * (mat + mat.T) + shift * eye)
    inv = jax.scipy.linalg.cho_solve((chol, True), eye)
    return 0.5 * (inv + inv.T)


#: batched on the CPU as a loop of unbatched potrf / trsm calls (jaxlib's batched CPU LAPACK
#: kernels can deadlock XLA's thread pool, :mod:`textile_mjx.batching`)
_cholesky_inverse = unbatched_on_cpu(_cholesky_inverse_of)


def _finite(inv: Array) -> Array:
    return jnp.all(jnp.isfinite(inv), axis=(-2, -1))


#: the clamped eigendecomposition's inverse where ``flag`` (a ``cond`` that stays one under
#: ``vmap``: computed for the batch only when some member's Cholesky failed)
_eigen_fallback = cond_any(_eigen_inverse)


def _damped_inverse(mat: Array, shift: Array) -> Array:
    """``(mat + shift I)⁻¹`` of a symmetric ``mat``, ``shift > 0``: by Cholesky, or by the
    clamped eigendecomposition where the Cholesky fails."""
    inv = _cholesky_inverse(mat, shift)
    return _eigen_fallback(~_finite(inv), (mat, shift), inv)


def _pi_inverses_of(factors: Mapping[Path, Mapping[str, Array]], damping: float) -> dict:
    """``{'Ainv', 'Ginv'}`` per layer from its factors ``{'A', 'G'}``: ``(A + π √λ I)⁻¹`` and
    ``(G + √λ / π I)⁻¹`` with ``λ = damping``."""
    gamma = float(damping) ** 0.5
    out = {}
    for p, f in factors.items():
        pi = _pi(f["A"], f["G"])
        out[p] = {"Ainv": _damped_inverse(f["A"], pi * gamma),
                  "Ginv": _damped_inverse(f["G"], gamma / pi)}
    return out
