"""Segments 2 and 3 and the chained cycle: the held spool against native MuJoCo, the grasp and
the placing against the MJCF, the cycle's stage logic, and one whole scripted cycle."""

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest

from textile_mjx import collision, cycle, cycle_results, envs, evaluate
from textile_mjx.agents import evaluation
from textile_mjx.collision import spool_ring
from textile_mjx.envs.reach import mjx_data


def _native_spool_distance(cell, data, geoms) -> float:
    """MuJoCo's distance between the spool's ring geoms and one obstacle's geoms."""
    return min(mujoco.mj_geomDistance(cell.model, data, int(s), int(g), 10.0, None)
               for s in cell.ids.spool_geoms for g in geoms)


@pytest.fixture(scope="module")
def seg_envs(cell):
    return tuple(envs.make("reach_em", cell, segment=s, episode_length=(200 if s == 2 else 90))
                 for s in (1, 2, 3))


def test_held_spool_distance_bounds_mujoco(cell):
    """The held-spool model never exceeds MuJoCo's distance between the ring geoms and each
    obstacle, and stays within the ring's error plus the tilt bound of it."""
    cm = collision.build(cell)
    data = mujoco.MjData(cell.model)
    rng = np.random.default_rng(3)
    fn = jax.jit(lambda p, r: collision.held_spool_distances(cm, p, r))
    rows = []
    for _ in range(60):
        pos = rng.uniform([0.2, -1.8, 0.85], [1.4, 1.6, 1.8])
        tilt, azimuth, yaw = rng.uniform(0, 0.03), rng.uniform(0, 2 * np.pi), rng.uniform(0, 6)
        axis = np.array([np.cos(azimuth), np.sin(azimuth), 0.0])
        q_yaw, q_tilt, quat = np.zeros(4), np.zeros(4), np.zeros(4)
        mujoco.mju_axisAngle2Quat(q_yaw, np.array([0.0, 0.0, 1.0]), yaw)
        mujoco.mju_axisAngle2Quat(q_tilt, axis, tilt)
        mujoco.mju_mulQuat(quat, q_tilt, q_yaw)
        data.mocap_pos[cell.ids.spool_mocap], data.mocap_quat[cell.ids.spool_mocap] = pos, quat
        mujoco.mj_kinematics(cell.model, data)
        rot = data.xmat[cell.ids.spool_body].reshape(3, 3)
        model_d = np.asarray(fn(jnp.asarray(pos, jnp.float32), jnp.asarray(rot, jnp.float32)))
        assert np.isinf(model_d[cm.spool_obstacle])
        for o, geoms in enumerate(cm.obstacle_geoms):
            if o != cm.spool_obstacle:
                rows.append((_native_spool_distance(cell, data, geoms), model_d[o], tilt))
    native, model_d, tilt = np.array(rows).T
    near = native < 0.5
    assert near.sum() > 50  # the sample reaches close to the obstacles
    assert np.all(model_d <= native + 2e-5)  # a lower bound (float32)
    half = (cm.held_dims[2] - cm.held_dims[1]) / 2
    slack = cm.spool_ring_error + (half + cm.held_dims[0]) * np.sin(tilt) + 2e-5
    sep = (native > 0) & near  # (metres away, the tilt's bound grows by its second order)
    assert np.all(native[sep] - model_d[sep] <= slack[sep])


def test_held_spool_against_the_arm_bounds_mujoco(cell, seg_envs):
    """The arm's links against the spool it holds: at random configurations within the joint
    limits (the spool at the grasp site), a lower bound of MuJoCo's distance between each
    capsule and the ring geoms, within the ring's error (beside it) or its hole's radius (over
    it) when apart; the links a random arm folds into the spool are collisions for the
    segment-2 env and for the native replay's clearance; the gripper is left out."""
    env = seg_envs[1]
    cm, ids = env.clearance_model, cell.ids
    links = spool_ring.held_spool_capsules(cell)
    names = {cell.model.geom(int(g)).name for g in links}
    assert names == {n for n in cm.capsule_names if "gripper" not in n}
    data = mujoco.MjData(cell.model)
    rng = np.random.default_rng(5)
    q = rng.uniform(cell.task.joint_lower, cell.task.joint_upper, (500, 6))
    native_d = np.empty((len(q), len(links)))
    for n, qn in enumerate(q):
        data.qpos[ids.arm_qpos] = qn
        mujoco.mj_kinematics(cell.model, data)
        data.mocap_pos[ids.spool_mocap] = data.site_xpos[ids.grasp_site]
        mujoco.mju_mat2Quat(data.mocap_quat[ids.spool_mocap], data.site_xmat[ids.grasp_site])
        mujoco.mj_kinematics(cell.model, data)
        native_d[n] = [_native_spool_distance(cell, data, [g]) for g in links]
    qj = jnp.asarray(q, jnp.float32)

    def model(qi):
        xpos, xmat = env.arm.body_poses(qi)[:2]
        pos, rot = env.held_spool_pose(qi)
        return (collision.held_spool_arm_distances(cm, xpos, xmat, pos, rot),
                env.clearance_at(qi, pos))

    arm_d, clear = jax.jit(jax.vmap(model))(qj)
    arm_d = np.asarray(arm_d)
    assert np.all(np.isinf(np.delete(arm_d, cm.held_pairs, axis=1)))
    model_d = arm_d[:, cm.held_pairs]
    assert np.all(model_d <= native_d + 2e-5)
    apart = (native_d > 0) & (native_d < 0.5)
    slack = max(cm.spool_ring_error, cm.spool_dims[0]) + 2e-5
    assert apart.sum() > 100 and np.all(native_d[apart] - model_d[apart] <= slack)
    folded = np.flatnonzero((native_d < 0).any(axis=1))
    assert len(folded) >= 3  # the sample has links inside the spool
    per = np.asarray(clear.per_obstacle)[:, cm.spool_obstacle]
    np.testing.assert_array_equal(per, model_d.min(axis=1))
    assert np.all(np.asarray(clear.d_min)[folded] < 0)
    for n in folded[:3]:
        assert evaluate.native_clearance(cell, q[n], data=data, held=True) < 0


def test_held_spool_follows_the_grasp_site(cell, seg_envs):
    """Segment 2 starts with the spool at the MJCF's grasp site (native ``site_xpos`` /
    ``site_xmat``), and ``mjx_data`` shows it there."""
    env = seg_envs[1]
    state = env.jit_reset(jax.random.PRNGKey(4))
    data = cell.make_data(np.asarray(state.info["qpos"], float))
    site = cell.ids.grasp_site
    np.testing.assert_allclose(state.info["spool_pos"], data.site_xpos[site], atol=2e-5)
    pos, rot = env.held_spool_pose(state.info["qpos"])
    np.testing.assert_allclose(rot, data.site_xmat[site].reshape(3, 3), atol=2e-5)
    d = mjx_data(env, state.pipeline_state)
    np.testing.assert_allclose(d.xpos[cell.ids.spool_body], data.site_xpos[site], atol=2e-5)
    np.testing.assert_allclose(np.asarray(d.xmat[cell.ids.spool_body]).reshape(3, 3),
                               data.site_xmat[site].reshape(3, 3), atol=2e-5)
    # the spool hangs below the TCP, its bottom grasp-depth-less-B's-height under it
    drop = cell.task.spool_to_B[2] - cell.task.grasp_depth
    np.testing.assert_allclose(state.info["tcp"] - pos, [0, 0, drop], atol=1e-4)
    # its clearance is the env's: the table below it is the closest obstacle, > 0
    c = env.clearance_at(state.info["qpos"], state.info["spool_pos"])
    assert collision.pair_names(env.clearance_model, c)[0] == "spool (held)"


def test_segment_3_starts_at_c_with_the_spool_on_the_platform(cell, seg_envs):
    env = seg_envs[2]
    c = jnp.asarray(cell.task.C, jnp.float32)
    state = env.reset_at(jax.random.PRNGKey(0), c)
    np.testing.assert_allclose(state.info["target"], cell.task.A, atol=1e-6)
    assert float(jnp.linalg.norm(state.info["tcp"] - c)) < 0.02
    data = cell.make_data(np.asarray(state.info["qpos"], float))
    data.mocap_pos[cell.ids.spool_mocap] = np.asarray(state.info["spool_pos"])
    mujoco.mj_kinematics(cell.model, data)
    platform = cell.model.geom("platform").id
    assert abs(_native_spool_distance(cell, data, [platform])) < 1e-6  # resting on it
    assert env.episode_region is cell.task.region_2


def test_config_and_input_errors(cell, seg_envs):
    with pytest.raises(envs.InvalidConfigError, match="segment"):
        envs.default_config("reach", segment=4)
    with pytest.raises(envs.InvalidConfigError, match="kinematic mode only"):
        envs.default_config("reach", segment=2, mode="physics")
    with pytest.raises(envs.InvalidConfigError, match="explore_start_box"):
        envs.default_config("reach", explore_start_box=((0, 0, 0), (1, 1)))
    with pytest.raises(ValueError, match="goal must have shape"):
        seg_envs[1].reset_from(jnp.zeros(6), jnp.zeros(2), jnp.zeros(3))
    with pytest.raises(cycle.CycleError, match="segment-2 env"):
        cycle.run_cycle([seg_envs[1]] * 3, [None] * 3, np.zeros((1, 3)), np.zeros((1, 3)))
    b = np.asarray(cell.task.B)[None]
    with pytest.raises(cycle.CycleError, match="every C"):
        cycle.run_cycle(seg_envs, [None] * 3, b, b)
    with pytest.raises(cycle.CycleError, match="substep"):
        cycle.CycleConfig(substep=0.0)


def _synthetic_result(seg_envs) -> dict:
    """Records of 4 cycles that fail at different stages, summarised."""
    n = 4

    line = np.linspace([0.7, -1.3, 1.2], [0.7, 1.2, 1.2], 5)

    def seg(ok, steps):
        valid = np.ones((n, 5), bool)
        valid[:, 3:] = False
        return {"ok": np.array(ok), "collision": ~np.array(ok), "steps": np.array(steps, float),
                "d_min": np.array([0.1, 0.2, 0.3, 0.4]), "path_length": np.ones(n),
                "f": np.ones((n, 4)), "tcp": np.broadcast_to(line, (n, 5, 3)), "valid": valid}

    def move(ok):
        return {"ok": np.array(ok), "d_min": np.full(n, 0.01), "steps": 12,
                "tcp": np.broadcast_to(line[:2], (n, 2, 3))}

    out = {"segment_1": seg([1, 1, 1, 0], [50, 50, 50, 90]),
           "grasp": move([1, 1, 0, 1]),
           "segment_2": seg([1, 0, 1, 1], [100, 200, 100, 100]),
           "place": move([1, 1, 1, 1]),
           "segment_3": seg([1, 1, 1, 1], [60, 60, 60, 60]),
           "grasp_offset": np.zeros(n)}
    return cycle_results.summarise(out, seg_envs, np.zeros((n, 3)), np.zeros((n, 3)))


def test_stage_logic_counts_each_stage_on_the_cycles_that_reached_it(seg_envs):
    """Synthetic records: a stage's pass rate is over the cycles that passed every stage
    before it; the cycle succeeds only where all five passed."""
    r = _synthetic_result(seg_envs)
    n = r["episodes"]
    s = r["stages"]
    assert s["grasp"]["reached"] == 0.75 and s["grasp"]["passed"] == pytest.approx(2 / 3)
    assert s["segment_2"]["reached"] == 0.5 and s["segment_2"]["passed"] == 0.5
    assert s["segment_3"]["reached"] == 0.25 and s["segment_1"]["d_min"] == 0.1
    assert r["per_cycle_success"] == [True, False, False, False]
    assert r["cycle_success"] == 0.25
    assert r["cycle_time_s"] == pytest.approx((50 + 12 + 100 + 12 + 60) * 0.1)
    assert len(r["paths"]) == n and len(r["paths"][0]["segment_2"]) == 3  # the valid prefix


def test_report_section_and_figure(tmp_path, seg_envs):
    """``cycle.json`` -> the report's table (stage counts, Wilson intervals) and Figure 17;
    a file of another kind is a named error."""
    import json

    from textile_mjx.report import cycle as report_cycle
    from textile_mjx.report.runs import RunFormatError

    r = _synthetic_result(seg_envs)
    r["policies"] = ["em_sac", "seg2_em_sac", "seg3_em_sac"]
    (tmp_path / "cycle.json").write_text(json.dumps(r))
    data = report_cycle.load(tmp_path / "cycle.json")
    md = report_cycle.cycle_markdown(data)
    assert "**1/4**" in md and "| grasp (down, attach, lift) | 3/4 | 0.67 [" in md
    fig = report_cycle.fig17_cycle(data, tmp_path)
    assert fig.path.stat().st_size > 10_000 and "Figure 17" in fig.caption
    (tmp_path / "bad.json").write_text(json.dumps({"schema": 1, "stages": {}}))
    with pytest.raises(RunFormatError, match="not a cycle file"):
        report_cycle.load(tmp_path / "bad.json")
    assert report_cycle.load(tmp_path / "none.json") is None


def test_several_seeds_get_a_line_each_in_the_summary_and_the_report(seg_envs):
    """A multi-seed cycle keeps the first seed's whole result and each seed's summary; the
    report adds a table with a row per seed (complete cycles with their Wilson interval, each
    stage's pass rate and least clearance)."""
    from textile_mjx.evaluate.metrics import wilson
    from textile_mjx.report import cycle as report_cycle

    first = _synthetic_result(seg_envs)
    other = _synthetic_result(seg_envs)
    other["cycle_success"], other["cycle_time_s"] = 0.5, 30.0
    other["stages"]["segment_2"].update(passed=0.25, d_min=-0.002)
    first.update(seed_index=3, policies=["em_sac", "seg2_em_sac", "seg3_em_sac"],
                 seeds=[cycle_results.seed_summary(first, 3), cycle_results.seed_summary(other, 5)])
    assert first["seeds"][1] == {
        "seed_index": 5, "cycle_success": 0.5, "cycle_time_s": 30.0,
        "stages": {k: {"reached": v["reached"], "passed": v["passed"], "d_min": v["d_min"]}
                   for k, v in other["stages"].items()}}
    md = report_cycle.cycle_markdown(first)
    lo, hi = wilson(2, 4)
    assert "(seed 3)" in md and "are seed 3's" in md
    row = [line for line in md.splitlines() if line.startswith("| 5 |")]
    assert len(row) == 1 and f"| 2/4 [{lo:.2f}, {hi:.2f}] | 30.0 |" in row[0]
    assert "| 0.25, -2.0 |" in row[0]
    assert len([line for line in md.splitlines() if line.startswith("| 3 |")]) == 1
    text = cycle_results.summary(first)
    assert "(seed 3)" in text and "seed 5: 0.50 complete" in text
    # one seed: no seeds table
    assert "Every seed" not in report_cycle.cycle_markdown(_synthetic_result(seg_envs))


def test_seed_indices_are_checked_before_anything_compiles(seg_envs):
    """Seed indices out of a run's range, repeated or not integers are named errors."""
    from types import SimpleNamespace

    from textile_mjx.agents.sac import SACConfig

    def loaded(env, name):
        exp = SimpleNamespace(name=name, algorithm="sac", agent=SACConfig())
        stacked = {"w": np.zeros((2, 3), np.float32)}
        return SimpleNamespace(env=env, experiment=exp, params={"w": stacked["w"][0]},
                               all_seeds=stacked)

    policies = [loaded(e, f"seg{i}") for i, e in enumerate(seg_envs, start=1)]
    for bad, match in (([2], "seed index 2 out of range: seg1 has 2 seeds"),
                       ([-1], "out of range"), ([], "non-empty list of integers"),
                       ([0.5], "integers"), ([True], "integers"),
                       ([1, 1], "repeat a seed")):
        with pytest.raises(cycle.CycleError, match=match):
            cycle.evaluate_cycle(policies, 2, seed_indices=bad)


def test_scripted_cycle_completes_and_places_the_spool_at_c(cell, seg_envs):
    """The over-the-top route through the whole cycle: every stage passes, the spool does not
    jump at the grasp (the grasp site is where the table spool is), and the placing leaves it
    at C on the platform."""
    policies = [cycle.over_the_top(e) for e in seg_envs]
    n = 3
    b = evaluation.held_out_targets(seg_envs[0], n)
    c = evaluation.held_out_targets(seg_envs[1], n)
    r = cycle.run_cycle(seg_envs, policies, b, c)
    assert r["cycle_success"] == 1.0, cycle_results.summary(r)
    assert r["grasp_offset"] < 1e-4
    for name in cycle_results.STAGES:
        assert r["stages"][name]["d_min"] > 0
    # the placing's last move leaves the fingers 2 mm above the platform contact: the
    # held spool's bottom at release_height over the platform's top
    assert r["stages"]["place"]["d_min"] <= cycle.CycleConfig().release_height + 1e-3
    assert r["stages"]["segment_2"]["path_length"] > 2.5  # up, across, down
    # every configuration replayed in native MuJoCo (the held spool's ring at the grasp
    # site) is collision-free, and the JAX clearance never overstates MuJoCo's by more than
    # the ring's error (the JAX spool is an annulus, or held the cylinder through the ring's
    # corners, a lower bound)
    ring_error = seg_envs[0].clearance_model.spool_ring_error
    for name, d in r["native_clearance"].items():
        assert d > 0, name
        assert r["stages"][name]["d_min"] - d <= ring_error + 1e-4, (name, d, r["stages"][name])


def test_cli_cycle_needs_three_saved_runs(tmp_path, capsys):
    from textile_mjx import cli

    assert cli.main(["cycle", str(tmp_path)]) == cli.BAD_INPUT
    assert "need 3 runs" in capsys.readouterr().err
    assert cli.main(["cycle", *(str(tmp_path),) * 3]) == cli.BAD_INPUT
    assert "no saved policy" in capsys.readouterr().err


def test_segment_experiments_load():
    from textile_mjx import experiments

    two = experiments.load("seg2_em_sac")
    env2 = two.make_env()
    assert env2.cfg.segment == 2 and env2.holding and env2.cfg.episode_length == 250
    assert experiments.load("seg3_em_sac").env_overrides["segment"] == 3
