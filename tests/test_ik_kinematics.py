"""Chain and MJX kinematics against native MuJoCo; Jacobians against finite differences; lie ops
against mink's SE3 (float64)."""

import jax
import jax.numpy as jnp
import mink
import mujoco
import numpy as np
import pytest

from textile_mjx.ik import chain, kinematics, lie, tasks


@pytest.fixture(scope="module")
def configs(cell):
    rng = np.random.default_rng(0)
    return rng.uniform(cell.task.joint_lower, cell.task.joint_upper, (50, 6))


def _mujoco_site(cell, q):
    m, d = cell.model, mujoco.MjData(cell.model)
    d.qpos[:] = q
    mujoco.mj_kinematics(m, d)
    mujoco.mj_comPos(m, d)
    jp, jr = np.zeros((3, m.nv)), np.zeros((3, m.nv))
    mujoco.mj_jacSite(m, d, jp, jr, cell.ids.tcp_site)
    s = cell.ids.tcp_site
    return d.site_xpos[s].copy(), d.site_xmat[s].reshape(3, 3).copy(), np.vstack([jp, jr])


@pytest.mark.parametrize("backend", ["chain", "mjx"])
def test_backend_matches_mujoco(cell, configs, backend):
    with jax.enable_x64(True):
        kin = jax.jit(jax.vmap(kinematics.make_kinematics(cell.model, cell.ids.tcp_site, backend)))
        pose, jac = kin(jnp.asarray(configs))
        for i, q in enumerate(configs):
            pos, rot, jref = _mujoco_site(cell, q)
            np.testing.assert_allclose(pose.pos[i], pos, atol=1e-9)
            np.testing.assert_allclose(lie.quat_to_mat(pose.quat[i]), rot, atol=1e-9)
            np.testing.assert_allclose(jac[i], jref, atol=1e-9)


def test_chain_float32_within_1e6_m(cell, configs):
    kin = jax.jit(jax.vmap(kinematics.make_kinematics(cell.model, cell.ids.tcp_site)))
    pose, _ = kin(jnp.asarray(configs, jnp.float32))
    ref = np.stack([_mujoco_site(cell, q)[0] for q in configs])
    assert np.abs(np.asarray(pose.pos, np.float64) - ref).max() < 1e-6 * 4  # float32 at ~2 m


def test_chain_jacobian_finite_differences(cell, configs):
    with jax.enable_x64(True):
        kin = kinematics.make_kinematics(cell.model, cell.ids.tcp_site)
        h = 1e-6
        for q in configs[:10]:
            pose, jac = kin(jnp.asarray(q))
            for k in range(6):
                dq = np.zeros(6)
                dq[k] = h
                p1, p0 = kin(jnp.asarray(q + dq))[0], kin(jnp.asarray(q - dq))[0]
                lin = (p1.pos - p0.pos) / (2 * h)
                rel = lie.quat_mul(p1.quat, lie.quat_conj(p0.quat))  # world-frame rotation
                ang = lie.so3_log(rel) / (2 * h)
                np.testing.assert_allclose(lin, jac[:3, k], atol=1e-7)
                np.testing.assert_allclose(ang, jac[3:, k], atol=1e-7)


def test_frame_jacobian_finite_differences(cell, configs):
    with jax.enable_x64(True):
        kin = kinematics.make_kinematics(cell.model, cell.ids.tcp_site)
        rng = np.random.default_rng(3)
        h = 1e-6
        for q in configs[:10]:
            qt = np.clip(q + rng.normal(0, 0.5, 6), cell.task.joint_lower, cell.task.joint_upper)
            target = kin(jnp.asarray(qt))[0]
            jac = tasks.frame_jacobian(*kin(jnp.asarray(q)), target)
            err = lambda x, t=target: tasks.frame_error(kin(x)[0], t)  # noqa: E731
            fd = np.stack([(err(jnp.asarray(q + h * e)) - err(jnp.asarray(q - h * e))) / (2 * h)
                           for e in np.eye(6)], axis=1)
            np.testing.assert_allclose(jac, fd, atol=1e-6)


def test_se3_log_and_jlog_match_mink():
    rng = np.random.default_rng(1)
    with jax.enable_x64(True):
        for scale in (1e-7, 1e-3, 0.3, 0.99, 1.01, 2.0, 3.1):
            for _ in range(20):
                w = rng.normal(size=3)
                w = scale * w / np.linalg.norm(w)
                t = mink.SE3.exp(np.concatenate([rng.normal(size=3), w]))
                pose = lie.Pose(jnp.asarray(t.wxyz_xyz[:4]), jnp.asarray(t.wxyz_xyz[4:]))
                xi = lie.se3_log(pose)
                np.testing.assert_allclose(xi, t.log(), atol=1e-10)
                if scale > 1e-5:  # below, mink replaces Jlog by the identity (we keep the series)
                    np.testing.assert_allclose(lie.se3_ljacinv(-xi), t.jlog(), atol=1e-9)


def test_lie_gradients_finite_at_identity():
    with jax.enable_x64(True):
        f = lambda x: jnp.sum(lie.se3_ljacinv(x)) + jnp.sum(  # noqa: E731
            lie.se3_log(lie.Pose(lie.axis_angle_quat(jnp.array([0.0, 0.0, 1.0]), x[3]), x[:3])))
        g = jax.grad(f)(jnp.zeros(6))
        assert np.all(np.isfinite(g))


def test_mat_to_quat_round_trip():
    rng = np.random.default_rng(2)
    q = rng.normal(size=(200, 4))
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    with jax.enable_x64(True):
        back = np.asarray(lie.mat_to_quat(lie.quat_to_mat(jnp.asarray(q))))
    np.testing.assert_allclose(np.abs(np.sum(back * q, axis=1)), 1.0, atol=1e-12)
    assert np.all(back[:, 0] >= 0)


def test_bad_inputs_raise(cell):
    with pytest.raises(kinematics.UnknownBackendError):
        kinematics.make_kinematics(cell.model, cell.ids.tcp_site, "pinocchio")
    with pytest.raises(chain.ChainError):
        chain.build_chain(cell.model, cell.model.nsite + 3)
    with pytest.raises(chain.ChainError):
        chain.build_chain(cell.model, cell.ids.site_A)  # a world site: no joint moves it
