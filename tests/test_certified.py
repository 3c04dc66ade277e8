"""The certified clearance (collision.clearance_certified) against every pair evaluated exactly.

The broadphase bounds never exceed the exact distances; over many random configurations, along
paths where the nearest pair changes from step to step, on colliding configurations and with the
certificate forced to fail (one exact pair of each kind first), d_min, the spool-excluded d_min
and the collision flag equal those of collision.clearance; per_obstacle is exact below
exact_below and a lower bound above it; the held spool's clearance (segment 2) too; and the env
step gives the same metrics with either clearance. The comparisons with native MuJoCo and the
finite-difference gradients are in test_clearance.py, with its fixtures.
"""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from textile_mjx import collision, envs
from textile_mjx.collision import broad, certified, sdf
from textile_mjx.envs.config import InvalidConfigError

N = 1500


@pytest.fixture(scope="module")
def env():
    return envs.make("reach_em")


@pytest.fixture(scope="module")
def few(cell):
    """One exact pair of each kind before the certificate: its fallback loop runs often."""
    return collision.build(cell, collision.ClearanceConfig(narrow_box=1, narrow_spool=1))


def random_q(env, n, seed):
    t = env.cell.task
    return np.random.default_rng(seed).uniform(t.joint_lower, t.joint_upper, (n, 6))


def compare(env, models, q, spool):
    """Per configuration: exact (d, others, per, capsule, obstacle) and each model's certified."""
    cm = env.clearance_model

    def one(q, s):
        xpos, xmat = env.arm.body_poses(q)[:2]
        out = []
        for c in [collision.clearance(cm, xpos, xmat, s)] + [
                collision.clearance_certified(m, xpos, xmat, s) for m in models]:
            others = jnp.min(c.per_obstacle.at[cm.spool_obstacle].set(jnp.inf))
            out.append((c.d_min, others, c.per_obstacle, c.capsule, c.obstacle, c.exact_below))
        steps = [collision.fallback_steps(m, xpos, xmat, s) for m in models]
        pairs = jnp.sort(collision.pair_distances(cm, xpos, xmat, s).reshape(-1))
        out[0] = out[0] + (pairs[1] - pairs[0],)  # the nearest pair's margin
        return out, steps

    q, spool = jnp.asarray(q, jnp.float32), jnp.asarray(spool, jnp.float32)
    return jax.tree.map(np.asarray, jax.jit(jax.vmap(one))(q, spool))


def assert_same(exact, cert):
    d, others, per, cap, obs, _, margin = exact
    d_c, others_c, per_c, cap_c, obs_c, below = cert
    np.testing.assert_allclose(d_c, d, rtol=0, atol=1e-6)
    np.testing.assert_allclose(others_c, others, rtol=0, atol=1e-6)
    assert np.array_equal(d_c < 0, d < 0)
    unique = margin > 1e-5  # the nearest pair unique: the same pair
    assert np.array_equal(obs_c[unique], obs[unique]) and np.array_equal(cap_c[unique],
                                                                          cap[unique])
    exact_part = per_c < below[:, None]
    np.testing.assert_allclose(per_c[exact_part], per[exact_part], rtol=0, atol=1e-6)
    assert np.all(per_c <= per + 1e-6)  # a lower bound elsewhere
    assert np.all(below >= d_c - 1e-6)


def test_bounds_never_exceed_the_exact_distances(cm=None):
    rng = np.random.default_rng(3)
    with jax.enable_x64(True):
        a = rng.uniform(-1.5, 1.5, (2000, 3))
        b = a + rng.normal(size=(2000, 3)) * rng.uniform(0, 1, (2000, 1))
        half = rng.uniform(0.02, 1.0, (2000, 3))
        exact = np.asarray(jax.vmap(sdf.segment_box_distance)(a, b, half))
        bound = np.asarray(broad.segment_box_bound(a, b, half))
        assert np.all(bound <= exact + 1e-12) and np.any(exact < 0) and np.any(exact > 0)
        axis = b.copy()
        axis[:, 1:] = a[:, 1:]  # along the box's x axis: the bound is exact
        np.testing.assert_allclose(
            broad.segment_box_bound(a, axis, half),
            jax.vmap(sdf.segment_box_distance)(a, axis, half), atol=1e-12)
        dims = jnp.array([0.035, 0.11, 0.0, 0.28])
        a = rng.uniform([-0.2, -0.2, -0.1], [0.2, 0.2, 0.4], (600, 3))
        b = a + rng.normal(size=(600, 3)) * 0.1
        exact = np.asarray(jax.vmap(lambda x, y: sdf.segment_annulus_distance(
            x, y, dims, samples=64, iters=40))(a, b))
        bound = np.asarray(broad.segment_annulus_bound(a, b, dims))
        assert np.all(bound <= exact + 1e-9) and np.any(exact < 0)


def test_random_configurations_and_forced_fallback(env, few):
    q = random_q(env, N, 11)
    spool = np.tile(env.cell.task.B - env.cell.task.spool_to_B, (N, 1))
    (exact, cert, cert_few), (steps, steps_few) = compare(
        env, [env.clearance_model, few], q, spool)
    assert np.sum(exact[0] < 0) > 100  # colliding configurations among them
    assert_same(exact, cert)
    assert_same(exact, cert_few)
    assert np.mean(steps == 0) > 0.99 and np.sum(steps_few > 0) > 100


def test_frames_by_matmul_or_element_wise_agree(env, few, monkeypatch):
    """The capsule axes into the obstacles' frames as a matmul (the CPU's) or element-wise (an
    accelerator's, ``certified._FRAMES_MATMUL``): the same clearance."""
    q = jnp.asarray(random_q(env, 400, 13), jnp.float32)
    spool = jnp.asarray(env.cell.task.B - env.cell.task.spool_to_B, jnp.float32)
    out = {}
    for matmul in (True, False):
        monkeypatch.setattr(certified, "_FRAMES_MATMUL", matmul)
        out[matmul] = jax.jit(jax.vmap(lambda q: collision.clearance_certified(
            few, *env.arm.body_poses(q)[:2], spool)))(q)
    np.testing.assert_allclose(out[True].per_obstacle, out[False].per_obstacle, atol=1e-6,
                               rtol=0)
    assert np.sum(np.asarray(out[True].d_min) < 0) > 10
    np.testing.assert_array_equal(out[True].d_min < 0, out[False].d_min < 0)


def test_nearest_pair_changing_between_steps(env, few):
    # straight joint-space paths between random configurations, 60 steps each: the nearest
    # pair (and obstacle) changes along them, and the certificate holds at every step
    ends = random_q(env, 2 * 25, 12).reshape(25, 2, 6)
    s = np.linspace(0.0, 1.0, 60)[None, :, None]
    q = (ends[:, :1] * (1 - s) + ends[:, 1:] * s).reshape(-1, 6)
    spool = np.tile(env.cell.task.B - env.cell.task.spool_to_B, (len(q), 1))
    (exact, cert, cert_few), _ = compare(env, [env.clearance_model, few], q, spool)
    assert_same(exact, cert)
    assert_same(exact, cert_few)
    pair = (exact[3] * 100 + exact[4]).reshape(25, 60)
    assert np.sum(pair[:, 1:] != pair[:, :-1]) > 50


def test_held_spool_certified_equals_exact(cell, few):
    env = envs.make("reach_em", segment=2)
    q = random_q(env, 600, 13)

    def one(q, model, certified):
        xpos, xmat = env.arm.body_poses(q)[:2]
        spool, rot = env._held_pose(xpos, xmat)
        return collision.clearance_holding(model, xpos, xmat, spool, rot, certified=certified)

    fns = [jax.jit(jax.vmap(lambda q, m=m, c=c: one(q, m, c)))
           for m, c in ((env.clearance_model, False), (env.clearance_model, True), (few, True))]
    exact, *certs = (jax.tree.map(np.asarray, f(jnp.asarray(q, jnp.float32))) for f in fns)
    assert np.sum(exact.d_min < 0) > 20
    for c in certs:
        np.testing.assert_allclose(c.d_min, exact.d_min, atol=1e-6)
        assert np.array_equal(c.d_min < 0, exact.d_min < 0)
        low = c.per_obstacle < c.exact_below[:, None]
        np.testing.assert_allclose(c.per_obstacle[low], exact.per_obstacle[low], atol=1e-6)
        assert np.all(c.per_obstacle <= exact.per_obstacle + 1e-6)


def test_env_step_metrics_equal_with_either_clearance(env):
    exact = envs.make("reach_em", clearance="exact")
    keys = jax.random.split(jax.random.PRNGKey(4), 64)
    states = [jax.jit(jax.vmap(e.reset))(keys) for e in (env, exact)]
    steps = [jax.jit(jax.vmap(e.step)) for e in (env, exact)]
    for i in range(8):
        a = jax.random.uniform(jax.random.PRNGKey(i), (64, 3), minval=-1.0, maxval=1.0)
        states = [f(s, a) for f, s in zip(steps, states, strict=True)]
        for k in ("d_min", "collision", "f3", "r_base"):
            np.testing.assert_allclose(states[0].metrics[k], states[1].metrics[k], atol=1e-6)
        np.testing.assert_allclose(states[0].reward, states[1].reward, atol=1e-5)


def test_config_errors(cell):
    with pytest.raises(collision.ClearanceConfigError, match="narrow_box"):
        collision.ClearanceConfig(narrow_box=0)
    with pytest.raises(InvalidConfigError, match="clearance"):
        envs.make("reach_em", clearance="approximate")
