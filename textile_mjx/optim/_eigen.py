"""Eigendecompositions of K-FAC's factors (:mod:`textile_mjx.optim.kfac`, step 2), refreshed
every few updates, and safe under ``vmap``: a batched step count keeps the ``lax.cond``, and on
the CPU a batched decomposition runs as a loop of unbatched LAPACK calls."""

from __future__ import annotations

from collections.abc import Mapping

import jax
import jax.numpy as jnp

from textile_mjx.batching import broadcast_unbatched, unbatched_on_cpu

Array = jax.Array
Path = tuple[str, ...]


#: ``jnp.linalg.eigh`` whose batched form on the CPU is a loop of unbatched LAPACK calls:
#: jaxlib 0.10's batched CPU eigh can deadlock XLA's thread pool, and a trainer vmapping K-FAC
#: over seeds batches every eigendecomposition (see :mod:`textile_mjx.batching`).
_eigh = unbatched_on_cpu(jnp.linalg.eigh)


def _eig(mat: Array) -> tuple[Array, Array]:
    s, q = _eigh(0.5 * (mat + mat.T))
    return jnp.maximum(s, 0.0), q


def _eigen_of(factors: Mapping[Path, Mapping[str, Array]]) -> dict:
    """``{'sA', 'QA', 'sG', 'QG'}`` per layer from its factors ``{'A', 'G'}``."""
    out = {}
    for p, f in factors.items():
        (s_a, q_a), (s_g, q_g) = _eig(f["A"]), _eig(f["G"])
        out[p] = {"sA": s_a, "QA": q_a, "sG": s_g, "QG": q_g}
    return out


@jax.custom_batching.custom_vmap
def _refresh_eigen(refresh: Array, factors: dict, stale: dict) -> dict:
    """The eigendecompositions of ``factors`` if ``refresh`` else ``stale`` (a ``lax.cond``).

    Under ``vmap`` a plain ``cond`` on a batched predicate becomes a select that computes the
    decompositions on every update.  Trainers vmap their whole state over seeds, so the step
    count is batched though equal in every member; this rule decomposes (the whole batch)
    only when some member's ``refresh`` is true, then selects per member.
    """
    return jax.lax.cond(refresh, lambda: _eigen_of(factors), lambda: stale)


@_refresh_eigen.def_vmap
def _refresh_eigen_vmap(axis_size: int, in_batched, refresh, factors, stale):
    refresh, factors, stale = broadcast_unbatched(axis_size, in_batched, refresh, factors, stale)

    def fresh():
        new = jax.vmap(_eigen_of)(factors)
        pick = lambda a, b: jnp.where(refresh.reshape(-1, *(1,) * (a.ndim - 1)), a, b)  # noqa: E731
        return jax.tree.map(pick, new, stale)

    out = jax.lax.cond(jnp.any(refresh), fresh, lambda: stale)
    return out, jax.tree.map(lambda _: True, out)
