"""Box-constrained convex QP, exact in a bounded number of steps, differentiable, in pure JAX.

Solves ``min_x 1/2 x^T H x + c^T x  s.t.  lower <= x <= upper`` for one small problem
(``H`` (n, n) symmetric positive definite, ``c``, ``lower``, ``upper`` (n,)); ``jax.vmap`` it
for batches. Both IK limits of a hinge chain are boxes, so this is the whole IK QP.

Method: a primal active-set method (Nocedal & Wright, Alg. 16.3) on the bounds, warm-started at
the clipped unconstrained minimiser. Each step checks the multipliers of the working set
(releasing the most negative one), solves the equality-constrained sub-problem by an unrolled
Cholesky factorisation of the free block, and moves to it or to the first bound it hits (adding
that bound). Once optimal a step changes nothing, so the loop (a ``lax.while_loop`` of at most
``iterations`` steps, after the warm start or with it as its first trip; no Python control
flow on traced values) ends there; under ``vmap`` it runs until every problem of the batch is
solved. With exact arithmetic it terminates in finitely many steps with the exact KKT point,
like daqp; ``converged`` reports a final KKT check.

Differentiation: implicit, through the final active set. With the active set held fixed, the
solution ``x_F = -H_FF^-1 (c_F + H_FA x_A)``, ``x_A`` = its bounds, is the KKT system's
solution as a smooth function of ``(H, c, lower, upper)``; a custom JVP differentiates that one
small solve, which gives the exact derivative wherever strict complementarity holds (unrolling
the loop would differentiate through the active-set switches and cost ``iterations`` solves).
The forward pass returns the loop's answer and solves nothing more.

Example:
    >>> import jax.numpy as jnp
    >>> from textile_mjx.ik.qp import solve_box_qp
    >>> sol = solve_box_qp(jnp.eye(2), jnp.array([-2.0, 0.5]), -jnp.ones(2), jnp.ones(2))
    >>> sol.x.tolist(), bool(sol.converged)
    ([1.0, -0.5], True)
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp

from textile_mjx.precision import highest

__all__ = ["DEFAULT_ITERATIONS", "QPSolution", "cholesky_solve", "masked_solve", "solve_box_qp"]

#: Active-set steps; 6-joint IK problems need at most a few (see tests/test_ik_qp.py).
DEFAULT_ITERATIONS = 12
#: the warm start: the active-set loop's first trip (True), before the loop (False), or None:
#: in the loop on the CPU (the program then holds one factorisation: 17.0 -> 12.9 KB per env
#: of the reach step's IK in XLA's count), before it on an accelerator (one trip fewer: 6-8%
#: more env steps/s on the H100). BENCHMARKS.md, "The env step's bytes below 40 KB".
_WARM_IN_LOOP: bool | None = None


def _warm_in_loop() -> bool:
    if _WARM_IN_LOOP is not None:
        return _WARM_IN_LOOP
    return jax.default_backend() == "cpu"


class QPSolution(NamedTuple):
    """Box-QP solution: ``x`` (n,), the active bounds ``at_lower``/``at_upper`` (n,) bool and
    ``converged`` (scalar bool, the KKT conditions hold at ``x`` to rounding)."""

    x: jax.Array
    at_lower: jax.Array
    at_upper: jax.Array
    converged: jax.Array


def cholesky_solve(m: jax.Array, b: jax.Array) -> jax.Array:
    """Solve ``m x = b`` for a small SPD ``m`` (n, n) by an unrolled Cholesky factorisation.

    Pivots are floored at ``eps * max(diag m)``, so a (numerically) singular ``m`` gives a large
    but finite ``x``. Element-wise code with one reciprocal square root per column and no
    division, so that under ``vmap`` XLA fuses it into a few loops.
    """
    n = m.shape[-1]
    return _unrolled_solve([[m[i, j] for j in range(n)] for i in range(n)], b)


def _unrolled_solve(m: list, b: jax.Array) -> jax.Array:
    """:func:`cholesky_solve` of the matrix given as nested lists of scalars ``m[i][j]``.

    Taking the entries one by one before any arithmetic on them lets each scalar kernel read
    only the entries it needs (masking the whole matrix first makes XLA's CPU backend read all
    of it in every one of the factorisation's kernels).
    """
    n = len(m)
    zero = jnp.zeros((), b.dtype)
    diag = [jnp.abs(m[i][i]) for i in range(n)]
    biggest = diag[0]
    for d in diag[1:]:
        biggest = jnp.maximum(biggest, d)
    floor = jnp.finfo(b.dtype).eps * biggest
    low = [[None] * n for _ in range(n)]
    inv = [None] * n  # 1 / L_jj: the factorisation's only expensive operations
    for j in range(n):
        s = m[j][j] - sum((low[j][k] ** 2 for k in range(j)), start=zero)
        inv[j] = jax.lax.rsqrt(jnp.maximum(s, floor))
        for i in range(j + 1, n):
            t = m[i][j] - sum((low[i][k] * low[j][k] for k in range(j)), start=zero)
            low[i][j] = t * inv[j]
    y = [None] * n
    for i in range(n):
        y[i] = (b[i] - sum((low[i][k] * y[k] for k in range(i)), start=zero)) * inv[i]
    x = [None] * n
    for i in reversed(range(n)):
        x[i] = (
            y[i] - sum((low[k][i] * x[k] for k in range(i + 1, n)), start=zero)
        ) * inv[i]
    return jnp.stack(x)


def masked_solve(h: jax.Array, c: jax.Array, free: jax.Array, fixed: jax.Array) -> jax.Array:
    """Minimiser of the QP with ``x_i = fixed_i`` where ``~free`` (n,) and ``x_F`` unconstrained.

    That is ``x_F = -H_FF^-1 (c_F + H_FA x_A)``, solved as ``M x = r`` with ``M`` the free
    block of ``h`` and the identity elsewhere, ``r_F = -(c + h x_A)_F`` and ``r_A = x_A``.
    """
    n = h.shape[0]
    eye = [[jnp.asarray(float(i == j), h.dtype) for j in range(n)] for i in range(n)]
    m = [[jnp.where(free[i] & free[j], h[i, j], eye[i][j]) for j in range(n)] for i in range(n)]
    xa = jnp.where(free, 0.0, fixed)
    rhs = jnp.where(free, -(c + h @ xa), fixed)
    return _unrolled_solve(m, rhs)


class _State(NamedTuple):
    x: jax.Array
    at_lo: jax.Array
    at_hi: jax.Array
    stationary: jax.Array  # x minimises the QP on the current working set
    done: jax.Array


def _tolerance(h, c, x):
    eps = jnp.finfo(h.dtype).eps
    return (
        1e3
        * eps
        * (jnp.max(jnp.abs(h)) * jnp.maximum(jnp.max(jnp.abs(x)), 1.0) + jnp.max(jnp.abs(c)))
    )


def _warm(target, lo, hi) -> _State:
    """The warm start from the unconstrained minimiser ``target``: it clipped, its clipped
    bounds as the working set."""
    at_lo, at_hi = target <= lo, (target >= hi) & ~(target <= lo)
    return _State(jnp.clip(target, lo, hi), at_lo, at_hi, ~jnp.any(at_lo | at_hi),
                  jnp.zeros((), bool))


def _warm_start(h, c, lo, hi) -> _State:
    """The warm start, solved (before the loop)."""
    n = c.shape[0]
    return _warm(masked_solve(h, c, jnp.ones(n, bool), jnp.zeros_like(c)), lo, hi)


def _step(h, c, lo, hi, s: _State, first=None) -> _State:
    """One active-set step from ``s``; where ``first`` (a traced bool, or None: never), the
    warm start instead (the step's solve is then the unconstrained one: ``s`` is
    :func:`_empty`, no bound active)."""
    n = c.shape[0]
    idx = jnp.arange(n)
    g = h @ s.x + c
    lam = jnp.where(s.at_lo, g, jnp.where(s.at_hi, -g, jnp.inf))
    negative = lam < -_tolerance(h, c, s.x)
    optimal = s.stationary & ~jnp.any(negative)
    release = s.stationary & negative
    at_lo, at_hi = s.at_lo & ~release, s.at_hi & ~release
    free = ~(at_lo | at_hi)
    target = masked_solve(h, c, free, jnp.where(at_lo, lo, hi))
    p = target - s.x
    t_lo = jnp.where(free & (p < 0), (lo - s.x) / jnp.where(p < 0, p, -1.0), jnp.inf)
    t_hi = jnp.where(free & (p > 0), (hi - s.x) / jnp.where(p > 0, p, 1.0), jnp.inf)
    t = jnp.maximum(jnp.minimum(t_lo, t_hi), 0.0)
    b = jnp.argmin(t)
    blocked = t[b] < 1.0
    hit = blocked & (idx == b)
    hit_lo, hit_hi = hit & (t_lo <= t_hi), hit & (t_lo > t_hi)
    x = jnp.where(blocked, s.x + t[b] * p, target)
    x = jnp.where(hit_lo, lo, jnp.where(hit_hi, hi, x))
    new = _State(x, at_lo | hit_lo, at_hi | hit_hi, ~blocked, jnp.zeros((), bool))
    if first is not None:
        new = jax.tree.map(lambda a, b: jnp.where(first, a, b), _warm(target, lo, hi), new)
    stop = s.done | optimal
    keep = lambda a, b_: jnp.where(stop, a, b_)  # noqa: E731
    return _State(
        keep(s.x, new.x),
        keep(s.at_lo, new.at_lo),
        keep(s.at_hi, new.at_hi),
        keep(s.stationary, new.stationary),
        stop,
    )


def _kkt_ok(h, c, lo, hi, x, at_lo, at_hi):
    g = h @ x + c
    tol = _tolerance(h, c, x)
    free = ~(at_lo | at_hi)
    stat = jnp.all(jnp.where(free, jnp.abs(g) <= tol, True))
    sign = jnp.all(jnp.where(at_lo, g >= -tol, True) & jnp.where(at_hi, g <= tol, True))
    feas = jnp.all((x >= lo - tol) & (x <= hi + tol))
    return stat & sign & feas


def _active_set_loop(h, c, lo, hi, iterations: int) -> _State:
    """The warm start and then at most ``iterations`` steps, ending once every problem is
    solved; the warm start before the loop or as its first trip (``_WARM_IN_LOOP``)."""
    if _warm_in_loop():
        trips, s0 = iterations + 1, _empty(c)
        step = lambda k, s: _step(h, c, lo, hi, s, k == 0)  # noqa: E731
    else:
        trips, s0 = iterations, _warm_start(h, c, lo, hi)
        step = lambda k, s: _step(h, c, lo, hi, s)  # noqa: E731
    _, s = jax.lax.while_loop(lambda k: (k[0] < trips) & ~k[1].done,
                              lambda k: (k[0] + 1, step(k[0], k[1])), (0, s0))
    return s


def _empty(c) -> _State:
    """The state before the warm start: no bound active, nothing solved."""
    no = jnp.zeros(c.shape, bool)
    return _State(jnp.zeros_like(c), no, no, jnp.zeros((), bool), jnp.zeros((), bool))


def _on_active_set(h, c, lower, upper, at_lo, at_hi):
    """The QP's minimiser with the bounds ``at_lo``/``at_hi`` held active, as a smooth map."""
    x = masked_solve(h, c, ~(at_lo | at_hi), jnp.where(at_lo, lower, upper))
    return jnp.clip(x, lower, upper)


@jax.custom_jvp
def _implicit(h, c, lower, upper, x, at_lo, at_hi):
    """``x`` (the active-set loop's answer) with the derivative of :func:`_on_active_set`."""
    del h, c, lower, upper, at_lo, at_hi
    return x


@_implicit.defjvp
def _implicit_jvp(primals, tangents):
    h, c, lower, upper, x, at_lo, at_hi = primals
    _, dx = jax.jvp(lambda *a: _on_active_set(*a, at_lo, at_hi), (h, c, lower, upper),
                    tangents[:4])
    return x, dx


@highest
def solve_box_qp(h, c, lower, upper, iterations: int = DEFAULT_ITERATIONS) -> QPSolution:
    """Solve ``min 1/2 x^T h x + c^T x`` s.t. ``lower <= x <= upper`` (see the module docstring).

    Args:
        h: (n, n) symmetric positive definite Hessian.
        c: (n,) linear term.
        lower, upper: (n,) bounds with ``lower <= upper`` (may be +-inf).
        iterations: the most active-set steps (static); the loop ends sooner once solved.

    Returns:
        :class:`QPSolution`; ``x`` is differentiable in all four inputs. Its value is the
        loop's last iterate (on convergence, the solve on the final active set), its
        derivative that of the solve on the final active set (a custom JVP, so the forward
        pass solves nothing twice).
    """
    hs, cs, ls, us = (jax.lax.stop_gradient(a) for a in (h, c, lower, upper))
    s = _active_set_loop(hs, cs, ls, us, iterations)
    x = _implicit(h, c, lower, upper, s.x, s.at_lo, s.at_hi)
    ok = _kkt_ok(hs, cs, ls, us, s.x, s.at_lo, s.at_hi)
    return QPSolution(x, s.at_lo, s.at_hi, ok)
