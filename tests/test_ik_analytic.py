"""Closed-form IK (textile_mjx.ik.analytic) and the global solve against native MuJoCo FK.

The reference is MuJoCo's own float64 forward kinematics (``mj_kinematics`` on the cell model),
independent of the chain code the solver uses. x64 is enabled only inside the tests that need it.
"""

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest

from textile_mjx.ik import analytic, chain, global_solve, lie, solve

N_CONTAIN = 1000  # configurations for the containment statistic
N_FK = 300  # configurations whose eight branches are checked by MuJoCo FK
N_GLOBAL = 500  # start/target pairs of the global solve
# Global solve budget (solve_global's defaults): 9 seeds (8 branches + the start), each refined
# by 4 differential-IK QP steps over a 0.1 s horizon (Table 2 speed limits apply).
HORIZON, STEPS = 0.1, 4


@pytest.fixture(scope="module")
def aik(cell):
    return analytic.cell_analytic_ik(cell)


def mj_fk(cell, qs):
    """TCP positions (N, 3) and rotation matrices (N, 3, 3) from MuJoCo (float64)."""
    m, d, sid = cell.model, mujoco.MjData(cell.model), cell.ids.tcp_site
    pos, rot = np.zeros((len(qs), 3)), np.zeros((len(qs), 3, 3))
    for i, q in enumerate(qs):
        d.qpos[:] = q
        mujoco.mj_kinematics(m, d)
        pos[i], rot[i] = d.site_xpos[sid], d.site_xmat[sid].reshape(3, 3)
    return pos, rot


def quats(rot):
    out = np.zeros((len(rot), 4))
    for i, r in enumerate(rot):
        mujoco.mju_mat2Quat(out[i], r.ravel())
    return out


def rot_angle(r, rt):
    """Angle [rad] of r^T rt (..., 3, 3), precise near zero (atan2 of sin and cos parts)."""
    e = np.swapaxes(r, -1, -2) @ rt
    s = 0.5 * np.linalg.norm(np.stack([e[..., 2, 1] - e[..., 1, 2], e[..., 0, 2] - e[..., 2, 0],
                                       e[..., 1, 0] - e[..., 0, 1]], -1), axis=-1)
    c = 0.5 * (np.trace(e, axis1=-2, axis2=-1) - 1.0)
    return np.arctan2(s, c)


def random_q(cell, n, seed):
    return np.random.default_rng(seed).uniform(cell.task.joint_lower, cell.task.joint_upper, (n, 6))


def branches(aik, pos, rot, dtype, q_ref=None):
    """ik_branches for a batch, jitted, in ``dtype`` (x64 on for float64); numpy outputs."""
    with jax.enable_x64(dtype == np.float64):
        ref = np.zeros_like(pos, shape=(len(pos), 6)) + aik.chain.qpos0 if q_ref is None else q_ref
        f = jax.jit(jax.vmap(lambda qu, p, r: analytic.ik_branches(aik, lie.Pose(qu, p), r)))
        out = f(*(jnp.asarray(x, dtype) for x in (quats(rot), pos, ref)))
        return jax.tree.map(np.asarray, out)


def fk_errors(cell, br):
    """Position [m] and rotation [rad] errors (N, 8) of every branch's MuJoCo FK; NaN if invalid."""
    n = br.q.shape[0]
    pos, rot = mj_fk(cell, br.q.reshape(-1, 6).astype(np.float64))
    return pos.reshape(n, 8, 3), rot.reshape(n, 8, 3, 3)


def wrapped(a):
    return (a + np.pi) % (2 * np.pi) - np.pi


# ---------------------------------------------------------------------------------------------
# geometry extraction and structure checks


def test_geometry_matches_mujoco_zero_pose(cell, aik):
    """Shoulder, link vectors and wrist-to-TCP offset equal MuJoCo's joint anchors at qpos0."""
    m, d = cell.model, mujoco.MjData(cell.model)
    mujoco.mj_kinematics(m, d)
    anchor = d.xanchor[np.asarray(cell.ids.arm_joints)]  # (6, 3) world; J5's is the wrist centre
    x, _, z = aik.base_axes
    plane = lambda p: np.array([(p - anchor[0]) @ x, (p - anchor[0]) @ z])  # noqa: E731
    assert np.allclose(aik.shoulder, plane(anchor[1]), atol=1e-12)
    assert np.allclose(aik.upper_arm, plane(anchor[2]) - plane(anchor[1]), atol=1e-12)
    assert np.allclose(aik.forearm, plane(anchor[4]) - plane(anchor[2]), atol=1e-12)
    tcp_rot = d.site_xmat[cell.ids.tcp_site].reshape(3, 3)
    centre = d.site_xpos[cell.ids.tcp_site] + tcp_rot @ aik.wrist_in_tcp
    assert np.allclose(centre, anchor[4], atol=1e-12)
    assert np.allclose(np.abs(aik.signs), 1.0) and aik.elbow_up in (1.0, -1.0)


def _chain(cell):
    return chain.build_chain(cell.model, cell.ids.tcp_site)


def _build(cell, ch):
    return analytic.build_analytic_ik(ch, cell.task.joint_lower, cell.task.joint_upper)


def test_structure_errors(cell):
    ch = _chain(cell)
    off = ch.offset_pos.copy()
    off[5, 1] += 0.01  # J6 axis no longer through the wrist centre
    with pytest.raises(analytic.ArmGeometryError, match="meet"):
        _build(cell, ch._replace(offset_pos=off))
    rot = ch.offset_rot.copy()
    c, s = np.cos(0.1), np.sin(0.1)
    rot[1] = rot[1] @ np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])  # J2 axis turned about z
    with pytest.raises(analytic.ArmGeometryError, match="J2 and J3"):
        _build(cell, ch._replace(offset_rot=rot))
    with pytest.raises(analytic.ArmGeometryError, match="5 joints"):
        _build(cell, ch._replace(**{k: getattr(ch, k)[:5] for k in (
            "offset_pos", "offset_rot", "axis", "axis_skew", "anchor", "qpos0")}))


@pytest.mark.parametrize("joint", [0, 2, 5])
def test_flipped_axis_is_derived_not_assumed(cell, joint):
    """A hinge with the opposite sign is still this kind of arm; its IK stays exact (float64)."""
    ch = _chain(cell)
    axis, skew = ch.axis.copy(), ch.axis_skew.copy()
    axis[joint], skew[joint] = -axis[joint], -skew[joint]
    flipped = ch._replace(axis=axis, axis_skew=skew)
    aik = _build(cell, flipped)  # raises if its own FK check fails
    q = random_q(cell, 20, 7)
    with jax.enable_x64(True):
        frames = jax.vmap(lambda x: chain.link_frames(flipped, x))(jnp.asarray(q))
        pos, rot = np.asarray(frames.site_pos), np.asarray(frames.site_rot)
    br = branches(aik, pos, rot, np.float64)
    assert np.abs(wrapped(br.q - q[:, None])).max(-1).min(-1).max() < 1e-9


# ---------------------------------------------------------------------------------------------
# the closed-form solutions


@pytest.mark.parametrize("dtype,tol", [(np.float64, 1e-8), (np.float32, 1e-4)])
def test_fk_of_every_valid_branch_is_the_target(cell, aik, dtype, tol):
    q = random_q(cell, N_FK, 1)
    pos, rot = mj_fk(cell, q)
    br = branches(aik, pos, rot, dtype)
    assert np.isfinite(br.q).all() and br.valid.any(axis=1).all()
    bpos, brot = fk_errors(cell, br)
    pe = np.linalg.norm(bpos - pos[:, None], axis=-1)
    oe = rot_angle(brot, rot[:, None])
    assert pe[br.valid].max() < tol and oe[br.valid].max() < tol
    # reachable but out of range: still exact solutions (only the joint limit fails)
    other = br.reachable & ~br.within_limits
    assert other.any() and pe[other].max() < tol and oe[other].max() < tol
    lo, hi = cell.task.joint_lower, cell.task.joint_upper
    inside = (br.q >= lo - 1e-6) & (br.q <= hi + 1e-6)
    assert np.array_equal(inside.all(-1), br.within_limits)


def test_solutions_contain_the_configuration(cell, aik):
    """FK(q*) of random in-range q*: a valid branch equals q* modulo 2 pi (float64).

    A random q* has |J5| > 0 almost surely, so there is no exception here; at J5 = 0 exactly only
    J4 + J6 is determined (see the singular test), and J4 is then taken from ``q_ref``.
    """
    q = random_q(cell, N_CONTAIN, 2)
    pos, rot = mj_fk(cell, q)
    br = branches(aik, pos, rot, np.float64)
    miss = np.where(br.valid, np.abs(wrapped(br.q - q[:, None])).max(-1), np.inf).min(-1)
    assert np.mean(miss < 1e-8) >= 0.999
    # with q_ref = q*, the 2 pi copy chosen (J6 spans four turns) is q* itself
    br = branches(aik, pos, rot, np.float64, q_ref=q)
    exact = np.where(br.valid, np.abs(br.q - q[:, None]).max(-1), np.inf).min(-1)
    assert np.mean(exact < 1e-8) >= 0.999
    # the eight branches are distinct solutions (the multiple-solution conflict): >= 2 valid
    assert np.mean(br.valid.sum(-1) >= 2) > 0.9


def _singular_cases(cell, aik):
    """Wrist singular (J5 = 0), outstretched elbow, wrist centre on the J1 axis, unreachable."""
    q_wrist = np.array([0.3, -0.4, 0.5, 1.2, 0.0, -2.0])
    bend = np.arctan2(-aik.forearm[1], aik.forearm[0]) - np.arctan2(-aik.upper_arm[1],
                                                                     aik.upper_arm[0])
    q_stretch = np.array([-0.5, -0.3, -bend * aik.signs[1], 0.4, 0.7, 0.1])
    pos, rot = mj_fk(cell, np.stack([q_wrist, q_stretch]))
    down = np.asarray(cell.task.home_tcp_rot)
    axis_pos = aik.base_origin + [0.0, 0.0, 1.6] - down @ aik.wrist_in_tcp
    far = aik.base_origin + [4.0, 1.0, 0.5]
    return (np.concatenate([pos, [axis_pos, far]]), np.concatenate([rot, [down, down]]),
            np.stack([q_wrist, q_stretch]))


@pytest.mark.parametrize("dtype,tol,stretch_tol", [(np.float64, 1e-8, 1e-6),
                                                   (np.float32, 1e-4, 3e-3)])
def test_singular_and_unreachable_targets_are_finite_and_flagged(cell, aik, dtype, tol,
                                                                 stretch_tol):
    """No NaN; exact FK for every reachable branch; the unreachable target flagged.

    At the outstretched elbow ``acos`` near 1 turns the rounding of the target into an angle
    error ~ sqrt(eps) (J3 to ``stretch_tol``) while the pose itself stays exact."""
    pos, rot, q = _singular_cases(cell, aik)
    ref = np.concatenate([q, np.zeros((2, 6))])
    br = branches(aik, pos, rot, dtype, q_ref=ref)
    assert np.isfinite(br.q).all()
    assert br.valid[:2].any(axis=1).all() and br.reachable[2].all() and not br.reachable[3].any()
    bpos, brot = fk_errors(cell, br)
    ok = br.reachable
    assert np.linalg.norm(bpos - pos[:, None], axis=-1)[ok].max() < tol
    assert rot_angle(brot, rot[:, None])[ok].max() < tol
    # J5 = 0: J4 comes from q_ref, so q* itself is recovered; outstretched: q* recovered
    miss = np.abs(br.q[:2] - q[:, None]).max(-1).min(-1)
    assert miss[0] < tol and miss[1] < stretch_tol


def test_vmap_equals_per_element(cell, aik):
    q = random_q(cell, 8, 3)
    pos, rot = mj_fk(cell, q)
    qu = jnp.asarray(quats(rot), jnp.float32)
    p = jnp.asarray(pos, jnp.float32)
    one = jax.jit(lambda a, b: analytic.ik_branches(aik, lie.Pose(a, b)))
    batch = jax.jit(jax.vmap(lambda a, b: analytic.ik_branches(aik, lie.Pose(a, b))))(qu, p)
    for i in range(len(q)):
        single = one(qu[i], p[i])
        assert np.allclose(batch.q[i], single.q, atol=1e-5)
        assert np.array_equal(batch.valid[i], single.valid)


# ---------------------------------------------------------------------------------------------
# the global solve


@pytest.fixture(scope="module")
def global_fn(cell, aik):
    kin, spec = solve.cell_kinematics(cell), solve.default_spec(cell)
    home = jnp.asarray(cell.task.home_qpos, jnp.float32)

    def run(q, quat, pos):
        target = lie.Pose(quat, pos)
        return global_solve.solve_global(kin, spec, aik, q, target, home, HORIZON, STEPS)

    return run


N_SAME = 16  # extra cases whose start is itself a solution; one more case is out of reach


@pytest.fixture(scope="module")
def global_cases(cell, aik, global_fn):
    """Random in-range starts to FK targets of random in-range configurations (N_GLOBAL), then
    N_SAME starts that solve their target, then one unreachable target; one jitted batch."""
    q_start, q_goal = random_q(cell, N_GLOBAL, 4), random_q(cell, N_GLOBAL, 5)
    q_same = random_q(cell, N_SAME + 1, 6)
    q_start, q_goal = np.concatenate([q_start, q_same]), np.concatenate([q_goal, q_same])
    pos, rot = mj_fk(cell, q_goal)
    pos[-1] = aik.base_origin + [4.0, 1.0, 0.5]
    args = [jnp.asarray(x, jnp.float32) for x in (q_start, quats(rot), pos)]
    out = jax.tree.map(np.asarray, jax.jit(jax.vmap(global_fn))(*args))
    return q_start, pos, rot, out, args


def test_solve_global_reaches_random_fk_targets(cell, global_cases):
    """>= 99% within 1 mm / 0.5 deg from random starts (single-start differential IK: ~45%)."""
    _, pos, rot, out, _ = global_cases
    pos, rot, out = pos[:N_GLOBAL], rot[:N_GLOBAL], jax.tree.map(lambda a: a[:N_GLOBAL], out)
    assert np.isfinite(out.q).all() and out.finite.all()
    assert np.mean(out.reached) >= 0.99
    # the reported errors are MuJoCo's (float64 FK of the returned angles)
    fpos, frot = mj_fk(cell, out.q.astype(np.float64))
    ok = out.reached
    assert np.linalg.norm(fpos - pos, axis=-1)[ok].max() < 1e-3 + 1e-5
    assert rot_angle(frot, rot)[ok].max() < np.deg2rad(0.5) + 1e-5
    lo, hi = cell.task.joint_lower, cell.task.joint_upper
    assert ((out.q >= lo - 1e-5) & (out.q <= hi + 1e-5)).all()


def test_solve_global_prefers_the_solution_closest_to_the_start(cell, aik, global_cases):
    """The chosen solution is no farther from the start than any valid closed-form branch;
    a start that solves its target is kept."""
    q_start, pos, rot, out, _ = global_cases
    br = branches(aik, pos, rot, np.float32, q_ref=q_start)
    nearest = np.where(br.valid, np.linalg.norm(br.q - q_start[:, None], axis=-1), np.inf).min(-1)
    chosen = np.linalg.norm(out.q - q_start, axis=-1)
    assert (chosen[out.reached] <= nearest[out.reached] + 1e-3).all()
    same = slice(N_GLOBAL, N_GLOBAL + N_SAME)
    assert out.reached[same].all() and np.abs(out.q[same] - q_start[same]).max() < 1e-3


def test_solve_global_unreachable_and_vmap_equals_per_element(global_fn, global_cases):
    _, _, _, out, args = global_cases
    assert not out.reached[-1] and np.isfinite(out.q[-1]).all()
    assert np.isfinite(out.position_error).all() and np.isfinite(out.orientation_error).all()
    one = jax.jit(global_fn)
    for i in (0, 1, 2, N_GLOBAL, N_GLOBAL + N_SAME):
        single = one(*(a[i] for a in args))
        assert np.allclose(out.q[i], single.q, atol=1e-4)
        assert out.reached[i] == bool(single.reached)
