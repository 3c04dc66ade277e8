"""The cell twin: MJCF loading, Table 2 limits, MJX vs MuJoCo, the task geometry of Section 6.2."""

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest
from mujoco import mjx

from textile_mjx import native, scene

# Table 2 of the paper, typed once here as the independent reference.
TABLE2_RANGE_DEG = [(-175, 175), (-142, 64), (-81, 165), (-178, 178), (-128, 128), (-720, 720)]
TABLE2_SPEED_DEG_S = [170, 150, 146, 360, 360, 550]
A_PAPER = [1.3019, 0.0319, 1.5801]
B_PAPER = [0.7500, -1.3000, 1.2000]


@pytest.fixture(scope="module")
def follower(cell):
    return native.MinkFollower(cell)


def _is_vertical_down(cell, q, tol_deg=0.5):
    data = cell.make_data(q)
    z = data.site_xmat[cell.ids.tcp_site].reshape(3, 3)[:, 2]
    return np.degrees(np.arccos(np.clip(-z[2], -1, 1))) < tol_deg


def _within_limits(cell, q):
    return np.all(q >= cell.task.joint_lower - 1e-9) and np.all(q <= cell.task.joint_upper + 1e-9)


def test_arm_alone_and_cell_load_in_mujoco_and_mjx(cell):
    arm = scene.load_model(scene.ARM_XML)
    assert arm.nq == 6 and arm.nu == 6
    assert cell.model.nq == 6 and cell.model.nmocap == 1
    mx = cell.mjx_model
    assert mx.nq == 6 and mx.ngeom == cell.model.ngeom


def test_joint_ranges_speeds_and_masses_follow_tables(cell):
    np.testing.assert_allclose(np.degrees(cell.task.joint_lower), [r[0] for r in TABLE2_RANGE_DEG])
    np.testing.assert_allclose(np.degrees(cell.task.joint_upper), [r[1] for r in TABLE2_RANGE_DEG])
    np.testing.assert_allclose(np.degrees(cell.task.max_joint_speed), TABLE2_SPEED_DEG_S)
    # position actuators span the joint ranges
    np.testing.assert_allclose(cell.model.actuator_ctrlrange[cell.ids.arm_actuators],
                               cell.model.jnt_range[cell.ids.arm_joints])
    arm_mass = cell.model.body_mass[cell.ids.arm_bodies].sum()
    base_mass = cell.model.body(f"{scene.ARM_PREFIX}base").mass[0]
    assert arm_mass + base_mass == pytest.approx(221.0)  # Table 1
    assert cell.task.payload_kg == 10.0


def test_reach_to_wrist_centre_is_table1(cell):
    """Outstretched arm: the wrist centre is 2.019 m from the J1 axis (Table 1)."""
    model = cell.model
    data = mujoco.MjData(model)
    # J2 = -90 deg tilts the upper arm forward to horizontal; J3 raises the forearm until the line
    # from the elbow to the wrist centre (a3 = 0.140 m up, d4 = 0.9072 m along) continues it
    data.qpos[:] = 0.0
    data.qpos[1] = -np.pi / 2
    a3, d4 = 0.140, 0.9072
    data.qpos[2] = np.pi / 2 - np.arctan2(a3, d4)
    mujoco.mj_kinematics(model, data)
    wrist = data.xpos[model.body(f"{scene.ARM_PREFIX}link5").id]
    base = data.xpos[model.body(f"{scene.ARM_PREFIX}link1").id]
    assert np.hypot(*(wrist - base)[:2]) == pytest.approx(2.019, abs=2e-4)


def test_mjx_kinematics_equals_mujoco(cell):
    model, mx = cell.model, cell.mjx_model
    rng = np.random.default_rng(0)
    qs = rng.uniform(cell.task.joint_lower, cell.task.joint_upper, size=(128, 6))

    def site_poses(q):
        d = mjx.kinematics(mx, mjx.make_data(mx).replace(qpos=q))
        return d.site_xpos, d.site_xmat, d.xpos

    pos, mat, xpos = jax.jit(jax.vmap(site_poses))(jnp.asarray(qs, jnp.float32))
    data = mujoco.MjData(model)
    for i, q in enumerate(qs):
        data.qpos[:] = q
        mujoco.mj_kinematics(model, data)
        np.testing.assert_allclose(pos[i], data.site_xpos, atol=1e-5)
        np.testing.assert_allclose(xpos[i], data.xpos, atol=1e-5)
        np.testing.assert_allclose(mat[i].reshape(-1, 9), data.site_xmat, atol=1e-5)


def test_task_points_match_the_paper(cell):
    np.testing.assert_allclose(cell.task.A, A_PAPER, atol=1e-9)
    np.testing.assert_allclose(cell.task.B, B_PAPER, atol=1e-9)
    assert cell.task.region_1.contains(cell.task.B)
    assert cell.task.region_2.contains(cell.task.C)
    # |A - B| is 1.491 m, not the 0.7228 m the paper states (docs/twin.md): >= 50 steps of 0.03 m
    dist = np.linalg.norm(cell.task.A - cell.task.B)
    assert dist == pytest.approx(1.491, abs=1e-3)
    assert int(np.ceil(dist / 0.03)) == 50


def test_home_puts_tool_at_A_vertical_down_collision_free(cell):
    q = cell.task.home_qpos
    data = cell.make_data(q)
    np.testing.assert_allclose(data.site_xpos[cell.ids.tcp_site], cell.task.A, atol=1e-6)
    assert _is_vertical_down(cell, q, tol_deg=1e-3)
    assert _within_limits(cell, q)
    assert native.arm_contacts(cell, q) == []


def test_tool_reaches_B_vertical_down_collision_free(cell, follower):
    q, err = follower.reach(cell.task.B, cell.task.home_qpos)
    data = cell.make_data(q)
    np.testing.assert_allclose(data.site_xpos[cell.ids.tcp_site], cell.task.B, atol=1e-4)
    assert err < 1e-4 and _is_vertical_down(cell, q) and _within_limits(cell, q)
    assert native.arm_contacts(cell, q) == []


def test_straight_line_A_to_B_hits_a_beam(cell, follower):
    targets = native.densify([cell.task.A, cell.task.B], step=0.01)
    qs, errs = follower.follow(targets, cell.task.home_qpos)
    assert errs.max() < 1e-3  # the IK tracks the line: the collision is the line's, not IK's
    hits = [c for q in qs for c in native.arm_contacts(cell, q)]
    assert hits, "the straight A->B line must collide"
    beams = {cell.model.geom(g).name for g in cell.ids.beam_geoms}
    assert hits[0].env_geom in beams
    assert all(c.env_geom in beams for c in hits)


def _paper_route(cell):
    """The paper's moves: short -x, then -y (above the cross beam), then -x, then down onto B."""
    a, b = cell.task.A, cell.task.B
    x_clear = 1.10
    return np.array([a, [x_clear, a[1], a[2]], [x_clear, b[1], a[2]], [b[0], b[1], a[2]], b])


def test_paper_route_reaches_B_collision_free(cell, follower):
    targets = native.densify(_paper_route(cell), step=0.01)
    qs, errs = follower.follow(targets, cell.task.home_qpos)
    assert errs.max() < 1e-3
    for q in qs:
        assert _within_limits(cell, q)
        assert native.arm_contacts(cell, q) == []
    data = cell.make_data(qs[-1])
    np.testing.assert_allclose(data.site_xpos[cell.ids.tcp_site], cell.task.B, atol=1e-4)


def test_route_without_the_first_short_x_move_hits_the_right_post(cell, follower):
    a, b = cell.task.A, cell.task.B
    route = np.array([a, [a[0], b[1] + 0.3, a[2]]])  # straight -y from A
    qs, _ = follower.follow(native.densify(route, step=0.01), cell.task.home_qpos)
    hits = {c.env_geom for q in qs for c in native.arm_contacts(cell, q)}
    assert "beam_post_right" in hits


def _region_samples(region, n, seed):
    lo, hi = region.lo, region.hi
    corners = np.array([[x, y, lo[2]] for x in (lo[0], hi[0]) for y in (lo[1], hi[1])])
    rand = np.random.default_rng(seed).uniform(lo, hi, size=(n, 3))
    return np.concatenate([corners, [region.center], rand])


def test_region_1_is_reachable_vertical_down_with_the_spool_there(cell, follower):
    # home -> above the sample at A's height -> down onto it (the paper's final approach)
    for b in _region_samples(cell.task.region_1, 8, seed=1):
        spool = b - cell.task.spool_to_B
        above = np.array([b[0], b[1], cell.task.A[2]])
        q_above, _ = follower.reach(above, cell.task.home_qpos)
        q, err = follower.reach(b, q_above)
        assert err < 1e-4, b
        assert _is_vertical_down(cell, q) and _within_limits(cell, q)
        assert native.arm_contacts(cell, q, spool_pos=spool) == [], b


def test_region_2_is_reachable_vertical_down(cell, follower):
    for c in _region_samples(cell.task.region_2, 4, seed=2):
        q, err = follower.reach(c, cell.task.home_qpos)
        assert err < 1e-4 and _is_vertical_down(cell, q) and _within_limits(cell, q), c
        assert native.arm_contacts(cell, q) == [], c


def test_missing_or_malformed_mjcf_raises_named_errors(tmp_path):
    with pytest.raises(scene.MJCFNotFoundError):
        scene.load_scene(tmp_path / "absent.xml")
    bad = tmp_path / "bad.xml"
    bad.write_text("<mujoco><worldbody><body><geom type='sphere'/></worldbody></mujoco>")
    with pytest.raises(scene.MJCFParseError, match="bad.xml"):
        scene.load_scene(bad)
    no_arm = tmp_path / "no_arm.xml"
    no_arm.write_text("<mujoco><worldbody><geom type='plane' size='1 1 1'/></worldbody></mujoco>")
    with pytest.raises(scene.MissingNameError, match="er10_joint1"):
        scene.load_scene(no_arm)


def test_scene_doctests():
    import doctest

    for module in (scene, native):
        result = doctest.testmod(module)
        assert result.failed == 0 and result.attempted > 0
