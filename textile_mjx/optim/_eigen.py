"""Eigendecompositions of K-FAC's factors (``damping_type='exact'``, and the fallback of the
damped inverses of :mod:`textile_mjx.optim._inverse`); on the CPU a batched decomposition runs
as a loop of unbatched LAPACK calls."""

from __future__ import annotations

from collections.abc import Mapping

import jax
import jax.numpy as jnp

from textile_mjx.batching import unbatched_on_cpu

Array = jax.Array
Path = tuple[str, ...]


#: ``jnp.linalg.eigh`` whose batched form on the CPU is a loop of unbatched LAPACK calls:
#: jaxlib 0.10's batched CPU eigh can deadlock XLA's thread pool, and a trainer vmapping K-FAC
#: over seeds batches every eigendecomposition (see :mod:`textile_mjx.batching`).
_eigh = unbatched_on_cpu(jnp.linalg.eigh)


def _eig(mat: Array) -> tuple[Array, Array]:
    """Eigenvalues (clamped at 0) and eigenvectors of the symmetric part of ``mat``."""
    s, q = _eigh(0.5 * (mat + mat.T))
    return jnp.maximum(s, 0.0), q


def _eigen_of(factors: Mapping[Path, Mapping[str, Array]]) -> dict:
    """``{'sA', 'QA', 'sG', 'QG'}`` per layer from its factors ``{'A', 'G'}``."""
    out = {}
    for p, f in factors.items():
        (s_a, q_a), (s_g, q_g) = _eig(f["A"]), _eig(f["G"])
        out[p] = {"sA": s_a, "QA": q_a, "sG": s_g, "QG": q_g}
    return out


def _eigen_inverse(mat: Array, shift: Array) -> Array:
    """``Q diag(1 / (max(s, 0) + shift)) Qᵀ`` of the symmetric part of ``mat``."""
    s, q = _eig(mat)
    return (q / (s + shift)) @ q.T
