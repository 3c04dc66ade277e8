"""solve_ik against mink 1.3.0 + daqp, gradients, convergence, singular poses, batch invariance."""

import jax
import jax.numpy as jnp
import mink
import mujoco
import numpy as np
import pytest

from textile_mjx import scene
from textile_mjx.ik import lie, limits, solve, tasks

N_MINK = 500
COSTS = dict(position_cost=1.0, orientation_cost=0.5, lm_damping=1e-2, posture_cost=1e-2,
             damping_cost=1e-3, damping=1e-6)


@pytest.fixture(scope="module")
def spec(cell):
    return solve.default_spec(cell, **COSTS)


@pytest.fixture(scope="module")
def kin(cell):
    return solve.cell_kinematics(cell)


@pytest.fixture(scope="module")
def step(kin, spec):
    return jax.jit(jax.vmap(
        lambda q, quat, pos, qp, dt: solve.solve_ik_qp(kin, spec, q, lie.Pose(quat, pos), qp, dt)))


@pytest.fixture(scope="module")
def cases(cell):
    """Random configurations (15% of joints within 1 mrad of a limit) and targets near FK."""
    m, lo, hi = cell.model, cell.task.joint_lower, cell.task.joint_upper
    rng = np.random.default_rng(0)
    q = rng.uniform(lo, hi, (N_MINK, 6))
    near = rng.random((N_MINK, 6)) < 0.15
    edge = np.where(rng.random((N_MINK, 6)) < 0.5, lo + 1e-3 * rng.random((N_MINK, 6)),
                    hi - 1e-3 * rng.random((N_MINK, 6)))
    q = np.where(near, edge, q)
    qt = np.clip(q + rng.normal(0, 0.3, (N_MINK, 6)), lo, hi)
    d = mujoco.MjData(m)
    quat, pos = np.zeros((N_MINK, 4)), np.zeros((N_MINK, 3))
    for i in range(N_MINK):
        d.qpos[:] = qt[i]
        mujoco.mj_kinematics(m, d)
        pos[i] = d.site_xpos[cell.ids.tcp_site] + rng.normal(0, 0.05, 3)
        mujoco.mju_mat2Quat(quat[i], d.site_xmat[cell.ids.tcp_site])
    posture = np.tile(cell.task.home_qpos, (N_MINK, 1))
    dt = rng.choice([0.002, 0.01, 0.05, 0.2], N_MINK)
    return q, quat, pos, posture, dt


@pytest.fixture(scope="module")
def mink_v(cell, cases):
    m = cell.model
    conf = mink.Configuration(m)
    frame = mink.FrameTask("er10_tcp", "site", position_cost=COSTS["position_cost"],
                           orientation_cost=COSTS["orientation_cost"],
                           lm_damping=COSTS["lm_damping"])
    posture = mink.PostureTask(m, cost=COSTS["posture_cost"])
    damp = mink.DampingTask(m, cost=COSTS["damping_cost"])
    pairs = zip(cell.ids.arm_joints, cell.task.max_joint_speed, strict=True)
    speeds = {m.joint(j).name: v for j, v in pairs}
    lims = [mink.ConfigurationLimit(m, gain=0.95), mink.VelocityLimit(m, speeds)]
    out = []
    for q, quat, pos, qp, dt in zip(*cases, strict=True):
        conf.update(q)
        frame.set_target(mink.SE3(np.concatenate([quat, pos])))
        posture.set_target(qp)
        out.append(mink.solve_ik(conf, [frame, posture, damp], dt, "daqp",
                                 damping=COSTS["damping"], limits=lims))
    return np.array(out)


def _limit_kinds(cell, cases, dq):
    """Per case: is a configuration bound active, is a velocity bound active."""
    q, dt = cases[0], cases[4][:, None]
    lo, hi = -0.95 * (q - cell.task.joint_lower), 0.95 * (cell.task.joint_upper - q)
    vmax = cell.task.max_joint_speed * dt
    cfg = (np.isclose(dq, lo, rtol=0, atol=1e-12) & (lo > -vmax)) | (
        np.isclose(dq, hi, rtol=0, atol=1e-12) & (hi < vmax))
    vel = np.isclose(np.abs(dq), vmax, rtol=0, atol=1e-12)
    return cfg.any(1), vel.any(1)


def test_matches_mink_float64(cell, step, cases, mink_v):
    with jax.enable_x64(True):
        v, sol, feasible = step(*map(jnp.asarray, cases))
        v, dq = np.asarray(v), np.asarray(sol.x)
        assert bool(jnp.all(feasible)) and bool(jnp.all(sol.converged))
    assert np.abs(v - mink_v).max() <= 1e-5
    cfg, vel = _limit_kinds(cell, cases, dq)
    assert cfg.sum() >= 50 and vel.sum() >= 100, (cfg.sum(), vel.sum())


def test_matches_mink_float32(step, cases, mink_v):
    v, sol, _ = step(*(jnp.asarray(a, jnp.float32) for a in cases))
    scale = np.maximum(np.abs(mink_v).max(1, keepdims=True), 1e-3)
    rel = np.abs(np.asarray(v, np.float64) - mink_v) / scale
    assert rel.max() <= 1e-3, np.sort(rel.max(1))[-10:]


def test_limits_as_constraint_match_bounds(cell):
    b = limits.Bounds(jnp.array([-1.0, -2.0]), jnp.array([0.5, 3.0]))
    g, h = limits.as_constraint(b)
    x = jnp.array([0.5, -2.0])
    assert bool(jnp.all(g @ x <= h)) and not bool(jnp.all(g @ (x + 0.1) <= h))


def test_gradient_through_solution_matches_finite_differences(kin, spec, cases):
    q, quat, pos, qp, dt = (a[:8] for a in cases)
    with jax.enable_x64(True):
        w = jnp.asarray(np.random.default_rng(4).normal(size=6))

        def f(qv, pv, qt, post, h):
            return solve.solve_ik(kin, spec, qv, lie.Pose(qt, pv), post, h) @ w

        grad = jax.jit(jax.grad(f, argnums=(0, 1)))
        fj = jax.jit(f)
        rng = np.random.default_rng(5)
        for i in range(8):
            args = (jnp.asarray(q[i]), jnp.asarray(pos[i]))
            rest = (jnp.asarray(quat[i]), jnp.asarray(qp[i]), jnp.asarray(dt[i]))
            grads = grad(*args, *rest)
            for k in range(2):
                d = rng.normal(size=args[k].shape)
                p_, m_ = list(args), list(args)
                p_[k], m_[k] = args[k] + 1e-7 * d, args[k] - 1e-7 * d
                fd = (fj(*p_, *rest) - fj(*m_, *rest)) / 2e-7
                np.testing.assert_allclose(jnp.sum(grads[k] * d), fd, rtol=1e-4, atol=1e-4)


@pytest.fixture(scope="module")
def reach(kin):
    """K-step IK with restarts from the start and home postures: (q, seeds, target, posture)."""
    spec = solve.default_spec(scene.load_scene(), posture_cost=0.0)
    return jax.jit(jax.vmap(lambda seeds, quat, pos, qp: solve.solve_from_seeds(
        kin, spec, seeds, lie.Pose(quat, pos), qp, horizon=5.0, steps=100)))


def _region_targets(cell, n, key):
    p = cell.task.region_1.uniform(key, (n,)).astype(jnp.float32)
    return jax.vmap(lambda x: solve.tool_down_pose(x, cell))(p)


def test_reaches_region_1_tool_down_from_random_starts(cell, kin, reach):
    n = 256
    q0 = np.random.default_rng(6).uniform(cell.task.joint_lower, cell.task.joint_upper, (n, 6))
    home = np.tile(cell.task.home_qpos, (n, 1))
    seeds = jnp.asarray(np.stack([q0, home], axis=1), jnp.float32)
    t = _region_targets(cell, n, jax.random.PRNGKey(0))
    out = reach(seeds, t.quat, t.pos, jnp.asarray(home, jnp.float32))
    assert np.mean(out.reached) >= 0.99
    assert np.all(out.position_error[out.reached] <= 1e-3)
    assert np.all(out.orientation_error[out.reached] <= np.deg2rad(0.5))
    assert np.all(out.q >= cell.task.joint_lower) and np.all(out.q <= cell.task.joint_upper)


def test_reaches_nearby_fk_targets_from_random_starts(cell, kin):
    """Local regime (the env's): random start, target = FK of the start moved <= 0.3 rad/joint."""
    n = 256
    rng = np.random.default_rng(7)
    lo, hi = cell.task.joint_lower, cell.task.joint_upper
    q0 = rng.uniform(lo, hi, (n, 6)).astype(np.float32)
    qt = np.clip(q0 + rng.uniform(-0.3, 0.3, (n, 6)), lo, hi).astype(np.float32)
    t = jax.jit(jax.vmap(lambda q: kin(q)[0]))(jnp.asarray(qt))
    spec = solve.default_spec(cell, posture_cost=0.0)
    run = jax.jit(jax.vmap(lambda q, quat, pos: solve.solve_to_target(
        kin, spec, q, lie.Pose(quat, pos), q, horizon=1.0, steps=20)))
    out = run(jnp.asarray(q0), t.quat, t.pos)
    assert np.mean(out.reached) >= 0.99
    assert np.all(out.q >= lo) and np.all(out.q <= hi)


def test_singular_poses_and_unreachable_targets_stay_finite(cell, kin, spec):
    q = np.zeros((4, 6), np.float32)
    q[1, 4] = 0.0  # wrist singular (J5 = 0: J4 and J6 aligned)
    q[2, 1], q[2, 2] = 0.0, -np.arctan2(0.14, 0.9072)  # outstretched arm (elbow singularity)
    q[3] = cell.task.home_qpos
    far = jnp.array([[4.0, 0.0, 1.0], [0.0, 5.0, 3.0], [1.0, 1.0, 6.0], [-3.0, -3.0, 0.5]],
                    jnp.float32)
    t = jax.vmap(lambda p: solve.tool_down_pose(p, cell))(far)
    run = jax.jit(jax.vmap(lambda q, quat, pos: solve.solve_to_target(
        kin, spec, q, lie.Pose(quat, pos), q, horizon=1.0, steps=20)))
    out = run(jnp.asarray(q), t.quat, t.pos)
    assert np.all(np.isfinite(out.q)) and np.all(out.finite)
    assert not np.any(out.reached)
    assert np.all(out.q >= cell.task.joint_lower) and np.all(out.q <= cell.task.joint_upper)
    # At the singular poses themselves, a step towards a reachable target is finite too.
    here = jax.vmap(lambda qq: kin(qq)[0])(jnp.asarray(q))
    shifted = lie.Pose(here.quat, here.pos + jnp.array([0.01, 0.0, 0.0]))
    v = jax.jit(jax.vmap(lambda qq, quat, pos: solve.solve_ik(kin, spec, qq, lie.Pose(quat, pos),
                                                              qq, 0.01)))(
        jnp.asarray(q), shifted.quat, shifted.pos)
    assert np.all(np.isfinite(v))


def test_batch_1_and_4096_agree(cell, kin, spec):
    n = 4096
    rng = np.random.default_rng(8)
    q = rng.uniform(cell.task.joint_lower, cell.task.joint_upper, (n, 6)).astype(np.float32)
    t = _region_targets(cell, n, jax.random.PRNGKey(3))
    run = jax.jit(jax.vmap(lambda q, quat, pos: solve.solve_to_target(
        kin, spec, q, lie.Pose(quat, pos), q, horizon=0.1, steps=5)))
    big = run(jnp.asarray(q), t.quat, t.pos)
    for i in np.random.default_rng(9).choice(n, 32, replace=False):
        one = run(jnp.asarray(q[i:i + 1]), t.quat[i:i + 1], t.pos[i:i + 1])
        # XLA compiles batch 1 to scalar code and batch 4096 to vector code; on CPU the two
        # may round a transcendental differently in the last bit, so compare to a few ulp.
        np.testing.assert_allclose(one.q[0], big.q[i], rtol=1e-6, atol=1e-6)
        assert bool(one.reached[0]) == bool(big.reached[i])
        np.testing.assert_allclose(one.position_error[0], big.position_error[i], rtol=1e-6)


def test_bad_parameters_raise(cell):
    with pytest.raises(tasks.InvalidTaskError):
        tasks.frame_task(position_cost=-1.0)
    with pytest.raises(tasks.InvalidTaskError):
        tasks.posture_task(cost=1.0, gain=2.0)
    with pytest.raises(limits.InvalidLimitError):
        limits.configuration_limit(cell.task.joint_lower, cell.task.joint_upper, gain=0.0)
    with pytest.raises(limits.InvalidLimitError):
        limits.velocity_limit(np.zeros(6))
