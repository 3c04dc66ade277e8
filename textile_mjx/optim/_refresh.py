"""K-FAC's stored curvature (:mod:`textile_mjx.optim.kfac`, step 2), recomputed every few
updates by a ``lax.cond`` on the step count that stays a ``cond`` under ``vmap``."""

from __future__ import annotations

from collections.abc import Callable

import jax
import jax.numpy as jnp

from textile_mjx.batching import broadcast_unbatched


def refreshed(fn: Callable) -> Callable:
    """``refresh(flag, args, stale)``: ``fn(*args)`` if ``flag`` else ``stale`` (a ``lax.cond``).

    ``fn`` maps a tuple of array pytrees ``args`` to a pytree shaped as ``stale``. Under
    ``vmap`` a plain ``cond`` on a batched predicate becomes a select that computes ``fn`` on
    every update. Trainers vmap their whole state over seeds, so the step count is batched
    though equal in every member; this rule computes ``fn`` (over the whole batch) only when
    some member's ``flag`` is true, then selects per member.
    """

    @jax.custom_batching.custom_vmap
    def refresh(flag: jax.Array, args: tuple, stale):
        return jax.lax.cond(flag, lambda: fn(*args), lambda: stale)

    @refresh.def_vmap
    def rule(axis_size: int, in_batched, flag, args, stale):
        flag, args, stale = broadcast_unbatched(axis_size, in_batched, flag, args, stale)

        def fresh():
            new = jax.vmap(fn)(*args)
            pick = lambda a, b: jnp.where(flag.reshape(-1, *(1,) * (a.ndim - 1)), a, b)  # noqa: E731
            return jax.tree.map(pick, new, stale)

        out = jax.lax.cond(jnp.any(flag), fresh, lambda: stale)
        return out, jax.tree.map(lambda _: True, out)

    return refresh
