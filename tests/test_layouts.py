"""Cell layouts: the seeded draw keeps its ranges, and the JAX clearance on a layout is native
MuJoCo's ``mj_geomDistance`` on the same layout built in the MJCF model."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest

from textile_mjx import collision, layouts, native, scene


@pytest.fixture(scope="module")
def cell():
    return scene.load_scene()


@pytest.fixture(scope="module")
def cm(cell):
    return collision.build(cell)


def _draw(cm, n, cfg=None, seed=0):
    cfg = layouts.LayoutConfig() if cfg is None else cfg
    table, slots = layouts.table(cm), len(layouts.slots(cm))
    keys = jax.random.split(jax.random.PRNGKey(seed), n)
    spool_xy = jax.random.uniform(jax.random.PRNGKey(seed + 1), (n, 2), minval=jnp.array(
        [0.6, -1.4]), maxval=jnp.array([0.9, -1.2]))  # Region 1
    fn = jax.jit(jax.vmap(lambda k, p: layouts.sample(k, cfg, table, p, slots)))
    return fn(keys, spool_xy), np.asarray(spool_xy), table


def test_a_drawn_layout_stands_on_the_table_clear_of_the_spool(cm):
    cfg = layouts.LayoutConfig(min_boxes=1, max_boxes=4)
    lay, spool_xy, table = _draw(cm, 512, cfg)
    center, half, yaw, active = (np.asarray(a) for a in lay)
    count = active.sum(1)
    assert count.min() >= 1 and count.max() == 4 and set(np.unique(count)) == {1, 2, 3, 4}
    on = active
    np.testing.assert_allclose((center[..., 2] - half[..., 2])[on], table.top, atol=1e-6)
    assert np.all((half[on] >= np.array(cfg.half_lo) - 1e-7)
                  & (half[on] <= np.array(cfg.half_hi) + 1e-7))
    # every corner of every footprint on the table top (float64 corners, independent of the code)
    c, s = np.cos(yaw), np.sin(yaw)
    for sx in (-1, 1):
        for sy in (-1, 1):
            x = center[..., 0] + c * sx * half[..., 0] - s * sy * half[..., 1]
            y = center[..., 1] + s * sx * half[..., 0] + c * sy * half[..., 1]
            assert np.all((x[on] >= table.lo[0] - 1e-6) & (x[on] <= table.hi[0] + 1e-6))
            assert np.all((y[on] >= table.lo[1] - 1e-6) & (y[on] <= table.hi[1] + 1e-6))
    # the spool's axis at least its radius + spool_gap from every footprint: sampled points
    u = np.linspace(-1, 1, 41)
    gx, gy = np.meshgrid(u, u)
    for i, k in zip(*np.nonzero(on), strict=True):
        px = center[i, k, 0] + c[i, k] * gx * half[i, k, 0] - s[i, k] * gy * half[i, k, 1]
        py = center[i, k, 1] + s[i, k] * gx * half[i, k, 0] + c[i, k] * gy * half[i, k, 1]
        gap = np.hypot(px - spool_xy[i, 0], py - spool_xy[i, 1]).min()
        assert gap >= table.spool_radius + cfg.spool_gap - 1e-5
    # boxes left out are parked; the same key draws the same layout
    np.testing.assert_allclose(center[~on], np.broadcast_to(layouts.PARK, center[~on].shape))
    again, _, _ = _draw(cm, 512, cfg)
    assert all(np.array_equal(np.asarray(a), np.asarray(b)) for a, b in zip(again, lay,
                                                                            strict=True))


def test_the_paper_layout_is_the_cell(cm):
    same = layouts.clearance_model(cm, layouts.paper_layout(cm))
    for name in ("box_center", "box_half", "box_rot"):
        np.testing.assert_allclose(np.asarray(getattr(same, name)), getattr(cm, name), atol=1e-6)


def test_clearance_on_a_layout_is_mujocos_on_the_same_layout(cell, cm):
    """Per slot box, the exact clearance equals ``mj_geomDistance`` over the arm's collision
    geoms in the MJCF model with the layout's geoms; the certified d_min equals the exact one.
    Arm configurations: the tool over every drawn box and over the spool (native mink IK)."""
    lay, spool_xy, table = _draw(cm, 3, layouts.LayoutConfig(min_boxes=3), seed=4)
    ik = native.MinkFollower(cell)
    slot_obstacles = [int(cm.box_obstacle[i]) for i in layouts.slots(cm)]
    def both(one, xpos, xmat, spool):  # one program for every layout (the boxes traced)
        moved = layouts.clearance_model(cm, one)
        return (collision.clearance(moved, xpos, xmat, spool),
                collision.clearance_certified(moved, xpos, xmat, spool))

    both = jax.jit(both)
    checked = 0
    for n in range(3):
        one = layouts.Layout(*(a[n] for a in lay))
        model = layouts.mujoco_model(cell.model, cm, one)
        data = mujoco.MjData(model)
        spool = np.array([*spool_xy[n], table.top])
        data.mocap_pos[cell.ids.spool_mocap] = spool
        active = np.asarray(one.active)
        targets = [np.asarray(one.center)[k] + [0, 0, np.asarray(one.half)[k, 2] + h]
                   for k in np.flatnonzero(active) for h in (0.05, 0.15)]
        targets.append(spool + [0, 0, 0.32])
        q = cell.task.home_qpos
        for target in targets:
            q, _ = ik.reach(target, q)
            data.qpos[cell.ids.arm_qpos] = q
            mujoco.mj_kinematics(model, data)
            xpos, xmat = collision.arm_poses(cm, data.xpos, data.xmat)
            spool_pos = jnp.asarray(data.xpos[cell.ids.spool_body])
            exact, fast = both(one, xpos, xmat, spool_pos)
            assert float(fast.d_min) == pytest.approx(float(exact.d_min), abs=1e-6)
            per = np.asarray(exact.per_obstacle)
            for k, o in enumerate(slot_obstacles):
                g = cm.obstacle_geoms[o][0]
                if not active[k]:
                    assert per[o] > 5.0  # parked below the floor
                    continue
                ref = min(mujoco.mj_geomDistance(model, data, int(a), g, 10.0, None)
                          for a in cell.ids.arm_collision_geoms)
                if ref > 0:  # separated pairs: exact (deep penetrations differ, see clearance)
                    assert per[o] == pytest.approx(ref, abs=1e-5), (n, k)
                    checked += 1
    assert checked >= 20


def test_boxes_keep_clear_of_the_arm_at_its_goal(cell, cm):
    """Given the arm's capsules at a goal configuration, every drawn box is at least
    ``goal_gap`` from it: the capsule-box distance of ``box_clearance`` equals MuJoCo's
    ``mj_geomDistance`` on the rebuilt model, and without the condition some boxes are
    nearer (the draws are of tall boxes right next to the spool, under the arm)."""
    data = mujoco.MjData(cell.model)
    b = np.asarray(cell.task.B)
    q, _ = native.MinkFollower(cell).reach(b, cell.task.home_qpos)
    data.qpos[cell.ids.arm_qpos] = q
    mujoco.mj_kinematics(cell.model, data)
    xpos, xmat = collision.arm_poses(cm, data.xpos, data.xmat)
    caps = layouts.Capsules(*collision.capsules(cm, xpos, xmat))
    assert caps.ends.shape == (len(cm.capsule_names), 2, 3)
    cfg = layouts.LayoutConfig(min_boxes=4, half_hi=(0.15, 0.15, 0.40), spool_gap=0.02,
                               goal_gap=0.03)
    table, slots = layouts.table(cm), len(layouts.slots(cm))
    spool_xy = jnp.asarray((b - cell.task.spool_to_B)[:2], jnp.float32)
    keys = jax.random.split(jax.random.PRNGKey(3), 64)

    def draw(clear_of):
        return jax.jit(jax.vmap(lambda k: layouts.sample(k, cfg, table, spool_xy, slots,
                                                         clear_of)))(keys)

    def nearest(lay):  # per box, the arm's clearance (C capsules x 64 layouts x 4 boxes)
        flat = [np.asarray(a).reshape((-1,) + np.shape(a)[2:]) for a in lay[:3]]
        d = np.asarray(layouts.box_clearance(caps, *(jnp.asarray(x) for x in flat)))
        return d.reshape(64, 4), np.asarray(lay.active)

    d_free, act_free = nearest(draw(None))
    d_kept, act_kept = nearest(draw(caps))
    assert np.sum(act_free & (d_free < cfg.goal_gap)) >= 5  # the condition has work to do
    assert np.all(d_kept[act_kept] >= cfg.goal_gap) and act_kept.mean() > 0.9
    # against MuJoCo on the model with those boxes: the arm's geoms to each slot geom
    lay = draw(caps)
    checked = 0
    for n in range(4):
        one = layouts.Layout(*(a[n] for a in lay))
        model = layouts.mujoco_model(cell.model, cm, one)
        md = mujoco.MjData(model)
        md.qpos[cell.ids.arm_qpos] = q
        mujoco.mj_kinematics(model, md)
        for k, i in enumerate(layouts.slots(cm)):
            g = cm.obstacle_geoms[int(cm.box_obstacle[i])][0]
            ref = min(mujoco.mj_geomDistance(model, md, int(a), g, 10.0, None)
                      for a in cell.ids.arm_collision_geoms)
            assert d_kept[n, k] == pytest.approx(ref, abs=1e-5), (n, k)
            checked += 1
    assert checked == 16


def test_bad_layout_ranges_are_named_errors(cm):
    for bad in ({"min_boxes": 3, "max_boxes": 2}, {"max_boxes": 0}, {"half_lo": (0.1, 0.1, 0.1),
                "half_hi": (0.05, 0.1, 0.1)}, {"spool_gap": -0.1}, {"goal_gap": -0.01},
                {"candidates": 0}):
        with pytest.raises(layouts.LayoutConfigError):
            layouts.LayoutConfig(**bad)
    table = layouts.table(cm)
    with pytest.raises(layouts.LayoutConfigError, match="obstacle boxes"):
        layouts.sample(jax.random.PRNGKey(0), layouts.LayoutConfig(max_boxes=5), table,
                       jnp.zeros(2), 4)
    with pytest.raises(layouts.LayoutConfigError, match="does not fit on the table"):
        layouts.sample(jax.random.PRNGKey(0), layouts.LayoutConfig(half_hi=(0.5, 0.5, 0.1)),
                       table, jnp.zeros(2), 4)


def test_native_contacts_of_a_moved_box(cell, cm):
    """A slot box moved far from where the MJCF put it, into the arm: native MuJoCo's contacts
    (``mj_collision``, what the native replay counts) find it, as the JAX clearance does."""
    from textile_mjx.evaluate import native_replay
    from textile_mjx.evaluate.replay import with_layout

    data = cell.make_data()
    xpos, xmat = collision.arm_poses(cm, data.xpos, data.xmat)
    lay = layouts.paper_layout(cm)
    elbow = np.asarray(data.xpos[cell.ids.arm_bodies[2]])  # a link of the arm at home
    lay = lay._replace(center=lay.center.at[0].set(jnp.asarray(elbow, jnp.float32)),
                       half=lay.half.at[0].set(0.1))
    moved = with_layout(cell, lay)
    rep = native_replay(moved, np.asarray(cell.task.home_qpos)[None], None, 0.02,
                        mujoco.MjData(moved.model))
    d = collision.clearance(layouts.clearance_model(cm, lay), xpos, xmat,
                            data.xpos[cell.ids.spool_body])
    assert float(d.d_min) < 0 and rep.collision
