"""The box active-set QP against daqp (float64), its KKT flag, and its implicit gradient."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
import qpsolvers

from textile_mjx.ik import qp

N, NV = 300, 6


@pytest.fixture(scope="module")
def problems():
    rng = np.random.default_rng(0)
    a = rng.normal(size=(N, NV, NV))
    h = a @ a.transpose(0, 2, 1) + 1e-3 * np.eye(NV)
    c = 3.0 * rng.normal(size=(N, NV))
    lo, hi = -rng.uniform(0, 1, (N, NV)), rng.uniform(0, 1, (N, NV))
    lo[:20], hi[:20] = -np.inf, np.inf  # unconstrained problems too
    return h, c, lo, hi


def _daqp(h, c, lo, hi):
    g = np.vstack([np.eye(NV), -np.eye(NV)])
    hh = np.hstack([np.where(np.isinf(hi), 1e30, hi), np.where(np.isinf(lo), 1e30, -lo)])
    return qpsolvers.solve_qp(h, c, g, hh, solver="daqp")


def test_matches_daqp_float64(problems):
    with jax.enable_x64(True):
        sol = jax.jit(jax.vmap(qp.solve_box_qp))(*map(jnp.asarray, problems))
        ref = np.stack([_daqp(*(p[i] for p in problems)) for i in range(N)])
        np.testing.assert_allclose(sol.x, ref, atol=1e-9)
        assert bool(jnp.all(sol.converged))
        active = np.asarray(sol.at_lower | sol.at_upper).sum(1)
        assert (active >= 3).sum() > N // 2  # mostly hard problems


def test_too_few_iterations_are_flagged(problems):
    with jax.enable_x64(True):
        sol = jax.jit(jax.vmap(lambda *a: qp.solve_box_qp(*a, iterations=2)))(
            *map(jnp.asarray, problems))
        ref = np.stack([_daqp(*(p[i] for p in problems)) for i in range(N)])
        wrong = np.abs(np.asarray(sol.x) - ref).max(1) > 1e-8
        assert wrong.any()
        assert not np.any(wrong & np.asarray(sol.converged))  # a wrong answer is never "converged"


def _fixed_steps(h, c, lo, hi, iterations):
    """The solver with the warm start and every one of its ``iterations`` steps run (no early
    exit)."""
    return jax.lax.fori_loop(0, iterations + 1,
                             lambda k, st: qp._step(h, c, lo, hi, st, k == 0), qp._empty(c))


@pytest.mark.parametrize("iterations", [2, qp.DEFAULT_ITERATIONS])
def test_early_exit_equals_running_every_step(problems, iterations):
    """The while loop stops once every problem of the batch is solved: same bits as all steps."""
    args = tuple(jnp.asarray(p, jnp.float32) for p in problems)
    sol = jax.jit(jax.vmap(lambda *a: qp.solve_box_qp(*a, iterations=iterations)))(*args)
    full = jax.jit(jax.vmap(lambda *a: _fixed_steps(*a, iterations)))(*args)
    np.testing.assert_array_equal(sol.at_lower, full.at_lo)
    np.testing.assert_array_equal(sol.at_upper, full.at_hi)
    # one problem alone (its own loop length) and inside the batch agree too
    one = jax.jit(lambda *a: qp.solve_box_qp(*a, iterations=iterations))(*(a[7] for a in args))
    np.testing.assert_array_equal(one.at_lower, sol.at_lower[7])
    np.testing.assert_allclose(one.x, sol.x[7], rtol=1e-6, atol=1e-6)


def test_warm_start_in_the_loop_or_before_it_agree(problems, monkeypatch):
    """The warm start as the loop's first trip (the CPU's) and before it (an accelerator's)."""
    args = tuple(jnp.asarray(p, jnp.float32) for p in problems)
    out = {}
    for where in (True, False):
        monkeypatch.setattr(qp, "_WARM_IN_LOOP", where)
        out[where] = jax.jit(jax.vmap(qp.solve_box_qp))(*args)
    np.testing.assert_array_equal(out[True].at_lower, out[False].at_lower)
    np.testing.assert_array_equal(out[True].at_upper, out[False].at_upper)
    np.testing.assert_array_equal(out[True].converged, out[False].converged)
    np.testing.assert_allclose(out[True].x, out[False].x, rtol=1e-6, atol=1e-6)


def test_gradient_matches_finite_differences(problems):
    h, c, lo, hi = (p[25:30] for p in problems)
    with jax.enable_x64(True):
        w = jnp.asarray(np.random.default_rng(1).normal(size=NV))
        f = jax.jit(lambda hm, cv, lv, uv: qp.solve_box_qp(0.5 * (hm + hm.T), cv, lv, uv).x @ w)
        grad = jax.jit(jax.grad(f, argnums=(0, 1, 2, 3)))
        for i in range(5):
            args = tuple(jnp.asarray(a[i]) for a in (h, c, lo, hi))
            grads = grad(*args)
            eps = 1e-6
            rng = np.random.default_rng(i)
            for k, g in enumerate(grads):
                d = rng.normal(size=args[k].shape)
                plus = list(args)
                minus = list(args)
                plus[k] = args[k] + eps * d
                minus[k] = args[k] - eps * d
                fd = (f(*plus) - f(*minus)) / (2 * eps)
                np.testing.assert_allclose(jnp.sum(g * d), fd, rtol=1e-5, atol=1e-7)


def test_singular_hessian_stays_finite():
    h = jnp.zeros((NV, NV)).at[0, 0].set(1.0)  # rank one
    sol = qp.solve_box_qp(h, jnp.ones(NV), -jnp.ones(NV), jnp.ones(NV))
    assert bool(jnp.all(jnp.isfinite(sol.x)))
    np.testing.assert_allclose(sol.x, -np.ones(NV), atol=1e-6)
