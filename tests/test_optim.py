"""K-FAC (textile_mjx.optim) against independent dense float64 references.

References are built from brax's own networks and distributions (flax autodiff for per-example
gradients, Gauss-Hermite quadrature over brax's ``log_prob`` for the output Fisher) and numpy
Kronecker products, never from the functions under test.
"""

import functools
import importlib
import re

import jax
import jax.numpy as jnp
import numpy as np
import optax
import pytest
from brax.training import distribution, networks
from brax.training.agents.ppo import losses as ppo_losses
from brax.training.agents.ppo import networks as ppo_networks
from brax.training.agents.sac import networks as sac_networks
from flax import linen

from textile_mjx import optim
from textile_mjx.agents.networks import LogStdTanhDistribution

# the module (the package's `optim.kfac` is the function of the same name)
kfac_module = importlib.import_module("textile_mjx.optim.kfac")
# one object per sample loss and network, so that jitted functions are compiled once per shape
TANH = optim.tanh_normal_sample_loss()
TANH_EXACT = optim.tanh_normal_sample_loss(exact=True)
REG = optim.gaussian_regression_sample_loss()
REG_EXACT = optim.gaussian_regression_sample_loss(exact=True)
POLICY = ppo_networks.make_ppo_networks(4, 2, policy_hidden_layer_sizes=(5, 3),
                                        activation=linen.swish)
policy_init = jax.jit(POLICY.policy_network.init)


@pytest.fixture
def x64():
    with jax.enable_x64(True):
        yield


# jitted factors (op by op they would be slow), compiled once per shape and sample loss
factors_of = jax.jit(optim.mlp_kfac_factors, static_argnums=(2, 3),
                     static_argnames=("activate_final",))


def run(opt, grads, params, factors, state=None):
    """One ``opt.update`` (from a fresh state unless given), op by op: the op compilations
    are shared between optimisers of different settings, a jitted update would not be."""
    state = opt.init(params) if state is None else state
    return opt.update(grads, state, params, kfac_factors=factors)


def finite(tree):
    return all(np.isfinite(np.asarray(a)).all() for a in jax.tree.leaves(tree))


def f64(tree):
    return jax.tree.map(lambda a: jnp.asarray(a, jnp.float64), tree)


def stacked(layer):
    """[kernel; bias] of a dense layer, as numpy (d_in + 1, d_out)."""
    return np.concatenate([np.asarray(layer["kernel"]), np.asarray(layer["bias"])[None]], 0)


def layer_paths(params, marker="kernel"):
    """Paths of the dense-layer dicts of a brax params pytree (or factor pytree), sorted."""
    out = []

    def walk(node, path):
        if not isinstance(node, dict):
            return
        if marker in node:
            out.append(path)
            return
        for k in sorted(node):
            walk(node[k], (*path, k))

    walk(params, ())
    return out


def get(tree, path):
    for k in path:
        tree = tree[k]
    return tree


def np_damped(a, g, damping, damping_type):
    """Damped Kronecker block in float64: (A + π√λ I) ⊗ (G + √λ/π I), or A ⊗ G + λ I."""
    a, g = np.asarray(a, np.float64), np.asarray(g, np.float64)
    if damping_type == "exact":
        return np.kron(a, g) + damping * np.eye(a.shape[0] * g.shape[0])
    ta, tg = np.trace(a) / a.shape[0], np.trace(g) / g.shape[0]
    pi = np.sqrt(ta / tg) if ta > 0 and tg > 0 else 1.0
    gamma = np.sqrt(damping)
    return np.kron(a + pi * gamma * np.eye(a.shape[0]), g + gamma / pi * np.eye(g.shape[0]))


def np_block_diag(blocks):
    n = sum(b.shape[0] for b in blocks)
    out, i = np.zeros((n, n)), 0
    for b in blocks:
        out[i:i + b.shape[0], i:i + b.shape[0]] = b
        i += b.shape[0]
    return out


def reference_step(params, grads, factors, damping, damping_type):
    """F̂⁻¹ g with F̂ the dense block-diagonal of damped Kronecker blocks (row-major vec(W))."""
    paths = layer_paths(params)
    fhat = np_block_diag([np_damped(get(factors, p)["A"], get(factors, p)["G"], damping,
                                    damping_type) for p in paths])
    g = np.concatenate([stacked(get(grads, p)).ravel() for p in paths])
    return np.linalg.solve(fhat, g), g, fhat


def flat_update(updates, params):
    return np.concatenate([stacked(get(updates, p)).ravel() for p in layer_paths(params)])


def rel(a, b):
    return float(np.linalg.norm(np.asarray(a) - np.asarray(b)) / np.linalg.norm(np.asarray(b)))


def random_factors(key, params, scale=1.0):
    """Random SPD factors with a layer-level pytree mirroring ``params``."""
    out = {}
    for i, p in enumerate(layer_paths(params)):
        d_in, d_out = get(params, p)["kernel"].shape
        ka, kg = jax.random.split(jax.random.fold_in(key, i))
        ma = jax.random.normal(ka, (d_in + 1, d_in + 3))
        mg = jax.random.normal(kg, (d_out, d_out + 2))
        node = out
        for k in p[:-1]:
            node = node.setdefault(k, {})
        node[p[-1]] = {"A": scale * ma @ ma.T / (d_in + 3), "G": scale * mg @ mg.T / (d_out + 2)}
    return out


def random_like(key, tree, scale=1.0):
    leaves, treedef = jax.tree.flatten(tree)
    keys = jax.random.split(key, len(leaves))
    return treedef.unflatten(
        [scale * jax.random.normal(k, x.shape, x.dtype) for k, x in zip(keys, leaves, strict=True)])


# ---------------------------------------------------------------------------------------------
# dense Fisher of one brax dense layer


@functools.cache
def single_layer_fns(d_in, d_out):
    """Jitted (init, apply, Jacobian of the output w.r.t. row-major vec([kernel; bias]))."""
    mlp = networks.MLP(layer_sizes=[d_out])

    def jac(wflat, x):
        def out_of(wflat):
            w = wflat.reshape(d_in + 1, d_out)
            return mlp.apply({"params": {"hidden_0": {"kernel": w[:-1], "bias": w[-1]}}}, x)

        return jax.jacobian(out_of)(wflat)

    return jax.jit(mlp.init), jax.jit(mlp.apply), jax.jit(jac)


def single_layer(key, d_in, d_out):
    init, apply, _ = single_layer_fns(d_in, d_out)
    return apply, f64(init(key, jnp.zeros((1, d_in))))


def dense_fisher_single_layer(params, x, output_fisher):
    """mean_n J_nᵀ F_out(o_n) J_n over vec(W) in row-major order, J_n = do_n/dvec(W)."""
    layer = params["params"]["hidden_0"]
    _, apply, jac_fn = single_layer_fns(*layer["kernel"].shape)
    jac = np.asarray(jac_fn(jnp.asarray(stacked(layer)).ravel(), x))  # (N, d_out, P)
    fo = output_fisher(np.asarray(apply(params, x)))  # (N, d_out, d_out)
    return np.einsum("nop,noq,nqr->pr", jac, fo, jac) / x.shape[0]


def tanh_normal_output_fisher(out, nodes=6):
    """E_u[∇_o log p ∇_o log pᵀ] per example by Gauss-Hermite quadrature of brax's log_prob.

    u is the pre-tanh action; brax's ``NormalTanhDistribution.log_prob`` includes the tanh
    log-det term.  The score is polynomial of degree <= 2 in the standard normal z, so the
    quadrature with 6 nodes per axis is exact.
    """
    return np.asarray(_tanh_normal_output_fisher(jnp.asarray(out), nodes))


@functools.partial(jax.jit, static_argnums=1)
def _tanh_normal_output_fisher(out, nodes):
    m = out.shape[-1] // 2
    dist = distribution.NormalTanhDistribution(event_size=m)
    z1, w1 = np.polynomial.hermite_e.hermegauss(nodes)
    w1 = w1 / np.sqrt(2 * np.pi)
    grid = np.stack(np.meshgrid(*([z1] * m), indexing="ij"), -1).reshape(-1, m)
    wts = np.prod(np.stack(np.meshgrid(*([w1] * m), indexing="ij"), -1).reshape(-1, m), -1)

    def fisher_one(o):
        loc = o[:m]
        scale = jax.nn.softplus(o[m:]) + 0.001

        def score(z):
            u = jax.lax.stop_gradient(loc + scale * z)
            return jax.grad(lambda oo: dist.log_prob(oo, u))(o)

        s = jax.vmap(score)(jnp.asarray(grid))  # (Q, 2m)
        return jnp.einsum("q,qi,qj->ij", jnp.asarray(wts), s, s)

    return jax.vmap(fisher_one)(out)


def kfac_step(params, grads, factors, damping, damping_type):
    tx = optim.scale_by_kfac(damping, ema_decay=0.0, inverse_update_period=1,
                             damping_type=damping_type)
    upd, _ = run(tx, grads, params, factors)
    return flat_update(upd, params)


def test_single_layer_linear_gaussian_step_is_natural_gradient(x64):
    """One dense layer, unit-variance Gaussian output y ~ N(W̄ᵀā, I), distinct random inputs.

    The per-example gradient is ā ⊗ (o - y) and o - y ~ N(0, I) does not depend on ā, so the
    Fisher E[āāᵀ ⊗ ggᵀ] = E[āāᵀ] ⊗ I = A ⊗ G exactly; with the exact expectation for G
    (``exact=True``) the K-FAC step is F⁻¹g.  The dense F is built from flax Jacobians.
    """
    k = jax.random.split(jax.random.PRNGKey(0), 3)
    apply, params = single_layer(k[0], 3, 4)
    x = jax.random.normal(k[1], (30, 3))
    fisher = dense_fisher_single_layer(params, x, lambda o: np.broadcast_to(
        np.eye(o.shape[-1]), (*o.shape, o.shape[-1])))
    factors = factors_of(params, x, linen.relu, REG_EXACT, k[2])
    grads = random_like(k[2], params)
    g = flat_update(grads, params)
    for damping_type in ("exact", "pi"):
        step = kfac_step(params, grads, factors, 1e-10, damping_type)
        assert rel(step, np.linalg.solve(fisher, g)) < 1e-4
    step = kfac_step(params, grads, factors, 1e-2, "exact")
    assert rel(step, np.linalg.solve(fisher + 1e-2 * np.eye(len(g)), g)) < 1e-10


def tanh_policy_layer(key, scale_kernel_zero):
    _, params = single_layer(key, 3, 4)  # 2 actions: concat(loc, raw_scale)
    layer = dict(params["params"]["hidden_0"])
    kb = jax.random.split(key)[1]
    layer["bias"] = jax.random.normal(kb, (4,))
    if scale_kernel_zero:
        layer["kernel"] = layer["kernel"].at[:, 2:].set(0.0)
    return {"params": {"hidden_0": layer}}


def test_single_layer_tanh_normal_step_is_natural_gradient(x64):
    """One dense layer with brax's tanh-normal head (learned scale), distinct inputs.

    The raw_scale columns of the kernel are zero, so the scale (from the bias) is the same for
    every input; the output Fisher of N(loc, scale²) (1/scale² for loc, independent of loc)
    is then the same for every example, the output gradient g does not depend on ā, and
    F = E[āāᵀ] ⊗ F_out exactly.  F_out comes from quadrature over brax's log_prob.
    """
    k = jax.random.split(jax.random.PRNGKey(1), 3)
    params = tanh_policy_layer(k[0], scale_kernel_zero=True)
    x = jax.random.normal(k[1], (30, 3))
    fisher = dense_fisher_single_layer(params, x, tanh_normal_output_fisher)
    factors = factors_of(params, x, linen.swish, TANH_EXACT, k[2])
    grads = random_like(k[2], params)
    g = flat_update(grads, params)
    step = kfac_step(params, grads, factors, 1e-10, "exact")
    assert rel(step, np.linalg.solve(fisher, g)) < 1e-4


def test_single_layer_kfac_is_approximate_when_the_output_fisher_varies(x64):
    """Negative control: with input-dependent scale the same comparison must fail."""
    k = jax.random.split(jax.random.PRNGKey(1), 3)
    params = tanh_policy_layer(k[0], scale_kernel_zero=False)
    x = 2.0 * jax.random.normal(k[1], (30, 3))
    fisher = dense_fisher_single_layer(params, x, tanh_normal_output_fisher)
    factors = factors_of(params, x, linen.swish, TANH_EXACT, k[2])
    grads = random_like(k[2], params)
    step = kfac_step(params, grads, factors, 1e-10, "exact")
    assert rel(step, np.linalg.solve(fisher, flat_update(grads, params))) > 1e-2


def test_sampled_output_fisher_matches_exact_expectation(x64):
    """Monte-Carlo G (targets drawn from the model) converges to the exact-expectation G."""
    k = jax.random.split(jax.random.PRNGKey(2), 3)
    params = tanh_policy_layer(k[0], scale_kernel_zero=False)
    x = jax.random.normal(k[1], (8, 3))
    exact = factors_of(params, x, linen.swish, TANH_EXACT, k[2])
    sampled = jax.jit(jax.vmap(lambda key: optim.mlp_kfac_factors(
        params, x, linen.swish, optim.tanh_normal_sample_loss(num_samples=2), key)))
    mc = jax.tree.map(lambda a: a.mean(0), sampled(jax.random.split(k[2], 2000)))
    g_exact, g_mc = (f["params"]["hidden_0"]["G"] for f in (exact, mc))
    assert rel(g_mc, g_exact) < 0.05
    np.testing.assert_allclose(mc["params"]["hidden_0"]["A"], exact["params"]["hidden_0"]["A"])


# ---------------------------------------------------------------------------------------------
# factors of brax networks against per-example autodiff through the brax modules


def _ppo_policy():
    return (POLICY.policy_network.init, linen.swish,
            lambda p, x: POLICY.policy_network.apply(None, p, x), TANH, 4, False)


def _ppo_value():
    nets = ppo_networks.make_ppo_networks(5, 2, value_hidden_layer_sizes=(6,),
                                          activation=linen.swish)
    return (nets.value_network.init, linen.swish,
            lambda p, x: nets.value_network.apply(None, p, x)[:, None], REG, 5, False)


def _sac_q():
    # swish, not brax's default relu: a dead relu layer (g = 0) would hide ā from the reference
    nets = sac_networks.make_sac_networks(3, 2, hidden_layer_sizes=(5, 4), activation=linen.swish)
    return (nets.q_network.init, linen.swish,
            lambda p, x: nets.q_network.apply(None, p, x[:, :3], x[:, 3:]), REG, 5, False)


def _layer_norm_mlp():
    mlp = networks.MLP(layer_sizes=[6, 5, 4], activation=linen.tanh, layer_norm=True,
                       activate_final=True)
    return (lambda k: mlp.init(k, jnp.zeros((1, 5))), linen.tanh, mlp.apply, TANH_EXACT, 5,
            True)


NETWORKS = {"ppo_policy": _ppo_policy, "ppo_value": _ppo_value, "sac_twin_q": _sac_q,
            "layer_norm_activate_final": _layer_norm_mlp}


@pytest.mark.parametrize("name", sorted(NETWORKS))
def test_factors_match_per_example_gradients_of_brax_networks(x64, name):
    """A = mean ā āᵀ, G = mean g gᵀ with g, ā read off flax per-example gradients.

    For each example, d(loss)/d(bias) = g and d(loss)/d(kernel) = a gᵀ, so a = (a gᵀ) g / |g|².
    The sample loss and key are the same on both sides, so the drawn targets coincide.
    """
    init, act, apply, sample_loss, d_x, activate_final = NETWORKS[name]()
    x = jax.random.normal(jax.random.PRNGKey(4), (7, d_x))
    key = jax.random.PRNGKey(5)

    def losses(p):
        out = sample_loss(apply(p, x), key)
        return out.reshape(out.shape[0], -1)  # (N, K)

    @jax.jit  # one compilation for everything
    def compute(init_key):
        params = f64(init(init_key))
        return (params, optim.mlp_forward(params, x, act, activate_final=activate_final),
                apply(params, x),
                optim.mlp_kfac_factors(params, x, act, sample_loss, key,
                                       activate_final=activate_final),
                jax.jacrev(losses)(params))  # leaves (N, K, *param_shape)

    params, out, out_ref, factors, per_example = compute(jax.random.PRNGKey(3))
    np.testing.assert_allclose(out, out_ref, rtol=1e-10, atol=1e-12)
    paths = layer_paths(params)
    assert len(paths) >= 2 and layer_paths(factors, marker="A") == paths
    for p in paths:
        gb = np.asarray(get(per_example, p)["bias"])  # (N, K, d_out)
        gk = np.asarray(get(per_example, p)["kernel"])  # (N, K, d_in, d_out)
        n, k = gb.shape[:2]
        g = gb.reshape(n * k, -1)
        gk = gk.reshape(n * k, *gk.shape[2:])
        g_ref = g.T @ g / (n * k)
        a = np.einsum("mio,mo->mi", gk, g) / np.sum(g**2, -1)[:, None]
        np.testing.assert_allclose(np.einsum("mi,mo->mio", a, g), gk, atol=1e-10)  # rank one
        a_bar = np.concatenate([a, np.ones((n * k, 1))], -1)[::k]  # one row per example
        a_ref = a_bar.T @ a_bar / n
        fac = get(factors, p)
        np.testing.assert_allclose(fac["G"], g_ref, rtol=1e-8, atol=1e-12)
        np.testing.assert_allclose(fac["A"], a_ref, rtol=1e-8, atol=1e-12)


# ---------------------------------------------------------------------------------------------
# preconditioner against the dense block-diagonal reference


@functools.cache
def _policy_setup(dtype="float64"):
    """A brax PPO policy (4 obs, hidden (5, 3), 2 tanh-normal actions), its factors on 16
    observations and a random gradient (shared, read-only)."""
    k = jax.random.split(jax.random.PRNGKey(0), 4)
    with jax.enable_x64(True):
        params = f64(policy_init(k[0]))
    with jax.enable_x64(dtype == "float64"):
        params = jax.tree.map(lambda a: jnp.asarray(a, dtype), params)
        x = jax.random.normal(k[1], (16, 4), dtype)
        factors = factors_of(params, x, linen.swish, TANH, k[2])
        grads = random_like(k[3], params)
    return params, factors, grads


@pytest.mark.parametrize("damping_type", ["pi", "exact"])
def test_three_layer_step_equals_dense_block_diagonal_solve(x64, damping_type):
    params, factors, grads = _policy_setup()
    lr, damping = 0.3, 1e-2
    opt = optim.kfac(lr, damping=damping, damping_type=damping_type)
    upd, _ = run(opt, grads, params, factors)
    ref, _, _ = reference_step(params, grads, factors, damping, damping_type)
    assert len(layer_paths(params)) == 3
    assert rel(flat_update(upd, params), -lr * ref) < 1e-5


def test_ema_of_factors(x64):
    params, _, grads = _policy_setup()
    f1 = random_factors(jax.random.PRNGKey(10), params)
    f2 = random_factors(jax.random.PRNGKey(11), params)
    tx = optim.scale_by_kfac(1e-2, ema_decay=0.9, inverse_update_period=1)
    state = jax.jit(tx.init)(params)
    _, state = run(tx, grads, params, f1, state)
    np.testing.assert_allclose(state.factors["params"]["hidden_1"]["A"],
                               f1["params"]["hidden_1"]["A"], rtol=1e-12)  # first: as is
    upd, state = run(tx, grads, params, f2, state)
    ema = jax.tree.map(lambda a, b: 0.9 * a + 0.1 * b, f1, f2)
    for p in layer_paths(params):
        for name in ("A", "G"):
            np.testing.assert_allclose(get(state.factors, p)[name], get(ema, p)[name],
                                       rtol=1e-12)
    ref, _, _ = reference_step(params, grads, ema, 1e-2, "pi")
    assert rel(flat_update(upd, params), ref) < 1e-8
    assert int(state.count) == 2


def test_inverse_is_stale_between_updates(x64):
    """inverse_update_period=3: updates 1 and 2 reuse the decomposition of update 0."""
    params, _, grads = _policy_setup()
    fs = [random_factors(jax.random.PRNGKey(20 + i), params) for i in range(4)]
    tx = optim.scale_by_kfac(1e-2, ema_decay=0.0, inverse_update_period=3)
    state = jax.jit(tx.init)(params)
    steps = []
    for f in fs:
        upd, state = run(tx, grads, params, f, state)
        steps.append(flat_update(upd, params))
    refs = [reference_step(params, grads, f, 1e-2, "pi")[0] for f in fs]
    for i, j in [(0, 0), (1, 0), (2, 0), (3, 3)]:
        assert rel(steps[i], refs[j]) < 1e-8, (i, j)
    for i in (1, 2):
        assert rel(steps[i], refs[i]) > 1e-3  # not the fresh factors
    # the averaged factors themselves are current even while the decomposition is stale
    np.testing.assert_allclose(state.factors["params"]["hidden_0"]["G"],
                               fs[3]["params"]["hidden_0"]["G"], rtol=1e-12)


def test_damping_scales_down_step_and_zero_factors_give_gradient_over_damping(x64):
    params, factors, grads = _policy_setup()
    g = flat_update(grads, params)
    small = kfac_step(params, grads, factors, 1e-3, "pi")
    large = kfac_step(params, grads, factors, 1e1, "pi")
    assert np.linalg.norm(large) < np.linalg.norm(small)
    zero = jax.tree.map(jnp.zeros_like, factors)
    for damping_type in ("pi", "exact"):
        step = kfac_step(params, grads, zero, 0.5, damping_type)
        np.testing.assert_allclose(step, g / 0.5, rtol=1e-10)



# ---------------------------------------------------------------------------------------------
# damping_type='pi': the Cholesky inverses against numpy eigendecompositions


def np_psd(rng, d, spectrum):
    """A random symmetric positive semi-definite d x d matrix (float64) of a named spectrum."""
    q, _ = np.linalg.qr(rng.standard_normal((d, d)))
    s = {"spread": rng.uniform(0.5, 2.0, d),
         "wide": np.logspace(-12, 1, d),  # condition number 1e13
         "rank_deficient": np.concatenate([np.zeros(d // 3), rng.uniform(0.1, 3.0, d - d // 3)]),
         }[spectrum]
    return (q * s) @ q.T


def np_pi_step(a, g, w, damping):
    """The factored-damping step in float64 by numpy eigendecompositions of A and G:
    Q_A (Q_Aᵀ W Q_G / ((s_A + π√λ)(s_G + √λ/π)ᵀ)) Q_Gᵀ, eigenvalues clamped at 0,
    π = sqrt((tr A / dim A) / (tr G / dim G))."""
    s_a, q_a = np.linalg.eigh(a)
    s_g, q_g = np.linalg.eigh(g)
    pi = np.sqrt((np.trace(a) / a.shape[0]) / (np.trace(g) / g.shape[0]))
    gamma = np.sqrt(damping)
    denom = np.outer(np.maximum(s_a, 0) + pi * gamma, np.maximum(s_g, 0) + gamma / pi)
    return q_a @ ((q_a.T @ w @ q_g) / denom) @ q_g.T


def one_layer_problem(rng, d_in, d_out, spectrum, dtype):
    """(W, A, G) of one dense layer in ``dtype``, as float64 numpy (G on another scale)."""
    w = rng.standard_normal((d_in + 1, d_out))
    a, g = np_psd(rng, d_in + 1, spectrum), 0.01 * np_psd(rng, d_out, spectrum)
    return tuple(np.asarray(np.asarray(m, dtype), np.float64) for m in (w, a, g))


def one_layer_trees(w, a, g, dtype):
    layer = {"kernel": jnp.asarray(w[:-1], dtype), "bias": jnp.asarray(w[-1], dtype)}
    return ({"params": {"hidden_0": layer}},
            {"params": {"hidden_0": {"A": jnp.asarray(a, dtype), "G": jnp.asarray(g, dtype)}}})


@functools.cache
def pi_update(damping, period=1):
    tx = optim.scale_by_kfac(damping, ema_decay=0.0, inverse_update_period=period)
    return tx, jax.jit(tx.update)


def pi_step(w, a, g, damping, dtype):
    """scale_by_kfac's step (float64 numpy) and state for one layer, from a fresh state."""
    params, factors = one_layer_trees(w, a, g, dtype)
    tx, update = pi_update(damping)
    upd, state = update(params, tx.init(params), kfac_factors=factors)
    return stacked(upd["params"]["hidden_0"]).astype(np.float64), state


@pytest.mark.parametrize("dtype", ["float64", "float32"])
@pytest.mark.parametrize("spectrum", ["spread", "wide", "rank_deficient"])
@pytest.mark.parametrize("sizes", [(5, 4), (256, 256)])
def test_pi_step_equals_the_eigendecomposition_formula(dtype, spectrum, sizes):
    """The Cholesky inverses of ``damping_type='pi'`` give the step of the eigendecomposition
    formula (numpy, float64) to 1e-10 in float64 and 1e-4 in float32; on the small layer also
    the explicit Kronecker solve, and Ainv (A + π√λ I) = I."""
    rng = np.random.default_rng([sizes[0], len(spectrum), len(dtype)])
    tol = 1e-10 if dtype == "float64" else 1e-4
    with jax.enable_x64(dtype == "float64"):
        for damping in (1e-2, 1e-6):
            w, a, g = one_layer_problem(rng, *sizes, spectrum, dtype)
            got, state = pi_step(w, a, g, damping, dtype)
            assert rel(got, np_pi_step(a, g, w, damping)) < tol, damping
            if sizes[0] < 10:
                kron = np.linalg.solve(np_damped(a, g, damping, "pi"), w.ravel())
                assert rel(got.ravel(), kron) < tol, damping
            inv = state.inverses["params"]["hidden_0"]
            assert set(inv) == {"Ainv", "Ginv"}
            pi = np.sqrt((np.trace(a) / a.shape[0]) / (np.trace(g) / g.shape[0]))
            damped = a + pi * np.sqrt(damping) * np.eye(a.shape[0])
            eye = np.asarray(inv["Ainv"], np.float64) @ damped
            assert np.abs(eye - np.eye(a.shape[0])).max() < (1e-9 if dtype == "float64" else 1e-2)


def test_pi_inverse_of_an_indefinite_factor_is_the_clamped_eigendecomposition(x64):
    """A factor with an eigenvalue below -π√λ (rounding error beyond the damping) has no
    Cholesky factor: its inverse is Q diag(1 / (max(s, 0) + π√λ)) Qᵀ, as the formula's;
    vmapped, only that member takes it and the others keep their Cholesky inverses."""
    rng = np.random.default_rng(7)
    problems = [one_layer_problem(rng, 5, 4, "spread", "float64") for _ in range(3)]
    w, a, g = problems[1]
    v = rng.standard_normal(a.shape[0])
    a = a - 3.0 * np.outer(v, v) / (v @ v)  # one eigenvalue near -2
    assert np.linalg.eigvalsh(a)[0] < -1.0
    problems[1] = (w, a, g)
    damping = 1e-2
    got, _ = pi_step(w, a, g, damping, "float64")
    assert rel(got, np_pi_step(a, g, w, damping)) < 1e-10
    trees = [one_layer_trees(*p, "float64") for p in problems]
    params, factors = (jax.tree.map(lambda *x: jnp.stack(x), *[t[i] for t in trees])
                       for i in (0, 1))
    tx, update = pi_update(damping)
    upd, _ = jax.jit(jax.vmap(lambda p, s, f: update(p, s, kfac_factors=f)))(
        params, jax.vmap(tx.init)(params), factors)
    for i, (w, a, g) in enumerate(problems):
        step = stacked(jax.tree.map(lambda x, i=i: x[i], upd["params"]["hidden_0"]))
        assert rel(step, np_pi_step(a, g, w, damping)) < 1e-10, i


def test_per_child_gives_each_network_its_own_kl_ball(x64):
    """``optim.per_child(kfac)`` on PPO's params: each network's update is K-FAC on that
    network alone, and each lies on its own KL ball (not one ball shared with the critic,
    whose large regression gradient would otherwise take most of it)."""
    params, factors, grads = _policy_setup()
    k = jax.random.split(jax.random.PRNGKey(6), 3)
    value = ppo_networks.make_ppo_networks(4, 2, value_hidden_layer_sizes=(6, 5),
                                           activation=linen.swish).value_network
    v_params = f64(value.init(k[0]))
    v_factors = factors_of(v_params, jax.random.normal(k[1], (16, 4)), linen.swish, REG, k[2])
    v_grads = random_like(k[2], v_params, scale=30.0)
    ppo_p = ppo_losses.PPONetworkParams(policy=params, value=v_params)
    ppo_f = ppo_losses.PPONetworkParams(policy=factors, value=v_factors)
    ppo_g = ppo_losses.PPONetworkParams(policy=grads, value=v_grads)
    delta = 1e-3
    opt = optim.kfac(0.1, damping=1e-2, kl_clip=delta)
    split = optim.per_child(opt)
    state = split.init(ppo_p)
    assert len(state) == 2
    upd, state = split.update(ppo_g, state, ppo_p, kfac_factors=ppo_f)
    assert isinstance(upd, ppo_losses.PPONetworkParams)
    for u, g, p, f in ((upd.policy, grads, params, factors),
                       (upd.value, v_grads, v_params, v_factors)):
        alone, _ = run(opt, g, p, f)
        for a, b in zip(jax.tree.leaves(u), jax.tree.leaves(alone), strict=True):
            np.testing.assert_allclose(a, b, rtol=1e-12)
        d = flat_update(u, p)
        fhat = np_block_diag([np_damped(get(f, q)["A"], get(f, q)["G"], 1e-2, "pi")
                              for q in layer_paths(p)])
        assert abs(0.5 * d @ fhat @ d - delta) < 1e-8
    with pytest.raises(ValueError, match="top-level structure"):
        split.update(ppo_g, state, ppo_p, kfac_factors={"policy": factors})
    # one transformation per child: the value network on a wider KL ball of its own
    wide = optim.kfac(0.1, damping=1e-2, kl_clip=100 * delta)
    both = optim.per_child(opt, wide)
    upd2, _ = both.update(ppo_g, both.init(ppo_p), ppo_p, kfac_factors=ppo_f)
    for a, b in zip(jax.tree.leaves(upd2.policy), jax.tree.leaves(upd.policy), strict=True):
        np.testing.assert_allclose(a, b, rtol=1e-12)
    alone, _ = run(wide, v_grads, v_params, v_factors)
    for a, b in zip(jax.tree.leaves(upd2.value), jax.tree.leaves(alone), strict=True):
        np.testing.assert_allclose(a, b, rtol=1e-12)
    d = flat_update(upd2.value, v_params)
    assert np.linalg.norm(d) > 5 * np.linalg.norm(flat_update(upd.value, v_params))
    with pytest.raises(ValueError, match="2 transformations for 3"):
        both.init({"a": params, "b": params, "c": params})


def test_kl_clip_bounds_quadratic_kl(x64):
    params, factors, grads = _policy_setup()
    lr, damping, delta = 0.5, 1e-2, 1e-3
    opt = optim.kfac(lr, damping=damping, kl_clip=delta)
    free = optim.kfac(lr, damping=damping)
    ref, _, fhat = reference_step(params, grads, factors, damping, "pi")
    # large gradient: clipped onto the KL ball
    upd, _ = run(opt, grads, params, factors)
    d = flat_update(upd, params)
    kl = 0.5 * d @ fhat @ d
    assert 0.5 * lr**2 * ref @ fhat @ ref > 10 * delta  # the unclipped step is outside
    assert abs(kl - delta) < 1e-8 * delta
    assert rel(d, -lr * ref) > 0.5 and rel(d / np.linalg.norm(d), -ref / np.linalg.norm(ref)) < 1e-8
    # small gradient: untouched
    tiny = jax.tree.map(lambda a: 1e-3 * a, grads)
    u1, _ = run(opt, tiny, params, factors)
    u2, _ = run(free, tiny, params, factors)
    d1 = flat_update(u1, params)
    assert 0.5 * d1 @ fhat @ d1 < delta
    np.testing.assert_allclose(d1, flat_update(u2, params), rtol=1e-12)


def test_norm_constraint_bounds_step_norm(x64):
    params, factors, grads = _policy_setup()
    opt = optim.kfac(0.5, damping=1e-2, norm_constraint=0.1)
    upd, _ = run(opt, grads, params, factors)
    norm = np.sqrt(sum(float(jnp.sum(x**2)) for x in jax.tree.leaves(upd)))
    assert abs(norm - 0.1) < 1e-10
    opt = optim.kfac(0.5, damping=1e-2, norm_constraint=1e6)
    free = optim.kfac(0.5, damping=1e-2)
    u1, _ = run(opt, grads, params, factors)
    u2, _ = run(free, grads, params, factors)
    np.testing.assert_allclose(flat_update(u1, params), flat_update(u2, params), rtol=1e-12)


def test_kl_clip_and_norm_constraint_together_take_the_tighter_bound(x64):
    params, factors, grads = _policy_setup()
    ref, _, fhat = reference_step(params, grads, factors, 1e-2, "pi")
    lr = 0.5
    full = lr * np.linalg.norm(ref)
    eta_kl = np.sqrt(2 * 1e-3 / (lr**2 * ref @ fhat @ ref))
    assert eta_kl < 0.5
    for c in (0.5 * eta_kl * full, 2.0 * eta_kl * full):  # norm bound tighter / looser
        opt = optim.kfac(lr, damping=1e-2, kl_clip=1e-3, norm_constraint=c)
        upd, _ = run(opt, grads, params, factors)
        d = flat_update(upd, params)
        eta = min(eta_kl, c / full)
        np.testing.assert_allclose(d, -lr * eta * ref, rtol=1e-8)


def test_parameters_without_factors_get_the_plain_gradient(x64):
    params, factors, grads = _policy_setup()
    params = {"params": {**params["params"], "std_param": {"value": jnp.ones(2)}}}
    grads = {"params": {**grads["params"], "std_param": {"value": jnp.array([0.3, -2.0])}}}
    partial = {"params": {k: v for k, v in factors["params"].items() if k != "hidden_1"}}
    opt = optim.kfac(0.1, damping=1e-2)
    upd, state = run(opt, grads, params, partial)
    np.testing.assert_allclose(upd["params"]["std_param"]["value"], [-0.03, 0.2], rtol=1e-12)
    np.testing.assert_allclose(upd["params"]["hidden_1"]["kernel"],
                               -0.1 * grads["params"]["hidden_1"]["kernel"], rtol=1e-12)
    assert rel(upd["params"]["hidden_0"]["kernel"],
               -0.1 * grads["params"]["hidden_0"]["kernel"]) > 1e-2
    assert float(jnp.abs(state[0].factors["params"]["hidden_1"]["A"]).max()) == 0.0


def test_errors_without_or_with_unknown_factors():
    params = {"params": {"hidden_0": {"kernel": jnp.ones((2, 3)), "bias": jnp.zeros(3)}}}
    opt = optim.kfac(0.1)
    state = opt.init(params)
    with pytest.raises(ValueError, match="kfac_factors"):
        opt.update(params, state, params)
    bad = {"params": {"hidden_9": {"A": jnp.eye(3), "G": jnp.eye(3)}}}
    with pytest.raises(ValueError, match="not in the params"):
        run(opt, params, params, bad, state)


def test_ppo_network_params_container_is_preconditioned(x64):
    """PPO's params are a brax ``PPONetworkParams`` (a flax struct dataclass, not a dict): its
    dense layers must be found, preconditioned and KL-clipped exactly as in a dict of the two
    heads.  (Found as "no dense layers", the update was the raw gradient x lr, unclipped: PPO
    with K-FAC at lr 0.1 diverged to NaN in its first update.)"""
    params, factors, grads = _policy_setup()
    k = jax.random.split(jax.random.PRNGKey(5), 3)
    value = ppo_networks.make_ppo_networks(4, 2, value_hidden_layer_sizes=(6, 5),
                                           activation=linen.swish).value_network
    v_params = f64(value.init(k[0]))
    x = jax.random.normal(k[1], (16, 4))
    v_factors = factors_of(v_params, x, linen.swish, REG, k[2])
    v_grads = random_like(k[2], v_params, scale=30.0)  # a value gradient of large returns
    ppo_p = ppo_losses.PPONetworkParams(policy=params, value=v_params)
    ppo_f = ppo_losses.PPONetworkParams(policy=factors, value=v_factors)
    ppo_g = ppo_losses.PPONetworkParams(policy=grads, value=v_grads)
    as_dict = [{"policy": t.policy, "value": t.value} for t in (ppo_p, ppo_f, ppo_g)]
    opt = optim.kfac(0.1, damping=1e-2, kl_clip=1e-3)
    state = opt.init(ppo_p)
    assert len(jax.tree.leaves(state[0].factors)) == 2 * 6  # A and G of 3 + 3 dense layers
    upd, state = run(opt, ppo_g, ppo_p, ppo_f, state)
    assert isinstance(upd, ppo_losses.PPONetworkParams)
    ref, _ = run(opt, as_dict[2], as_dict[0], as_dict[1])
    for a, b in zip(jax.tree.leaves(upd), jax.tree.leaves(ref), strict=True):
        np.testing.assert_allclose(a, b, rtol=1e-12)
    d = np.concatenate([flat_update(upd.policy, params), flat_update(upd.value, v_params)])
    fhat = np_block_diag([np_damped(get(f, p)["A"], get(f, p)["G"], 1e-2, "pi")
                          for f, tree in ((factors, params), (v_factors, v_params))
                          for p in layer_paths(tree)])
    assert abs(0.5 * d @ fhat @ d - 1e-3) < 1e-8  # on the KL ball, not the raw gradient
    np.testing.assert_allclose(state[0].factors["value"]["params"]["hidden_0"]["A"],
                               v_factors["params"]["hidden_0"]["A"], rtol=1e-12)


def test_factor_pytree_that_cannot_be_read_is_an_error():
    params = {"params": {"hidden_0": {"kernel": jnp.ones((2, 3)), "bias": jnp.zeros(3)}}}
    opt = optim.kfac(0.1)
    state = opt.init(params)
    bad = {"params": {"hidden_0": (jnp.eye(3), jnp.eye(3))}}  # not {'A', 'G'}
    with pytest.raises(ValueError, match="outside any"):
        run(opt, params, params, bad, state)


# ---------------------------------------------------------------------------------------------
# jit, vmap, degenerate inputs


def test_jit_vmap_over_seeds_matches_per_seed_updates():
    """A trainer-like step (factors, K-FAC update) vmapped over 3 seeds equals seed by seed."""
    opt = optim.kfac(0.2, damping=1e-2, inverse_update_period=2, kl_clip=1e-2)
    x = jax.random.normal(jax.random.PRNGKey(0), (16, 4))

    def step(params, state, key, grads):
        factors = optim.mlp_kfac_factors(params, x, linen.swish, TANH, key)
        upd, state = opt.update(grads, state, params, kfac_factors=factors)
        return optax.apply_updates(params, upd), state

    def stack(trees):
        return jax.tree.map(lambda *a: jnp.stack(a), *trees)

    base = _policy_setup("float32")[0]
    params = stack([jax.tree.map(lambda a, b: a + 0.3 * b, base,
                                 random_like(jax.random.PRNGKey(s), base)) for s in range(3)])
    grads = [stack([random_like(jax.random.PRNGKey(10 * i + s), base) for s in range(3)])
             for i in range(2)]
    keys = [jax.random.split(jax.random.PRNGKey(100 + i), 3) for i in range(2)]
    vstep = jax.jit(jax.vmap(step))
    p_v, s_v = params, jax.vmap(opt.init)(params)
    for i in range(2):  # update 0 decomposes, update 1 reuses it
        p_v, s_v = vstep(p_v, s_v, keys[i], grads[i])
    jstep = jax.jit(step)
    for s in range(3):
        def seed(tree, s=s):
            return jax.tree.map(lambda leaf: np.asarray(leaf)[s], tree)

        p = seed(params)
        st = opt.init(p)
        for i in range(2):
            p, st = jstep(p, st, keys[i][s], seed(grads[i]))
        for a, b in zip(jax.tree.leaves(p), jax.tree.leaves(seed(p_v)), strict=True):
            np.testing.assert_allclose(a, b, rtol=1e-4, atol=1e-6)
    assert finite((p_v, s_v))


def test_vmap_with_unequal_step_counts_matches_per_member():
    """Members at different points of the inverse-update period (counts 0, 1, 2; period 3):
    the vmapped update refreshes each member's decomposition exactly when it alone would."""
    opt = optim.kfac(0.2, damping=1e-2, inverse_update_period=3)
    x = jax.random.normal(jax.random.PRNGKey(0), (16, 4))

    def step(params, state, key, grads):
        factors = optim.mlp_kfac_factors(params, x, linen.swish, TANH, key)
        upd, state = opt.update(grads, state, params, kfac_factors=factors)
        return optax.apply_updates(params, upd), state

    jstep = jax.jit(step)
    base = _policy_setup("float32")[0]
    members = []
    for s in range(3):
        p = jax.tree.map(lambda a, b: a + 0.3 * b, base, random_like(jax.random.PRNGKey(s), base))
        st = opt.init(p)
        for i in range(s):  # member s has made s updates
            grads = random_like(jax.random.PRNGKey(60 + i), base)
            p, st = jstep(p, st, jax.random.PRNGKey(50 + i), grads)
        members.append((p, st))
    data = [[(jax.random.PRNGKey(100 + 10 * i + s),
              random_like(jax.random.PRNGKey(200 + 10 * i + s), base)) for s in range(3)]
            for i in range(4)]

    def stack(trees):
        return jax.tree.map(lambda *a: jnp.stack(a), *trees)

    p_v, s_v = stack([m[0] for m in members]), stack([m[1] for m in members])
    vstep = jax.jit(jax.vmap(step))
    for i in range(4):
        p_v, s_v = vstep(p_v, s_v, stack([d[0] for d in data[i]]), stack([d[1] for d in data[i]]))
    for s, (p, st) in enumerate(members):
        for i in range(4):
            p, st = jstep(p, st, *data[i][s])
        mine = jax.tree.map(lambda leaf, s=s: np.asarray(leaf)[s], (p_v, s_v))
        for a, b in zip(jax.tree.leaves((p, st)), jax.tree.leaves(mine), strict=True):
            np.testing.assert_allclose(a, b, rtol=1e-4, atol=1e-6)


@pytest.mark.parametrize("damping_type", ["pi", "exact"])
def test_vmapped_refresh_runs_only_on_refresh_steps(monkeypatch, damping_type):
    """Vmapped with a batched step count, the damped inverses ('pi') or eigendecompositions
    ('exact') are computed only on updates where some member is due (a host callback in the
    computation records the updates it runs on), and each member's step is its own refresh's:
    equal counts (a trainer's seeds) refresh at 0, 3, 6; counts 0 and 1 with period 4 at the
    updates where either is due."""
    ran, now = [], [None]
    name = "_pi_inverses_of" if damping_type == "pi" else "_eigen_of"
    compute = getattr(kfac_module, name)

    def recorded(*args, **kwargs):
        jax.debug.callback(lambda: ran.append(now[0]))
        return compute(*args, **kwargs)

    monkeypatch.setattr(kfac_module, name, recorded)
    base = _policy_setup("float32")[0]
    factors = [random_factors(jax.random.PRNGKey(30 + i), base) for i in range(8)]

    def stack(trees):
        return jax.tree.map(lambda *a: jnp.stack(a), *trees)

    for period, counts, due in [(3, (0, 0), {0, 3, 6}), (4, (0, 1), {0, 3, 4, 7})]:
        tx = optim.scale_by_kfac(1e-2, ema_decay=0.0, inverse_update_period=period,
                                 damping_type=damping_type)
        vstep = jax.jit(jax.vmap(lambda p, st, f, tx=tx: tx.update(p, st, kfac_factors=f)))
        jstep = jax.jit(lambda p, st, f, tx=tx: tx.update(p, st, kfac_factors=f))
        params = stack([base, base])
        state = jax.vmap(tx.init)(params)._replace(count=jnp.asarray(counts, jnp.int32))
        singles = [tx.init(base)._replace(count=jnp.int32(c)) for c in counts]
        ran.clear()
        for i in range(8):
            now[0] = i
            member_factors = [factors[i], factors[(i + 3) % 8]]
            upd, state = jax.block_until_ready(vstep(params, state, stack(member_factors)))
            for m in range(2):
                now[0] = None  # the members one by one: not recorded as vmapped refreshes
                mine, singles[m] = jstep(base, singles[m], member_factors[m])
                for x, y in zip(jax.tree.leaves(mine), jax.tree.leaves(
                        jax.tree.map(lambda leaf, m=m: leaf[m], upd)), strict=True):
                    np.testing.assert_allclose(x, y, rtol=1e-4, atol=1e-6)
        assert {r for r in ran if r is not None} == due, (period, counts)


def _lapack_batch_dims(hlo: str, kernel: str) -> list[list[str]]:
    """Operand dims of every ``kernel`` custom call of a compiled HLO text."""
    calls = [line for line in hlo.splitlines() if kernel in line and "custom-call(" in line]
    # "%eigh = (f32[5,5]{0,1}, f32[5]{0}, s32[]) custom-call(...)", "%t = f32[5,5]{1,0} ..."
    return [re.search(r"= \(?\w+\[([\d,]*)\]", line).group(1).split(",") for line in calls]


@pytest.mark.skipif(jax.default_backend() != "cpu", reason="the CPU LAPACK lowering")
@pytest.mark.parametrize("damping_type", ["pi", "exact"])
def test_vmapped_update_makes_no_batched_lapack_call_on_cpu(damping_type):
    """jaxlib's batched CPU LAPACK kernels can deadlock XLA's thread pool (see
    ``textile_mjx.batching``): vmapped over seeds, the update must lower to unbatched
    Cholesky, triangular-solve and eigendecomposition calls only ('pi': Cholesky and its
    solves, and the eigendecomposition of the fallback; 'exact': the eigendecomposition)."""
    opt = optim.kfac(0.2, damping=1e-2, inverse_update_period=2, damping_type=damping_type)
    x = jax.random.normal(jax.random.PRNGKey(0), (16, 4))
    base = _policy_setup("float32")[0]

    def step(params, state, key):
        factors = optim.mlp_kfac_factors(params, x, linen.swish, TANH, key)
        return opt.update(params, state, params, kfac_factors=factors)

    params = jax.tree.map(lambda a: jnp.stack([a] * 3), base)
    hlo = jax.jit(jax.vmap(step)).lower(
        params, jax.vmap(opt.init)(params), jax.random.split(jax.random.PRNGKey(1), 3)
    ).compile().as_text()
    kernels = ("potrf", "trsm", "syevd") if damping_type == "pi" else ("syevd",)
    for kernel in kernels:
        dims = _lapack_batch_dims(hlo, kernel)
        assert dims, f"no {kernel} call found in the compiled update"
        assert all(len(d) == 2 for d in dims), (kernel, dims)
    if damping_type == "exact":
        assert not _lapack_batch_dims(hlo, "potrf")


@pytest.mark.parametrize("damping_type", ["pi", "exact"])
def test_zero_and_tiny_gradients_and_zero_factors_are_finite(damping_type):
    params, factors, _ = _policy_setup("float32")
    opt = optim.kfac(0.3, damping=1e-3, kl_clip=1e-3, norm_constraint=1.0,
                     damping_type=damping_type, momentum=0.9)
    update, init = jax.jit(opt.update), jax.jit(opt.init)
    zeros = jax.tree.map(jnp.zeros_like, params)
    zero_factors = jax.tree.map(jnp.zeros_like, factors)
    for fac in (factors, zero_factors):
        upd, state = update(zeros, init(params), params, kfac_factors=fac)
        assert all(np.abs(np.asarray(a)).max() == 0.0 for a in jax.tree.leaves(upd))
        assert finite(state)
        tiny = jax.tree.map(lambda a: jnp.full_like(a, 1e-30), params)
        upd, state = update(tiny, state, params, kfac_factors=fac)
        assert finite((upd, state))
    # factors of a zero input (only the homogeneous coordinate of A is non-zero)
    zero_x = factors_of(params, jnp.zeros((16, 4)), linen.swish,
                        TANH, jax.random.PRNGKey(0))
    upd, _ = update(random_like(jax.random.PRNGKey(1), params), init(params), params,
                    kfac_factors=zero_x)
    assert finite(upd)


# ---------------------------------------------------------------------------------------------
# optimisation


def test_one_natural_gradient_step_solves_linear_least_squares(x64):
    """For y ~ N(W̄ᵀā, I) the Fisher is the Hessian of the mean squared error, so one K-FAC
    step with exact factors and unit learning rate lands on the least-squares solution."""
    k = jax.random.split(jax.random.PRNGKey(7), 4)
    apply, params = single_layer(k[0], 3, 4)
    x = jax.random.normal(k[1], (30, 3))
    y = jax.random.normal(k[2], (30, 4))

    def loss(p):
        return 0.5 * jnp.mean(jnp.sum((apply(p, x) - y) ** 2, -1))

    opt = optim.kfac(1.0, damping=1e-12, damping_type="exact")
    factors = factors_of(params, x, linen.relu, REG_EXACT, k[3])
    upd, _ = run(opt, jax.grad(loss)(params), params, factors)
    new = optax.apply_updates(params, upd)
    x1 = np.concatenate([np.asarray(x), np.ones((30, 1))], -1)
    w_ls = np.linalg.lstsq(x1, np.asarray(y), rcond=None)[0]
    np.testing.assert_allclose(stacked(new["params"]["hidden_0"]), w_ls, atol=1e-8)


def test_kfac_fits_a_small_regression_mlp():
    nets = ppo_networks.make_ppo_networks(2, 1, value_hidden_layer_sizes=(16,),
                                          activation=linen.tanh)
    x = jax.random.uniform(jax.random.PRNGKey(0), (128, 2), minval=-1, maxval=1)
    y = jnp.sin(2 * x[:, 0]) * x[:, 1]
    params = jax.jit(nets.value_network.init)(jax.random.PRNGKey(1))
    opt = optim.kfac(0.2, damping=1e-2, ema_decay=0.9, inverse_update_period=2)
    sample_loss = REG

    def loss(p):
        return 0.5 * jnp.mean((nets.value_network.apply(None, p, x) - y) ** 2)

    @jax.jit
    def step(p, s, key):
        factors = optim.mlp_kfac_factors(p, x, linen.tanh, sample_loss, key)
        upd, s = opt.update(jax.grad(loss)(p), s, p, kfac_factors=factors)
        return optax.apply_updates(p, upd), s

    state, l0 = jax.jit(opt.init)(params), float(loss(params))
    for i in range(40):
        params, state = step(params, state, jax.random.PRNGKey(i))
    assert float(loss(params)) < 0.05 * l0


def test_with_extra_args_lets_other_optimizers_share_the_call_site():
    params = {"w": jnp.arange(3.0)}
    grads = {"w": jnp.array([1.0, -2.0, 0.5])}
    bare = optax.scale_by_adam()
    with pytest.raises(TypeError):
        bare.update(grads, bare.init(params), params, kfac_factors={})
    tx = optim.with_extra_args(bare)
    u, _ = tx.update(grads, tx.init(params), params, kfac_factors={})
    v, _ = bare.update(grads, bare.init(params), params)
    np.testing.assert_allclose(u["w"], v["w"])


# ---------------------------------------------------------------------------------------------
# the free-std policy (textile_mjx.agents.networks): K-FAC on the mean MLP, at the free scale


@functools.partial(jax.jit, static_argnums=1)
def _log_std_output_fisher(params_out, nodes):
    """E_u[∇_loc log p ∇_loc log pᵀ] per example, by quadrature of the free-std policy's
    ``log_prob`` (brax's tanh-normal with scale = exp(log_std)), over ``concat(loc, log_std)``."""
    m = params_out.shape[-1] // 2
    dist = LogStdTanhDistribution(event_size=m)
    z1, w1 = np.polynomial.hermite_e.hermegauss(nodes)
    w1 = w1 / np.sqrt(2 * np.pi)
    grid = np.stack(np.meshgrid(*([z1] * m), indexing="ij"), -1).reshape(-1, m)
    wts = np.prod(np.stack(np.meshgrid(*([w1] * m), indexing="ij"), -1).reshape(-1, m), -1)

    def fisher_one(o):
        def score(z):
            u = jax.lax.stop_gradient(o[:m] + jnp.exp(o[m:]) * z)
            return jax.grad(lambda oo: dist.log_prob(oo, u))(o)[:m]

        s = jax.vmap(score)(jnp.asarray(grid))
        return jnp.einsum("q,qi,qj->ij", jnp.asarray(wts), s, s)

    return jax.vmap(fisher_one)(params_out)


def test_free_std_mean_layer_step_is_natural_gradient(x64):
    """A one-layer mean MLP with a free log std: the Fisher of the mean layer's weights is
    E[āāᵀ] ⊗ diag(exp(-2 log_std)) exactly (the scale does not depend on the input), so the
    K-FAC step with :func:`optim.fixed_scale_normal_sample_loss` is F⁻¹g; F from quadrature
    over the policy distribution's ``log_prob``."""
    k = jax.random.split(jax.random.PRNGKey(5), 3)
    apply, params = single_layer(k[0], 3, 2)
    log_std = jnp.asarray([-0.7, 0.3])
    x = jax.random.normal(k[1], (30, 3))
    fisher = dense_fisher_single_layer(params, x, lambda o: np.asarray(_log_std_output_fisher(
        jnp.concatenate([o, jnp.broadcast_to(log_std, o.shape)], -1), 6)))
    loss = optim.fixed_scale_normal_sample_loss(jnp.exp(log_std), exact=True)
    factors = optim.mlp_kfac_factors(params, x, linen.swish, loss, k[2])
    grads = random_like(k[2], params)
    step = kfac_step(params, grads, factors, 1e-10, "exact")
    assert rel(step, np.linalg.solve(fisher, flat_update(grads, params))) < 1e-4
    # sampled targets: G converges to the exact diag(exp(-2 log_std))
    sampled = jax.jit(jax.vmap(lambda key: optim.mlp_kfac_factors(
        params, x, linen.swish, optim.fixed_scale_normal_sample_loss(
            jnp.exp(log_std), num_samples=4), key)))
    g_mc = sampled(jax.random.split(k[2], 500))["params"]["hidden_0"]["G"].mean(0)
    assert rel(g_mc, factors["params"]["hidden_0"]["G"]) < 0.05
    np.testing.assert_allclose(factors["params"]["hidden_0"]["G"],
                               np.diag(np.exp(-2 * np.asarray(log_std))), rtol=1e-12)


def test_diagonal_factor_preconditions_a_free_vector_inside_the_kl_clip(x64):
    """A parameter array with a ``{'diag': F}`` factor takes g / (F + λ), and its quadratic KL
    counts with the dense layers' in the clip."""
    params, factors, grads = _policy_setup()
    params = {"params": {**params["params"], "log_std": jnp.zeros(2)}}
    g_std = jnp.array([0.3, -2.0])
    grads = {"params": {**grads["params"], "log_std": g_std}}
    f_std = jnp.array([2.0, 0.5])
    with_diag = {"params": {**factors["params"], "log_std": {"diag": f_std}}}
    upd, _ = run(optim.kfac(0.1, damping=1e-2), grads, params, with_diag)
    np.testing.assert_allclose(upd["params"]["log_std"], -0.1 * g_std / (f_std + 1e-2),
                               rtol=1e-12)
    ref, _ = run(optim.kfac(0.1, damping=1e-2), grads, params, factors)  # dense layers same
    np.testing.assert_allclose(upd["params"]["hidden_0"]["kernel"],
                               ref["params"]["hidden_0"]["kernel"], rtol=1e-12)
    # on the KL ball: ½ dᵀ F̂ d = δ summed over the dense blocks and the diagonal
    upd, _ = run(optim.kfac(0.1, damping=1e-2, kl_clip=1e-3), grads, params, with_diag)
    dense = layer_paths(params)
    fhat = np_block_diag([np_damped(get(factors, p)["A"], get(factors, p)["G"], 1e-2, "pi")
                          for p in dense] + [np.diag(np.asarray(f_std) + 1e-2)])
    d = np.concatenate([flat_update(upd, params), np.asarray(upd["params"]["log_std"])])
    assert abs(0.5 * d @ fhat @ d - 1e-3) < 1e-8


def test_bad_diagonal_factors_are_named(x64):
    params, factors, grads = _policy_setup()
    params = {"params": {**params["params"], "log_std": jnp.zeros(2)}}
    grads = {"params": {**grads["params"], "log_std": jnp.ones(2)}}
    opt = optim.kfac(0.1, damping=1e-2)
    for bad, match in [({"log_sd": {"diag": jnp.ones(2)}}, "not a parameter array"),
                       ({"log_std": {"diag": jnp.ones(3)}}, "shape"),
                       ({"log_std": jnp.ones(2)}, "outside any"),
                       ({"hidden_0": {**factors["params"]["hidden_0"], "B": jnp.eye(5)}},
                        "other than 'A' and 'G'")]:
        with pytest.raises(ValueError, match=match):
            run(opt, grads, params, {"params": {**factors["params"], **bad}})
