"""Values, jit, vmap and grad of textile_mjx.costs against a float64 NumPy reference.

The reference below is written from the paper's equations (Eqs 12-25) with plain loops; it
does not call the JAX code. Every case runs in float32 and float64 (x64 enabled only inside
the ``dtype`` fixture, so other test modules are unaffected).
"""

import math
from types import SimpleNamespace

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from textile_mjx import costs

# --------------------------------------------------------------------------------------
# float64 NumPy reference, from the equations


def ref_motion_time(x, v):  # Eq 14
    v = np.broadcast_to(v, (max(len(x) - 1, 0),))
    return sum(math.sqrt(np.sum((x[i + 1] - x[i]) ** 2)) / v[i] for i in range(len(x) - 1))


def ref_energy(theta):  # Eq 15
    return sum(
        abs(theta[i + 1, j] - theta[i, j]) for i in range(len(theta) - 1) for j in range(6)
    )


def ref_range(theta, lower, upper, sigma):  # Eq 17, one configuration
    lo, hi, s = (np.broadcast_to(a, (6,)) for a in (lower, upper, sigma))
    return sum(
        math.exp(-(hi[j] - theta[j]) * (theta[j] - lo[j]) / s[j] ** 2) for j in range(6)
    )


def ref_normsq(q, qmax):  # Eqs 18-19, one configuration
    qmax = np.broadcast_to(qmax, (6,))
    return sum((q[j] / qmax[j]) ** 2 for j in range(6))


def ref_distance(d, d_safe, delta):  # Eq 20, one distance
    return 1.0 / (1.0 + math.exp((d - d_safe) / delta))


def ref_safety(theta, dt, d_min, lower, upper, sigma, vmax, amax, d_safe, delta, w):  # Eq 16
    n = len(theta)
    vel = [(theta[i + 1] - theta[i]) / dt for i in range(n - 1)]
    acc = [(theta[i + 2] - 2 * theta[i + 1] + theta[i]) / dt**2 for i in range(n - 2)]
    return (
        w[0] * sum(ref_range(t, lower, upper, sigma) for t in theta)
        + w[1] * sum(ref_normsq(q, vmax) for q in vel)
        + w[2] * sum(ref_normsq(q, amax) for q in acc)
        + w[3] * sum(ref_distance(d, d_safe, delta) for d in d_min)
    )


def ref_smoothness(x):  # Eq 21
    return sum(np.sum((x[i + 1] - 2 * x[i] + x[i - 1]) ** 2) for i in range(1, len(x) - 1))


def ref_entropy(f, temperature):  # Eqs 23-24 with P = exp(-f/T) / sum exp(-f/T)
    e = np.exp(-np.asarray(f) / temperature)
    p = e / e.sum()
    return -sum(pi * math.log(pi) for pi in p if pi > 0)


def ref_stability(theta_prev, theta, k, d):  # Eq 12, J = ||theta - theta_prev||_2
    j = math.sqrt(np.sum((theta - theta_prev) ** 2))
    return 1.0 / (1.0 + math.exp(-k * (j - d)))


# --------------------------------------------------------------------------------------
# Cases: (JAX function returning a scalar, reference, random float64 args)


def path_args(rng, n):
    lower, upper = -2.0 - rng.random(6), 2.0 + rng.random(6)
    theta = rng.uniform(-1.0, 1.0, 6) + np.cumsum(rng.normal(0.0, 0.05, (n, 6)), axis=0)
    return (theta, 0.1, rng.uniform(0.0, 0.1, n), lower, upper, 0.5 + rng.random(6),
            1.0 + rng.random(6), 5.0 + rng.random(6), 0.05, 0.02, 0.5 + rng.random(4))


def sum_over(fn, ref, nb=1):
    """Sum of a batched JAX cost; its reference loops over the first ``nb`` arguments."""

    def summed_ref(*a):
        return sum(ref(*r, *a[nb:]) for r in zip(*a[:nb], strict=True))

    return lambda *a: jnp.sum(fn(*a)), summed_ref


CASES = {
    "motion_time": (costs.motion_time, ref_motion_time,
                    lambda r, n: (r.normal(size=(n, 3)), r.uniform(0.5, 2.0, max(n - 1, 0)))),
    "energy": (costs.energy, ref_energy, lambda r, n: (r.normal(size=(n, 6)),)),
    "smoothness": (costs.smoothness, ref_smoothness, lambda r, n: (r.normal(size=(n, 3)),)),
    "safety": (costs.safety, ref_safety, path_args),
    "range_cost": (*sum_over(costs.range_cost, ref_range),
                   lambda r, n: (r.uniform(-1, 1, (n, 6)), -1.5 - r.random(6), 1.5 + r.random(6),
                                 0.5 + r.random(6))),
    "velocity_cost": (*sum_over(costs.velocity_cost, ref_normsq),
                      lambda r, n: (r.normal(size=(n, 6)), 1.0 + r.random(6))),
    "acceleration_cost": (*sum_over(costs.acceleration_cost, ref_normsq),
                          lambda r, n: (r.normal(size=(n, 6)), 1.0 + r.random())),
    "distance_cost": (costs.distance_cost,
                      lambda d, s, dl: sum(ref_distance(di, s, dl) for di in d),
                      lambda r, n: (r.uniform(0, 0.2, n), 0.05, 0.03)),
    "solution_entropy": (costs.solution_entropy, ref_entropy,
                         lambda r, n: (r.uniform(0, 3, n + 1), 0.5 + r.random())),
    "miego_objective": (costs.miego_objective,
                        lambda f, f5, w: float(np.dot(w[:4], f) - w[4] * f5),
                        lambda r, n: (r.random(4) * 3, r.random(), r.random(5))),
    "stability": (*sum_over(costs.stability, ref_stability, nb=4),
                  lambda r, n: (r.normal(size=(n, 6)), r.normal(size=(n, 6)),
                                1.0 + r.random(n), 2.0 + r.random(n))),
    "ea_reward": (costs.ea_reward, lambda r, s, a: r - a * s,
                  lambda r, n: (r.normal(), r.random(), r.random())),
}
PATH_CASES = ("motion_time", "energy", "smoothness", "safety")
PARAMS = [(c, n) for c in CASES for n in ((1, 2, 3, 6) if c in PATH_CASES else (4,))]
TOL = {"float32": dict(rtol=3e-5, atol=3e-6), "float64": dict(rtol=1e-11, atol=1e-12)}
SAFETY, PATH = jax.jit(costs.safety), jax.jit(costs.path_costs)
EDGE = ("motion_time", "energy", "smoothness", "range_cost", "distance_cost", "solution_entropy",
        "stability")
J = SimpleNamespace(**{name: jax.jit(getattr(costs, name)) for name in EDGE})
G = SimpleNamespace(**{name: jax.jit(jax.grad(getattr(costs, name))) for name in EDGE})
VALUE_AND_GRAD = {
    name: jax.jit(jax.value_and_grad(fn, argnums=tuple(range(len(make(np.random.default_rng(0),
                                                                       3))))))
    for name, (fn, _, make) in CASES.items()
}


@pytest.fixture(params=["float32", "float64"])
def dtype(request):
    if request.param == "float64":
        with jax.enable_x64(True):
            yield request.param
    else:
        yield request.param


def cast(args, dtype):
    return tuple(jnp.asarray(a, dtype) for a in args)


def fd_grad(ref, args, i, eps=1e-6):
    """Central finite differences of the float64 reference with respect to ``args[i]``."""
    base = np.asarray(args[i], np.float64)
    g = np.zeros_like(base)
    for idx in np.ndindex(base.shape):
        step = np.zeros_like(base)
        step[idx] = eps
        hi = list(args)
        hi[i] = base + step
        lo = list(args)
        lo[i] = base - step
        g[idx] = (ref(*hi) - ref(*lo)) / (2 * eps)
    return g


@pytest.mark.parametrize(("case", "n"), PARAMS)
def test_value_and_grad_match_reference(case, n, dtype):
    """Value against the reference; gradient against its central finite differences."""
    _, ref, make = CASES[case]
    args = make(np.random.default_rng(n), n)
    out, grads = VALUE_AND_GRAD[case](*cast(args, dtype))
    assert out.dtype == jnp.dtype(dtype) and out.shape == ()
    np.testing.assert_allclose(float(out), ref(*args), **TOL[dtype])
    tol = dict(rtol=2e-5, atol=1e-6) if dtype == "float64" else dict(rtol=2e-3, atol=2e-4)
    for i, g in enumerate(grads):
        assert g.dtype == jnp.dtype(dtype) and np.all(np.isfinite(g)), (case, i)
        np.testing.assert_allclose(g, fd_grad(ref, args, i), **tol, err_msg=f"{case} arg {i}")


@pytest.mark.parametrize("case", list(CASES))
def test_vmap_over_a_batch_matches_loop(case, dtype):
    fn, ref, make = CASES[case]
    rng = np.random.default_rng(3)
    batch = [make(rng, 5) for _ in range(3)]
    stacked = tuple(np.stack([np.asarray(b[i]) for b in batch]) for i in range(len(batch[0])))
    out = jax.jit(jax.vmap(fn))(*cast(stacked, dtype))
    np.testing.assert_allclose(out, [ref(*b) for b in batch], **TOL[dtype])


# --------------------------------------------------------------------------------------
# Edge cases


@pytest.mark.parametrize("n", [1, 2])
def test_empty_sums_are_zero(n, dtype):
    rng = np.random.default_rng(n)
    x, theta = cast((rng.normal(size=(n, 3)), rng.normal(size=(n, 6))), dtype)

    def f3(w):  # only C_r (w1) and C_d (w4) exist for one configuration, C_a (w3) needs three
        w = jnp.asarray(w, dtype)
        return float(SAFETY(theta, 0.1, jnp.ones((n,), dtype), -3, 3, 0.5, 1, 1, 0, 1, w))

    assert float(J.smoothness(x)) == 0.0 and f3([0, 0, 1, 0]) == 0.0
    assert f3([0, 1, 0, 0]) == (0.0 if n == 1 else ref_normsq((theta[1] - theta[0]) / 0.1, 1))
    if n == 1:
        assert float(J.motion_time(x, jnp.ones((0,), dtype))) == 0.0
        assert float(J.energy(theta)) == 0.0


def test_joints_at_limits_give_one_per_joint_and_finite_grad(dtype):
    lower, upper = -jnp.arange(1, 7, dtype=dtype), jnp.arange(1, 7, dtype=dtype)
    theta = jnp.where(jnp.arange(6) % 2 == 0, upper, lower)
    np.testing.assert_allclose(J.range_cost(theta, lower, upper, 0.1), 6.0, rtol=1e-6)
    mid = J.range_cost(jnp.zeros(6, dtype), lower, upper, 0.1)
    assert float(mid) < 1e-20
    assert np.all(np.isfinite(G.range_cost(theta, lower, upper, 0.1)))


def test_range_cost_far_outside_limits_is_finite_and_continuous(dtype):
    far = jnp.full((6,), 1e3, dtype)
    assert np.isfinite(float(J.range_cost(far, -1.0, 1.0, 0.01)))
    assert np.all(np.isfinite(G.range_cost(far, -1.0, 1.0, 0.01)))
    # exponent (t - 1)(t + 1) crosses EXP_CAP at t = sqrt(31): value and slope continuous
    one_joint = jax.jit(lambda t: J.range_cost(jnp.zeros(6, dtype).at[0].set(t), -1, 1, 1))
    slope = jax.jit(jax.grad(one_joint))
    t_cap, eps = math.sqrt(costs.EXP_CAP + 1.0), 1e-5
    lo, hi = (jnp.asarray(t, dtype) for t in (t_cap - eps, t_cap + eps))
    assert abs(float(one_joint(hi) - one_joint(lo))) < 2 * float(slope(lo)) * 2 * eps
    np.testing.assert_allclose(slope(hi), slope(lo), rtol=1e-3)


def test_distance_at_safe_distance_is_half(dtype):
    d = jnp.asarray(0.05, dtype)
    assert float(J.distance_cost(d, 0.05, 0.01)) == 0.5
    np.testing.assert_allclose(J.distance_cost(jnp.full((3,), d), 0.05, 0.01), 1.5)
    extreme = jnp.asarray([-1e30, 1e30], dtype)
    np.testing.assert_allclose(J.distance_cost(extreme, 0.05, 1e-3), 1.0)


@pytest.mark.parametrize("m", [1, 2, 7])
def test_identical_candidates_have_entropy_log_m(m, dtype):
    for value in (0.0, 3.5, -1e30, 1e30):
        h = J.solution_entropy(jnp.full((m,), value, dtype), temperature=0.7)
        np.testing.assert_allclose(h, math.log(m), rtol=1e-6, atol=1e-7)


def test_extreme_objective_values_do_not_overflow(dtype):
    big = float(jnp.finfo(dtype).max) / 2
    for f, expected in (([-big, big, 0.0], 0.0), ([0.0, 1e30, 1e30], 0.0),
                        ([1.0, np.inf, 1.0], math.log(2))):
        f = jnp.asarray(f, dtype)
        np.testing.assert_allclose(J.solution_entropy(f), expected, atol=1e-6)
        assert np.all(np.isfinite(G.solution_entropy(f)))
    tiny_t = J.solution_entropy(jnp.asarray([0.0, 1.0], dtype), temperature=1e-30)
    assert float(tiny_t) == 0.0


def test_zero_steps_have_finite_subgradients(dtype):
    x = jnp.zeros((3, 3), dtype).at[2, 0].set(0.5)  # first step has zero length
    g = G.motion_time(x, jnp.asarray(2.0, dtype))
    np.testing.assert_allclose(g, [[0, 0, 0], [-0.5, 0, 0], [0.5, 0, 0]])
    theta = jnp.zeros((2, 6), dtype).at[1, 0].set(0.3)  # joints 1..5 do not move
    expected = np.zeros((2, 6))
    expected[:, 0] = [-1.0, 1.0]
    np.testing.assert_allclose(G.energy(theta), expected)
    same = jnp.ones(6, dtype)
    assert np.all(G.stability(same, same, 10.0, 0.1) == 0.0)


# --------------------------------------------------------------------------------------
# Pytrees and the per-step form


def small_path(rng, n, dtype):
    theta, dt, d_min, lower, upper, sigma, vmax, amax, d_safe, delta, w = path_args(rng, n)
    params = costs.SafetyParams(*cast((lower, upper, vmax, amax, sigma, d_safe, delta, w), dtype))
    x, v = cast((rng.normal(size=(n, 3)), rng.uniform(0.5, 2.0, n - 1)), dtype)
    return x, v, *cast((theta, dt, d_min), dtype), params


def test_path_costs_and_weights_pytrees(dtype):
    x, v, theta, dt, d_min, params = small_path(np.random.default_rng(5), 6, dtype)
    f = PATH(x, v, theta, dt, d_min, params)
    np.testing.assert_allclose(f.as_array(), [
        ref_motion_time(np.asarray(x), np.asarray(v)), ref_energy(np.asarray(theta)),
        ref_safety(*(np.asarray(a) for a in (theta, dt, d_min, params.lower, params.upper,
                                             params.sigma, params.vmax, params.amax,
                                             params.d_safe, params.delta, params.w))),
        ref_smoothness(np.asarray(x))], **TOL[dtype])
    w = costs.CostWeights(time=2.0, energy=0.5, safety=3.0, smoothness=0.1, entropy=0.25)
    expected = float(np.dot(w.as_array()[:4], f.as_array()))
    np.testing.assert_allclose(f.total(w), expected, rtol=1e-5)
    np.testing.assert_allclose(costs.miego_objective(f, 0.4, w), expected - 0.1, rtol=1e-5)
    two = jnp.stack([f.as_array(), 2 * f.as_array()])  # (m, 4) candidates, one shared f5
    np.testing.assert_allclose(costs.miego_objective(two, 0.4, w),
                               [expected - 0.1, 2 * expected - 0.1], rtol=1e-5)
    batch_w = jax.tree.map(lambda a: jnp.asarray([a, 2 * a], dtype), w)
    out = jax.vmap(costs.miego_objective, in_axes=(None, None, 0))(f, 0.4, batch_w)
    np.testing.assert_allclose(out, [expected - 0.1, 2 * (expected - 0.1)], rtol=1e-5)


def scan_increments(x, v, theta, dt, d_min, params):
    """Append every point of a path to an empty carry; return the stacked increments."""

    def body(carry, inp):
        return costs.step_costs(carry, inp[0], inp[1], inp[2], dt, inp[3], params)

    v_in = jnp.concatenate([jnp.zeros((1,), v.dtype), v])  # speed of the step into point i
    carry = costs.empty_carry(x.shape[1], x.dtype)
    return jax.lax.scan(body, carry, (x, theta, v_in, d_min))[1]


SCAN = jax.jit(scan_increments)


@pytest.mark.parametrize("n", [1, 2, 3, 8])
def test_step_increments_sum_to_path_cost(n, dtype):
    path = small_path(np.random.default_rng(n), n, dtype)
    incs = SCAN(*path)
    total = costs.PathCosts(*(jnp.sum(a) for a in incs))
    np.testing.assert_allclose(total.as_array(), PATH(*path).as_array(),
                               **TOL[dtype])
    # each increment is the change of the (reference) path cost when the point is appended
    x, v, theta, dt, d_min = (np.asarray(a, np.float64) for a in path[:5])
    p = [np.asarray(a, np.float64) for a in (path[5].lower, path[5].upper, path[5].sigma,
                                             path[5].vmax, path[5].amax, path[5].d_safe,
                                             path[5].delta, path[5].w)]
    prefix = [[ref_motion_time(x[:k], v[: k - 1]), ref_energy(theta[:k]),
               ref_safety(theta[:k], dt, d_min[:k], *p), ref_smoothness(x[:k])]
              for k in range(1, n + 1)]
    np.testing.assert_allclose(incs.as_array(), np.diff(prefix, axis=0, prepend=0.0),
                               rtol=1e-4 if dtype == "float32" else 1e-9, atol=1e-5)


def test_step_costs_vmaps_over_envs_and_has_finite_grad(dtype):
    rng = np.random.default_rng(9)
    paths = [small_path(rng, 4, dtype) for _ in range(3)]
    batched = jax.tree.map(lambda *a: jnp.stack(a), *paths)
    incs = jax.jit(jax.vmap(scan_increments))(*batched)
    for b, path in enumerate(paths):
        np.testing.assert_allclose(incs.as_array()[b], SCAN(*path).as_array(), **TOL[dtype])
    g = jax.jit(jax.grad(lambda t: jnp.sum(scan_increments(*paths[0][:2], t, *paths[0][3:])
                                           .as_array())))(paths[0][2])
    assert g.shape == (4, 6) and np.all(np.isfinite(g))
