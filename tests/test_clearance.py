"""textile_mjx.collision against native MuJoCo and float64 NumPy references.

References: ``mujoco.mj_geomDistance`` on the actual geoms (the spool: min over its 12 ring
boxes), ``native.arm_contacts`` for the collision flag, and SDF minimisations written here in
NumPy/SciPy (they do not call the JAX code). Configurations: random ones within the joint limits,
the straight A->B line (through the cross beam) followed with mink, and the tool just above or
inside the spool at random Region 1 positions. x64 is enabled only inside fixtures and tests that
need it, so other test modules are unaffected.
"""

import dataclasses
import doctest

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest
from scipy.optimize import minimize_scalar

from textile_mjx import collision, native
from textile_mjx.collision import arm, broad, certified, sdf

DIST_MAX = 10.0  # mj_geomDistance returns real distances below this
N_RANDOM = 240
N_SPOOL = 40

# --------------------------------------------------------------------------------------
# float64 NumPy references


def ref_box_sdf(p, h):
    q = np.abs(p) - h
    return np.linalg.norm(np.maximum(q, 0.0), axis=-1) + np.minimum(q.max(axis=-1), 0.0)


def ref_annulus_sdf(p, dims):
    rho = np.hypot(p[..., 0], p[..., 1])
    q = np.stack([np.abs(rho - (dims[0] + dims[1]) / 2) - (dims[1] - dims[0]) / 2,
                  np.abs(p[..., 2] - (dims[2] + dims[3]) / 2) - (dims[3] - dims[2]) / 2], -1)
    return np.linalg.norm(np.maximum(q, 0.0), axis=-1) + np.minimum(q.max(axis=-1), 0.0)


def ref_segment_min(sdf_fn, a, b, n=4001):
    """Min over t in [0, 1] of sdf_fn(a + t (b - a)): dense grid, then bounded Brent refinement."""
    t = np.linspace(0.0, 1.0, n)
    v = sdf_fn(a + t[:, None] * (b - a))
    k = int(np.argmin(v))
    lo, hi = t[max(k - 1, 0)], t[min(k + 1, n - 1)]
    res = minimize_scalar(lambda s: sdf_fn(a + s * (b - a)), bounds=(lo, hi), method="bounded",
                          options={"xatol": 1e-12})
    return min(float(res.fun), float(v[k]))


def world_segment(model, data, g):
    half = data.geom_xmat[g].reshape(3, 3)[:, 2] * model.geom_size[g, 1]
    return data.geom_xpos[g] - half, data.geom_xpos[g] + half


def ref_capsule_box(model, data, g_arm, g_box):
    a, b = world_segment(model, data, g_arm)
    rot, c = data.geom_xmat[g_box].reshape(3, 3), data.geom_xpos[g_box]
    h = model.geom_size[g_box]
    d = ref_segment_min(lambda p: ref_box_sdf((p - c) @ rot, h), a, b)
    return d - model.geom_size[g_arm, 0]


# --------------------------------------------------------------------------------------
# configurations and native references (module fixtures)


@pytest.fixture(scope="module")
def cm(cell):
    return collision.build(cell)


@pytest.fixture(scope="module")
def configs(cell):
    """(n, 6) joint angles and (n, 3) spool positions: random, A->B line, tool at the spool."""
    rng = np.random.default_rng(20240)
    task, follower = cell.task, native.MinkFollower(cell)
    spool0 = task.B - task.spool_to_B
    q_rand = rng.uniform(task.joint_lower, task.joint_upper, (N_RANDOM, 6))
    q_line, _ = follower.follow(native.densify([task.A, task.B]), task.home_qpos)
    qs, spools = [q_rand, q_line], [np.tile(spool0, (N_RANDOM + len(q_line), 1))]
    for _ in range(N_SPOOL):
        b = task.region_1.lo + rng.uniform(size=3) * (task.region_1.hi - task.region_1.lo)
        spool = b - task.spool_to_B
        top = spool + [0.0, 0.0, task.spool_to_B[2] - 0.02]
        tip = top + [0.0, 0.0, rng.uniform(-0.13, 0.03)]  # fingers in the hole, palm near the top
        q, _ = follower.follow(native.densify([task.B, b + [0, 0, 0.05], tip], 0.03), q_line[-1])
        qs.append(q[-1:])
        spools.append(spool[None])
    return np.concatenate(qs), np.concatenate(spools)


def native_data(cell, q, spool):
    data = mujoco.MjData(cell.model)
    data.qpos[cell.ids.arm_qpos] = q
    data.mocap_pos[cell.ids.spool_mocap] = spool
    mujoco.mj_forward(cell.model, data)
    return data


@pytest.fixture(scope="module")
def reference(cell, cm, configs):
    """Poses, mj_geomDistance pair matrices, native collision flags."""
    fromto, bodies = np.zeros(6), np.asarray(cell.ids.arm_bodies)
    xpos, xmat, mj, flag = [], [], [], []
    for q, spool in zip(*configs, strict=True):
        data = native_data(cell, q, spool)
        xpos.append(data.xpos[bodies].copy())
        xmat.append(data.xmat[bodies].reshape(-1, 3, 3))
        mj.append([[min(mujoco.mj_geomDistance(cell.model, data, ga, ge, DIST_MAX, fromto)
                        for ge in geoms) for geoms in cm.obstacle_geoms]
                   for ga in cm.capsule_geoms])
        flag.append(len(native.arm_contacts(cell, q, spool)) > 0)
    return np.array(xpos), np.array(xmat), np.array(mj), np.array(flag)


def batch_pairs(cm, xpos, xmat, spool):
    f = jax.jit(jax.vmap(lambda p, r, s: collision.pair_distances(cm, p, r, s)))
    return np.asarray(f(jnp.asarray(xpos), jnp.asarray(xmat), jnp.asarray(spool)))


@pytest.fixture(scope="module")
def model64(cm, configs, reference):
    with jax.enable_x64(True):
        return batch_pairs(cm, reference[0], reference[1], configs[1])


@pytest.fixture(scope="module")
def checked(cell, cm, configs, model64, reference):
    """mj_geomDistance pairs, except capsule-box pairs more than 0.1 mm from the model: those are
    replaced by the float64 NumPy reference (and masked), which decides between the two."""
    mj = reference[2].copy()
    boxes = np.isin(np.arange(cm.n_obstacles), cm.box_obstacle)
    off = (np.abs(model64 - mj) > 1e-4) & boxes
    for n, i, j in np.argwhere(off):
        data = native_data(cell, configs[0][n], configs[1][n])
        mj[n, i, j] = ref_capsule_box(cell.model, data, cm.capsule_geoms[i],
                                      cm.obstacle_geoms[j][0])
    return mj, off


# --------------------------------------------------------------------------------------
# against native MuJoCo


def test_configurations_cover_free_and_colliding(reference, configs):
    flag = reference[3]
    assert len(flag) >= N_RANDOM + 100 + N_SPOOL
    near = configs[0][N_RANDOM:]
    assert 0.05 < flag.mean() < 0.5 and flag[N_RANDOM:].any() and not flag[N_RANDOM:].all()
    assert len(near) > 100


def test_boxes_and_floor_match_mj_geom_distance(cm, model64, reference, checked):
    mj, off = reference[2], checked[1]
    exact = np.r_[cm.box_obstacle, cm.plane_obstacle]
    sep = mj[:, :, exact] > 0
    err = np.abs(model64[:, :, exact] - mj[:, :, exact])
    assert sep.sum() > 40000 and err[sep].max() < 1e-6
    # Disagreements are deep penetrations only (MuJoCo's depth is not the segment's deepest
    # point), rare, and the float64 reference sides with the model on every one.
    assert np.all(mj[off] < 0) and off.sum() <= 1e-3 * off.size
    np.testing.assert_allclose(model64[off], checked[0][off], atol=1e-6)


def test_model_catches_a_thin_box_crossing_that_mujoco_misses(cell, cm):
    """A finger crossing the 4 cm table top obliquely: mj_geomDistance reports +5 mm."""
    q = np.array([-0.7616, -0.6297, -0.407, -2.0257, -0.4974, 4.449])
    data = cell.make_data(q)
    finger, top = cell.model.geom("er10_gripper_finger1_collision").id, cell.model.geom(
        "table_top").id
    assert mujoco.mj_geomDistance(cell.model, data, finger, top, DIST_MAX, None) > 0
    ref = ref_capsule_box(cell.model, data, finger, top)
    with jax.enable_x64(True):
        bodies = np.asarray(cell.ids.arm_bodies)
        pairs = collision.pair_distances(cm, data.xpos[bodies], data.xmat[bodies].reshape(-1, 3, 3),
                                         data.xpos[cell.ids.spool_body])
    got = pairs[cm.capsule_geoms.index(finger), cm.obstacle_names.index("table_top")]
    assert ref < -0.02 and abs(float(got) - ref) < 1e-9


def test_spool_matches_ring_within_the_annulus_error(cm, model64, reference):
    j = cm.spool_obstacle
    mj, mine = reference[2][:, :, j], model64[:, :, j]
    sep = (mj > 0) & (mine > 0)
    assert sep.sum() > 3000 and 0.001 < cm.spool_ring_error < 0.005
    assert np.abs(mine[sep] - mj[sep]).max() <= cm.spool_ring_error + 2e-5  # + search error
    near = sep & (mj < 0.05)
    assert near.sum() > 50  # the tool above the spool


def test_d_min_and_per_obstacle_match(cm, model64, checked):
    mj = checked[0]
    ref_d, ref_per = mj.min(axis=(1, 2)), mj.min(axis=1)
    d, per = model64.min(axis=(1, 2)), model64.min(axis=1)
    free = ref_d > 0
    assert free.sum() > 200
    assert np.abs(d[free] - ref_d[free]).max() <= 5e-3
    sep = ref_per > 0
    assert np.abs(per[sep] - ref_per[sep]).max() <= 5e-3
    exact = np.r_[cm.box_obstacle, cm.plane_obstacle]
    assert np.abs(per[:, exact][sep[:, exact]] - ref_per[:, exact][sep[:, exact]]).max() < 1e-6


def test_collision_flag_agrees_with_native_contacts(model64, reference, checked):
    flag = reference[3]
    mine = model64.min(axis=(1, 2)) < 0
    assert np.mean(mine == flag) >= 0.999
    assert np.array_equal(mine, checked[0].min(axis=(1, 2)) < 0)


def test_penetration_sign_and_shallow_depth(cm, model64, checked):
    mj = checked[0]
    deep = mj < -1e-3
    assert deep.sum() > 300 and np.all(model64[deep] < 0)
    exact = np.r_[cm.box_obstacle, cm.plane_obstacle]
    ref, mine = mj[:, :, exact], model64[:, :, exact]
    shallow = (ref < 0) & (ref > -0.01)
    assert shallow.sum() > 20 and np.abs(mine[shallow] - ref[shallow]).max() < 1e-3


# --------------------------------------------------------------------------------------
# the primitives against the float64 NumPy reference


def random_segments(rng, n, lo, hi, length):
    a = rng.uniform(lo, hi, (n, 3))
    u = rng.normal(size=(n, 3))
    b = a + u / np.linalg.norm(u, axis=1, keepdims=True) * rng.uniform(0, length, (n, 1))
    return a, b


def test_segment_box_distance_is_exact():
    rng = np.random.default_rng(1)
    a, b = random_segments(rng, 600, -1.5, 1.5, 2.0)
    half = rng.uniform(0.02, 1.0, (600, 3))
    a[:50, 1] = b[:50, 1]  # axis-parallel segments and points
    b[50:80] = a[50:80]
    a[80:90], b[80:90] = -b[80:90], b[80:90]  # through the centre
    with jax.enable_x64(True):
        got = np.asarray(jax.jit(sdf.segment_box_distance)(a, b, half))
    ref = np.array([ref_segment_min(lambda p, h=h: ref_box_sdf(p, h), x, y)
                    for x, y, h in zip(a, b, half, strict=True)])
    assert (ref < 0).sum() > 50 and (ref > 0).sum() > 300
    np.testing.assert_allclose(got, ref, atol=1e-8)  # the Brent reference converges to ~1e-9


def test_interior_search_on_the_deepest_pairs_only():
    # 300 pairs, 40 of whose segments meet their boxes: with inside >= 40 the batched function
    # equals the per-pair one in value and gradient; with fewer, the pairs left out keep a depth
    # <= 0 that is no deeper than the exact one, and the chosen ones stay exact.
    rng = np.random.default_rng(3)
    a, b = random_segments(rng, 300, -1.5, 1.5, 0.5)
    half = rng.uniform(0.05, 0.3, (300, 3))
    a[:40], b[:40] = a[:40] * 0.05, b[:40] * 0.05 + rng.uniform(-0.4, 0.4, (40, 3))
    with jax.enable_x64(True):
        exact = np.asarray(sdf.segment_box_distance(a, b, half))
        meet = exact <= 0
        assert 40 <= meet.sum() < 60
        grad = jax.jit(jax.grad(lambda a, b, k: jnp.sum(sdf.segment_box_distances(a, b, half, k)),
                                argnums=(0, 1)), static_argnums=2)
        ref = jax.grad(lambda a, b: jnp.sum(sdf.segment_box_distance(a, b, half)), (0, 1))(a, b)
        for k in (int(meet.sum()), 300, 1000):
            np.testing.assert_array_equal(np.asarray(sdf.segment_box_distances(a, b, half, k)),
                                          exact)
            for g, r in zip(grad(a, b, k), ref, strict=True):
                np.testing.assert_allclose(np.asarray(g), np.asarray(r), rtol=0, atol=1e-12)
        few = np.asarray(sdf.segment_box_distances(a, b, half, 10))
    np.testing.assert_array_equal(few[~meet], exact[~meet])
    assert np.all(few[meet] <= 1e-12) and np.all(few[meet] >= exact[meet])
    assert np.sum(few[meet] == exact[meet]) >= 10 and np.any(few[meet] > exact[meet] + 1e-3)


def test_segment_annulus_distance_matches_dense_search(cm):
    dims = cm.spool_dims
    rng = np.random.default_rng(2)
    a, b = random_segments(rng, 400, [-0.2, -0.2, -0.05], [0.2, 0.2, 0.45], 1.0)
    a[:40, :2], b[:40, :2] = 0.0, 0.0  # on the axis
    with jax.enable_x64(True):
        f = jax.jit(jax.vmap(lambda x, y: sdf.segment_annulus_distance(x, y, jnp.asarray(dims))))
        got = np.asarray(f(a, b))
    ref = np.array([ref_segment_min(lambda p: ref_annulus_sdf(p, dims), x, y)
                    for x, y in zip(a, b, strict=True)])
    assert (ref < 0).sum() > 50 and (ref > 0).sum() > 100
    np.testing.assert_allclose(got, ref, atol=5e-5)


def ref_cylinder_sdf(p, r, z0, z1):
    q = np.stack([np.hypot(p[..., 0], p[..., 1]) - r,
                  np.abs(p[..., 2] - (z0 + z1) / 2) - (z1 - z0) / 2], -1)
    return np.linalg.norm(np.maximum(q, 0.0), axis=-1) + np.minimum(q.max(axis=-1), 0.0)


def test_segment_cylinder_distance_matches_dense_search(cm):
    r, z0, z1 = (float(x) for x in cm.held_dims)
    rng = np.random.default_rng(4)
    a, b = random_segments(rng, 400, [-0.25, -0.25, -0.1], [0.25, 0.25, 0.4], 0.6)
    a[:30, :2], b[:30, :2] = 0.0, 0.0  # on the axis
    with jax.enable_x64(True):
        f = jax.jit(jax.vmap(lambda x, y: sdf.segment_cylinder_distance(x, y, r, z0, z1)))
        got = np.asarray(f(a, b))
    ref = np.array([ref_segment_min(lambda p: ref_cylinder_sdf(p, r, z0, z1), x, y)
                    for x, y in zip(a, b, strict=True)])
    assert (ref < 0).sum() > 50 and (ref > 0).sum() > 100
    np.testing.assert_allclose(got, ref, atol=1e-7)


def test_no_nan_in_value_or_gradient_at_degenerate_inputs(cm):
    # points, a segment on the spool axis, a point at the spool's and at the box's centre
    a = np.array([[0, 0, 0], [0, 0, 0], [0, 0, 0.1], [0.5, 0, 0], [0.0725, 0, 0.14]], np.float32)
    b = np.array([[0, 0, 0], [0, 0, 0.3], [0, 0, 0.1], [0.5, 0, 0], [0.0725, 0, 0.14]], np.float32)
    dims = jnp.asarray(cm.spool_dims, jnp.float32)
    for fn in (lambda a, b: sdf.segment_box_distance(a, b, jnp.full(3, 0.5)),
               lambda a, b: sdf.segment_annulus_distance(a, b, dims)):
        val, grads = jax.jit(jax.vmap(jax.value_and_grad(fn, argnums=(0, 1))))(a, b)
        assert np.all(np.isfinite(val)) and all(np.all(np.isfinite(g)) for g in grads)


def test_gradient_finite_for_a_segment_along_a_box_axis():
    # link1's capsule above the pedestal: the segment runs along the box's z axis, 4e-18 m off
    # it in float32 (the arm's base joint at 0). The slab lines' crossings then have
    # denominators ~1e-20 whose squares flush to zero; the (unselected) interior branch must
    # not turn the gradient into NaN. Outside the box the distance is that of the lower end.
    a = jnp.array([3.883902e-18, 3.909660e-18, 0.61], jnp.float32)
    b = jnp.array([-3.883902e-18, -3.909660e-18, 0.52], jnp.float32)
    half = jnp.array([0.3, 0.3, 0.25], jnp.float32)
    val, (ga, gb) = jax.jit(jax.value_and_grad(sdf.segment_box_distance, argnums=(0, 1)))(
        a, b, half)
    np.testing.assert_allclose(float(val), 0.27, atol=1e-6)
    np.testing.assert_allclose(np.asarray(ga), 0.0, atol=1e-6)
    np.testing.assert_allclose(np.asarray(gb), [0.0, 0.0, 1.0], atol=1e-6)


def fd_check(fn, xs, *args, h=1e-6, rtol=1e-5, atol=1e-7):
    """jax.grad of the scalar fn(x, *args) vs central differences, for each row of xs (n, k)."""
    xs = jnp.asarray(xs)
    n, k = xs.shape
    grad = np.asarray(jax.jit(jax.vmap(jax.grad(fn)))(xs, *args))
    steps = h * jnp.eye(k, dtype=xs.dtype)
    moved = jnp.concatenate([xs[:, None] + steps, xs[:, None] - steps], axis=1).reshape(-1, k)
    rep = [jnp.repeat(jnp.asarray(x), 2 * k, axis=0) for x in args]
    vals = np.asarray(jax.jit(jax.vmap(fn))(moved, *rep)).reshape(n, 2, k)
    np.testing.assert_allclose(grad, (vals[:, 0] - vals[:, 1]) / (2 * h), rtol=rtol, atol=atol)
    return grad


def test_primitive_gradients_match_finite_differences(cm):
    boxes = np.array([[0.5, 0.3, 0.4, -0.4, 0.35, 0.5],  # outside
                      [0.1, -0.05, 0.02, -0.2, 0.05, -0.03],  # inside, deepest at a kink
                      [0.6, 0.0, 0.02, -0.7, 0.1, -0.01],  # through
                      [0.05, 0.02, 0.3, 0.06, 0.02, 0.31]])  # nearly a point
    spools = np.array([[0.3, 0.1, 0.4, -0.2, 0.3, 0.5],  # above the top
                       [0.02, 0.01, 0.5, 0.01, 0.0, 0.2],  # down into the hole
                       [0.3, -0.1, 0.1, 0.2, 0.25, 0.2]])  # beside the wall
    with jax.enable_x64(True):
        half = jnp.tile(jnp.array([0.3, 0.2, 0.1]), (len(boxes), 1))
        fd_check(lambda x, h: sdf.segment_box_distance(x[:3], x[3:], h), boxes, half)
        dims = jnp.asarray(cm.spool_dims)
        fd_check(lambda x: sdf.segment_annulus_distance(x[:3], x[3:], dims), spools)
        r, z0, z1 = (float(v) for v in cm.held_dims)
        fd_check(lambda x: sdf.segment_cylinder_distance(x[:3], x[3:], r, z0, z1),
                 spools[[0, 2]])  # outside (inside, t* sits at a kink of the max)


def unique_closest(pairs, margin=2e-3):
    """Indices of configurations whose closest pair is unique by ``margin`` and not touching."""
    flat = np.sort(pairs.reshape(len(pairs), -1), axis=1)
    return np.flatnonzero((flat[:, 1] - flat[:, 0] > margin) & (np.abs(flat[:, 0]) > margin))


def skew(w):
    return np.array([[0.0, -w[2], w[1]], [w[2], 0.0, -w[0]], [-w[1], w[0], 0.0]])


def test_d_min_gradient_through_joint_angles(cell, cm, configs, model64):
    """d(d_min)/dq = jax.grad w.r.t. the poses, chained with MuJoCo's body Jacobians, vs central
    differences of d_min through native forward kinematics, where one pair is closest."""
    model, bodies, dofs = cell.model, np.asarray(cell.ids.arm_bodies), cell.ids.arm_dofs
    closest = model64.reshape(len(model64), -1).argmin(axis=1)
    cap, obs = np.unravel_index(closest, model64.shape[1:])
    moving = cm.cap_body[cap] >= 1  # link1's distances to the pedestal and floor are constant
    inside_spool = (obs == cm.spool_obstacle) & (model64.min(axis=(1, 2)) < 0)
    ok = np.intersect1d(unique_closest(model64, 5e-3), np.flatnonzero(moving & ~inside_spool))
    picks = np.r_[ok[ok < N_RANDOM][:6], ok[ok >= N_RANDOM][-6:]]
    assert len(picks) == 12 and np.any(model64.min(axis=(1, 2))[picks] < 0)
    h, qs, spools = 1e-6, [], []
    for n in picks:
        for sign in (1.0, -1.0):
            qs.extend(configs[0][n] + sign * h * np.eye(6))
            spools.extend([configs[1][n]] * 6)
    q_all, s_all = np.r_[configs[0][picks], qs], np.r_[configs[1][picks], spools]
    data = [native_data(cell, q, sp) for q, sp in zip(q_all, s_all, strict=True)]
    xpos = np.array([d.xpos[bodies] for d in data])
    xmat = np.array([d.xmat[bodies].reshape(-1, 3, 3) for d in data])

    def d_min(p, r, sp):
        return collision.clearance(cm, p, r, sp).d_min

    with jax.enable_x64(True):
        f = jax.jit(jax.vmap(jax.value_and_grad(d_min, argnums=(0, 1))))
        vals, (gp, gr) = jax.tree.map(np.asarray, f(xpos, xmat, s_all))
    moved = vals[len(picks):].reshape(len(picks), 2, 6)
    fd = (moved[:, 0] - moved[:, 1]) / (2 * h)
    for k in range(len(picks)):
        jacp, jacr, g = np.zeros((3, model.nv)), np.zeros((3, model.nv)), np.zeros(6)
        for b, body in enumerate(bodies):
            mujoco.mj_jacBody(model, data[k], jacp, jacr, body)
            g += gp[k, b] @ jacp[:, dofs]
            g += [np.sum(gr[k, b] * (skew(jacr[:, i]) @ xmat[k, b])) for i in dofs]
        np.testing.assert_allclose(g, fd[k], rtol=1e-4, atol=1e-6)
        assert np.linalg.norm(g) > 1e-2


def test_spool_position_gradient(cm, configs, reference, model64):
    j = cm.spool_obstacle
    at_spool = np.arange(N_RANDOM + 100, len(configs[0]))
    ok = at_spool[unique_closest(model64[at_spool][:, :, j])][:4]
    assert len(ok) >= 3

    def fn(spool, xpos, xmat):
        return collision.clearance(cm, xpos, xmat, spool).per_obstacle[j]

    with jax.enable_x64(True):
        g = fd_check(fn, configs[1][ok], reference[0][ok], reference[1][ok])
    assert np.all(np.linalg.norm(g, axis=1) > 0.5)


# --------------------------------------------------------------------------------------
# the certified clearance (broadphase + certificate) against the exact one and native MuJoCo


@pytest.fixture(scope="module")
def certified64(cell, cm, configs, reference):
    """float64 (d_min, spool-excluded d_min, fallback steps) of the certified clearance, default
    and with one exact pair of each kind first (the certificate fails and the loop runs)."""
    few = collision.build(cell, collision.ClearanceConfig(narrow_box=1, narrow_spool=1))

    def one(model, p, r, s):
        c = collision.clearance_certified(model, p, r, s)
        others = jnp.min(c.per_obstacle.at[model.spool_obstacle].set(jnp.inf))
        return c.d_min, others, collision.fallback_steps(model, p, r, s)

    with jax.enable_x64(True):
        return [jax.tree.map(np.asarray, jax.jit(jax.vmap(lambda p, r, s, m=m: one(m, p, r, s)))(
            *reference[:2], configs[1])) for m in (cm, few)]


def test_certified_equals_every_pair_exact(cm, model64, certified64):
    d_ref = model64.min(axis=(1, 2))
    others_ref = np.delete(model64, cm.spool_obstacle, axis=2).min(axis=(1, 2))
    for d, others, _ in certified64:
        np.testing.assert_allclose(d, d_ref, rtol=0, atol=1e-12)
        np.testing.assert_allclose(others, others_ref, rtol=0, atol=1e-12)
        assert np.array_equal(d < 0, d_ref < 0)
    steps = certified64[0][2]
    assert np.mean(steps[:N_RANDOM] == 0) > 0.99  # the default rarely needs the loop ...
    assert np.mean(steps[-N_SPOOL:] > 0) > 0.5  # ... but does with the fingers in the hole
    assert np.sum(certified64[1][2] > 0) > 60  # one pair of each kind often does


def test_certified_agrees_with_mj_geom_distance(cm, certified64, reference, checked):
    mj = checked[0]
    flag = reference[3]
    for d, others, _ in certified64:
        assert np.array_equal(d < 0, mj.min(axis=(1, 2)) < 0)  # no flag disagreement
        assert np.mean((d < 0) == flag) >= 0.999  # native contacts (MuJoCo's own misses aside)
        ref = np.delete(mj, cm.spool_obstacle, axis=2).min(axis=(1, 2))  # boxes + floor: exact
        near = ref < 0.3
        assert near.sum() > 200 and np.abs(others[near] - ref[near]).max() < 1e-3
        ref = mj.min(axis=(1, 2))  # the spool: the annulus against the ring of boxes
        near = ref < 0.3
        assert np.abs(d[near] - ref[near]).max() <= cm.spool_ring_error + 2e-5


def test_certified_d_min_gradient_matches_finite_differences(cell, cm, reference, configs,
                                                             model64, certified64):
    few = collision.build(cell, collision.ClearanceConfig(narrow_box=1, narrow_spool=1))
    ok = unique_closest(model64, 5e-3)
    looped = ok[certified64[1][2][ok] > 0][:4]  # the nearest pair found by the fallback loop
    assert len(looped) >= 2
    picks = np.r_[ok[:4], looped]
    xs = reference[0][picks].reshape(len(picks), -1)

    def fn(model):
        return lambda x, r, s: collision.clearance_certified(model, x.reshape(-1, 3), r, s).d_min

    with jax.enable_x64(True):
        for model in (cm, few):
            g = fd_check(fn(model), xs, reference[1][picks], configs[1][picks], atol=1e-6)
            assert np.all(np.linalg.norm(g, axis=1) > 0.5)


# --------------------------------------------------------------------------------------
# batching, precision, config and errors


def test_vmap_equals_per_element(cm, configs, reference):
    idx = np.arange(0, len(configs[0]), 37)
    xpos, xmat, spool = reference[0][idx], reference[1][idx], configs[1][idx]
    f = jax.jit(lambda p, r, s: collision.clearance(cm, p, r, s))
    batched = jax.vmap(f)(jnp.asarray(xpos), jnp.asarray(xmat), jnp.asarray(spool))
    for k in range(len(idx)):
        one = f(jnp.asarray(xpos[k]), jnp.asarray(xmat[k]), jnp.asarray(spool[k]))
        for x, y in zip(batched, one, strict=True):  # float32: fusion may round differently
            np.testing.assert_allclose(np.asarray(x)[k], np.asarray(y), rtol=0, atol=1e-6)


def test_float32_matches_float64(cm, configs, reference, model64):
    d32 = batch_pairs(cm, reference[0].astype(np.float32), reference[1].astype(np.float32),
                      configs[1].astype(np.float32))
    assert d32.dtype == np.float32
    np.testing.assert_allclose(d32, model64, atol=1e-4)


def test_default_interior_search_equals_every_pair(cell, cm, configs, reference):
    # the default searches the interior of 16 box pairs per configuration; on the test's
    # configurations (a quarter of them colliding) no more segments meet boxes, so the pair
    # matrix is that of the search on all 154 pairs, bit for bit
    every = collision.build(cell, collision.ClearanceConfig(box_inside=len(cm.box_pairs)))
    xpos, xmat = (jnp.asarray(x, jnp.float32) for x in reference[:2])
    spool = jnp.asarray(configs[1], jnp.float32)
    got, ref = batch_pairs(cm, xpos, xmat, spool), batch_pairs(every, xpos, xmat, spool)
    ci, bi = cm.box_pairs[:, 0], cm.box_pairs[:, 1]
    meet = (ref[:, ci, cm.box_obstacle[bi]] + cm.cap_radius[ci] <= 0).sum(axis=1)
    assert 2 <= meet.max() <= cm.box_inside
    np.testing.assert_array_equal(got, ref)


def test_include_spool_flag_and_names(cm, configs, reference):
    n = len(configs[0]) - 1  # tool at the spool
    xpos, xmat, spool = reference[0][n], reference[1][n], configs[1][n]
    c = collision.clearance(cm, xpos, xmat, spool)
    off = collision.clearance(cm, xpos, xmat, spool, include_spool=False)
    assert np.isinf(off.per_obstacle[cm.spool_obstacle])
    np.testing.assert_array_equal(np.delete(off.per_obstacle, cm.spool_obstacle),
                                  np.delete(c.per_obstacle, cm.spool_obstacle))
    names = collision.pair_names(cm, c)
    assert names[0] in cm.capsule_names and names[1] in cm.obstacle_names
    assert float(c.d_min) == float(c.per_obstacle[int(c.obstacle)])
    assert float(c.d_min) == float(collision.pair_distances(cm, xpos, xmat, spool).min())


def test_config_excludes_pairs(cell, cm, reference, configs):
    cfg = collision.ClearanceConfig(exclude=(("er10_link1_*", "*"), ("*", "table_leg_*")))
    small = collision.build(cell, cfg)
    assert len(small.box_pairs) == len(cm.box_pairs) - 2 * 14 - 4 * 9
    full = collision.pair_distances(cm, reference[0][0], reference[1][0], configs[1][0])
    part = collision.pair_distances(small, reference[0][0], reference[1][0], configs[1][0])
    kept = np.isfinite(np.asarray(part))
    assert kept.sum() == len(small.box_pairs) + len(small.plane_pairs) + len(small.spool_pairs)
    np.testing.assert_array_equal(np.asarray(part)[kept], np.asarray(full)[kept])
    with pytest.raises(collision.ClearanceConfigError):
        collision.build(cell, collision.ClearanceConfig(exclude=(("no_such_geom", "*"),)))
    with pytest.raises(collision.ClearanceConfigError):
        collision.ClearanceConfig(spool_samples=2)
    with pytest.raises(collision.ClearanceConfigError, match="box_inside"):
        collision.ClearanceConfig(box_inside=0)


def test_bad_inputs_and_geometry_raise(cell, cm):
    with pytest.raises(collision.ClearanceInputError, match="xpos"):
        collision.clearance(cm, jnp.zeros((6, 3)), jnp.zeros((7, 3, 3)), jnp.zeros(3))
    with pytest.raises(collision.ClearanceInputError, match="spool_pos"):
        collision.clearance(cm, jnp.zeros((7, 3)), jnp.zeros((7, 3, 3)), jnp.zeros(2))
    model = mujoco.MjModel.from_xml_path(str(cell.path))
    model.geom_type[cell.model.geom("pedestal").id] = mujoco.mjtGeom.mjGEOM_SPHERE
    with pytest.raises(collision.ClearanceModelError, match="pedestal"):
        collision.build(dataclasses.replace(cell, model=model))
    model = mujoco.MjModel.from_xml_path(str(cell.path))
    model.geom_size[cell.ids.spool_geoms[3], 0] *= 1.5
    with pytest.raises(collision.ClearanceModelError, match="ring"):
        collision.build(dataclasses.replace(cell, model=model))


def test_docstring_examples_run():
    for module in (arm, broad, certified, sdf):
        result = doctest.testmod(module)
        assert result.failed == 0 and result.attempted > 0
