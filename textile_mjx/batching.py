"""``unbatched_on_cpu``: run a function's batched (vmapped) form as a loop on the CPU; and
``cond_any``: a ``lax.cond`` that stays a ``cond`` under ``vmap``.

jaxlib 0.10's LAPACK kernels on the CPU (Cholesky ``lapack_spotrf_ffi``, symmetric eigh
``lapack_ssyevd_ffi``, ...) spread a batch over XLA's intra-op thread pool
(``jax::ParallelBatchMap``) and block the calling thread until it is done. With two such calls in
flight the program can hang for good (0 % CPU; native stacks in ``absl::BlockingCounter::Wait``
under ``ParallelBatchMap``); on this project's 2-core CPU machine it happened intermittently to
K-FAC's eigendecompositions vmapped over seeds and every time to ``mjx.step`` vmapped over 4096
envs (MJX factors the mass matrix with ``jax.scipy.linalg.cho_factor``). A batched call is what
``vmap`` makes of an unbatched one, so :func:`unbatched_on_cpu` gives a function a batching rule
that, on the CPU, maps the unbatched function over the batch with ``lax.map`` (each LAPACK call
unbatched) and, on other platforms (GPU), uses the ordinary ``vmap``.

The wrapped function supports ``jit``, ``vmap`` (nested too) and ``lax`` control flow, but not
reverse-mode differentiation (``jax.custom_batching.custom_vmap``).

Example:
    >>> import jax, jax.numpy as jnp
    >>> chol = unbatched_on_cpu(jnp.linalg.cholesky)
    >>> a = jnp.stack([jnp.eye(2) * k for k in (1.0, 4.0)])
    >>> jax.vmap(chol)(a)[:, 0, 0].tolist()
    [1.0, 2.0]
"""

from __future__ import annotations

import functools
from collections.abc import Callable

import jax
import jax.numpy as jnp

__all__ = ["broadcast_unbatched", "cond_any", "unbatched_on_cpu"]


def broadcast_unbatched(axis_size: int, in_batched, *args) -> tuple:
    """``args`` with every leaf that a ``custom_vmap`` rule got unbatched broadcast to a
    leading axis of ``axis_size`` (``in_batched``: the rule's flags, one pytree per argument)."""
    def full(x, batched):
        return x if batched else jnp.broadcast_to(x, (axis_size, *jnp.shape(x)))

    return jax.tree.map(full, args, tuple(in_batched))


def unbatched_on_cpu(fn: Callable) -> Callable:
    """``fn`` whose ``vmap`` is ``lax.map`` on the CPU and ``vmap`` elsewhere (module docstring).

    ``fn`` takes and returns pytrees of arrays (positional arguments only).
    """

    @jax.custom_batching.custom_vmap
    def wrapped(*args):
        return fn(*args)

    @wrapped.def_vmap
    def rule(axis_size, in_batched, *args):
        args = broadcast_unbatched(axis_size, in_batched, *args)
        out = jax.lax.platform_dependent(
            *args,
            # ``wrapped`` again inside the loop, so an outer vmap meets this rule, not fn
            cpu=lambda *a: jax.lax.map(lambda xs: wrapped(*xs), a),
            default=jax.vmap(fn),
        )
        return out, jax.tree.map(lambda _: True, out)

    return functools.wraps(fn)(wrapped)


def cond_any(fn: Callable) -> Callable:
    """``run(flag, args, otherwise)``: ``fn(*args)`` if ``flag`` else ``otherwise`` (a
    ``lax.cond``), whose ``vmap`` computes ``fn`` (over the whole batch) only when some
    member's ``flag`` is true, then selects per member.

    ``fn`` maps a tuple of array pytrees ``args`` to a pytree shaped as ``otherwise``. Under
    ``vmap`` a plain ``cond`` on a batched predicate becomes a select that computes both
    branches every time. The trainers vmap their whole state over seeds, so a step count is
    batched though equal in every member: K-FAC's refresh of its curvature every few updates
    (:mod:`textile_mjx.optim.kfac`) and TD3's delayed actor step
    (:func:`textile_mjx.agents.td3.sgd_step`) keep their ``cond`` with this. Not
    differentiable in reverse mode (``jax.custom_batching.custom_vmap``).

    Example:
        >>> import jax, jax.numpy as jnp
        >>> run = cond_any(lambda x: x * 10.0)
        >>> jax.vmap(run)(jnp.array([True, False]), (jnp.array([1.0, 2.0]),),
        ...               jnp.array([-1.0, -2.0])).tolist()
        [10.0, -2.0]
    """

    def run(flag: jax.Array, args: tuple, otherwise):
        # flat lists of leaves through custom_vmap: its batched flags are rebuilt into the
        # arguments' pytree types, which some (brax's normaliser state) do not survive
        arg_leaves, arg_tree = jax.tree.flatten(args)
        other_leaves, other_tree = jax.tree.flatten(otherwise)

        def call(leaves):
            return jax.tree.leaves(fn(*jax.tree.unflatten(arg_tree, leaves)))

        @jax.custom_batching.custom_vmap
        def flat(flag, leaves, other):
            return jax.lax.cond(flag, lambda: call(leaves), lambda: other)

        @flat.def_vmap
        def rule(axis_size: int, in_batched, flag, leaves, other):
            flag, leaves, other = broadcast_unbatched(axis_size, in_batched, flag, leaves, other)

            def computed():
                new = jax.vmap(call)(leaves)
                return [jnp.where(flag.reshape(-1, *(1,) * (a.ndim - 1)), a, b)
                        for a, b in zip(new, other, strict=True)]

            out = jax.lax.cond(jnp.any(flag), computed, lambda: other)
            return out, [True] * len(out)

        return jax.tree.unflatten(other_tree, flat(flag, arg_leaves, other_leaves))

    return run
