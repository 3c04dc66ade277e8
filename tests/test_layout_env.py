"""The reach env with layouts (``ReachConfig.layout_max_boxes`` > 0): a layout per episode, in
the step's clearance and in the observation, and MuJoCo's distances on the same layout."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest

from textile_mjx import envs, layouts
from textile_mjx.envs import config, reach
from textile_mjx.envs.gym_adapter import observation_bounds

N = 64


@pytest.fixture(scope="module")
def env():
    # exploring starts: the episodes start above B, among the boxes
    return reach.ReachEnv(config.default_config("em", layout_max_boxes=4, layout_min_boxes=1,
                                                explore_start_prob=1.0))


@pytest.fixture(scope="module")
def rollout(env):
    """N episodes reset and stepped twice with random actions: (reset states, stepped)."""
    states = jax.jit(jax.vmap(env.reset))(jax.random.split(jax.random.PRNGKey(0), N))
    actions = jax.random.uniform(jax.random.PRNGKey(1), (2, N, 3), minval=-1.0, maxval=1.0)
    step = jax.jit(jax.vmap(env.step))
    return states, step(step(states, actions[0]), actions[1])


def test_each_episode_draws_a_layout_and_observes_it(env, rollout):
    states, stepped = rollout
    lay = jax.tree.map(np.asarray, states.info["layout"])
    count = lay.active.sum(1)
    assert count.min() >= 1 and count.max() <= 4 and len(np.unique(count)) >= 3
    assert len(np.unique(lay.center[:, 0, 0])) == N  # no two episodes alike
    # the layout stays the episode's, and the spool stays clear of it
    for a, b in zip(lay, stepped.info["layout"], strict=True):
        np.testing.assert_array_equal(a, np.asarray(b))
    spool = np.asarray(states.info["spool_pos"])
    gap = np.asarray(jax.vmap(layouts.footprint_gap, (0, 0, 0, None))(
        jnp.moveaxis(jnp.asarray(lay.center[..., :2]), 1, 0), jnp.moveaxis(lay.half, 1, 0),
        jnp.moveaxis(lay.yaw, 1, 0), jnp.asarray(spool[:, :2])))
    table = layouts.table(env.clearance_model)
    assert np.all(gap.T[lay.active] >= table.spool_radius + env.cfg.layout_spool_gap - 1e-5)
    # the observation: the paper's EA state, then the boxes (9 numbers each, zeros when left out)
    assert states.obs.shape == (N, 13 + 36) and env.observation_size == 49
    boxes = np.asarray(stepped.obs)[:, 13:].reshape(N, 4, 9)
    np.testing.assert_allclose(boxes[..., :3][lay.active], lay.center[lay.active], atol=1e-6)
    np.testing.assert_allclose(boxes[..., 3:6][lay.active], lay.half[lay.active], atol=1e-6)
    np.testing.assert_allclose(boxes[..., 6][lay.active], np.cos(2 * lay.yaw[lay.active]),
                               atol=1e-6)
    np.testing.assert_array_equal(boxes[..., 8], lay.active.astype(np.float32))
    assert np.all(boxes[~lay.active] == 0)
    low, high = observation_bounds(env)
    obs = np.asarray(stepped.obs)
    assert np.all((obs >= low) & (obs <= high))


def test_the_step_sees_the_episodes_layout(env, rollout):
    """d_min of the step is the exact clearance on the episode's layout (not the cell's): with
    the first box moved to stand 4 cm below the TCP, a step that stays put sees it."""
    _, stepped = rollout
    lay, tcp = stepped.info["layout"], stepped.info["tcp"]
    half = lay.half[:, 0]
    centre = jnp.concatenate([tcp[:, :2], tcp[:, 2:] - 0.04 - half[:, 2:]], axis=1)
    moved = lay._replace(center=lay.center.at[:, 0].set(centre),
                         active=lay.active.at[:, 0].set(True))
    state = stepped.replace(info={**stepped.info, "layout": moved})
    after = jax.jit(jax.vmap(env.step))(state, jnp.zeros((N, 3)))
    q, spool = after.info["qpos"], after.info["spool_pos"]
    on_layout = jax.jit(jax.vmap(env.clearance_at))(q, spool, moved)
    on_cell = jax.jit(jax.vmap(env.clearance_at))(q, spool)
    d = np.asarray(after.metrics["d_min"])
    np.testing.assert_allclose(d, np.asarray(on_layout.d_min), atol=1e-6, rtol=0)
    slot = int(env.clearance_model.box_obstacle[layouts.slots(env.clearance_model)[0]])
    assert np.mean(np.asarray(on_layout.obstacle) == slot) > 0.8
    assert np.all(d < 0.04 + 1e-4) and np.mean(np.asarray(on_cell.d_min) > d + 1e-3) > 0.8


def test_mujoco_on_the_same_layout(env, rollout):
    """Per active box, the env's clearance is ``mj_geomDistance`` over the arm's collision
    geoms in the MJCF model rebuilt with the episode's layout."""
    _, stepped = rollout
    cell, cm = env.cell, env.clearance_model
    clear = jax.jit(jax.vmap(env.clearance_at))(stepped.info["qpos"], stepped.info["spool_pos"],
                                                stepped.info["layout"])
    per = np.asarray(clear.per_obstacle)
    slot_obstacles = [int(cm.box_obstacle[i]) for i in layouts.slots(cm)]
    checked = 0
    for n in range(6):
        one = layouts.Layout(*(np.asarray(a[n]) for a in stepped.info["layout"]))
        model = layouts.mujoco_model(cell.model, cm, one)
        data = mujoco.MjData(model)
        data.qpos[cell.ids.arm_qpos] = np.asarray(stepped.info["qpos"][n])
        data.mocap_pos[cell.ids.spool_mocap] = np.asarray(stepped.info["spool_pos"][n])
        mujoco.mj_kinematics(model, data)
        for k, o in enumerate(slot_obstacles):
            if not one.active[k]:
                continue
            g = cm.obstacle_geoms[o][0]
            ref = min(mujoco.mj_geomDistance(model, data, int(a), g, 10.0, None)
                      for a in cell.ids.arm_collision_geoms)
            assert per[n, o] == pytest.approx(ref, abs=1e-5), (n, k)
            checked += 1
    assert checked >= 8


def test_reset_at_a_given_layout_and_named_errors(env):
    b = jnp.asarray(env.episode_region.center, jnp.float32)
    paper = layouts.paper_layout(env.clearance_model)
    state = jax.jit(env.reset_at)(jax.random.PRNGKey(3), b, paper)
    for a, x in zip(state.info["layout"], paper, strict=True):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(x))
    np.testing.assert_allclose(float(state.metrics["d_min"]), float(jax.jit(env.clearance_at)(
        state.info["qpos"], state.info["spool_pos"]).d_min), atol=1e-6)  # the cell's own boxes
    with pytest.raises(ValueError, match="shapes"):
        env.reset_at(jax.random.PRNGKey(3), b, layouts.Layout(*(x[:2] for x in paper)))
    with pytest.raises(ValueError, match="needs the layout"):
        env.reset_from(state.info["qpos"], b, state.info["spool_pos"])
    plain = envs.make("reach_em")
    with pytest.raises(ValueError, match="without layouts"):
        plain.reset_at(jax.random.PRNGKey(3), b, paper)
    for bad in ({"layout_max_boxes": 5}, {"layout_max_boxes": 2, "layout_min_boxes": 3},
                {"layout_max_boxes": 2, "layout_half_hi": (0.01, 0.1, 0.1)},
                {"layout_max_boxes": 2, "segment": 3}, {"layout_max_boxes": -1}):
        with pytest.raises(config.InvalidConfigError):
            reach.ReachEnv(config.default_config("em", **bad))


def test_evaluation_on_held_out_layouts_and_their_native_replay(env):
    """The evaluation's episodes get fixed layouts (the paper's cell first; the held-out and
    validation sets apart), the rollouts keep them, and native MuJoCo replays each episode in
    its own layout with the JAX collision flags and clearances."""
    from textile_mjx.agents import evaluation
    from textile_mjx.evaluate import replay, rollout

    n = 6
    held = evaluation.held_out_targets(env, n)
    lays = env.evaluation_layouts(held)
    again = env.evaluation_layouts(held)
    other = env.evaluation_layouts(evaluation.validation_targets(env, n))
    paper = layouts.paper_layout(env.clearance_model)
    for a, b, p in zip(lays, again, paper, strict=True):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
        np.testing.assert_array_equal(np.asarray(a[0]), np.asarray(p))
    assert not np.allclose(np.asarray(lays.center[1:]), np.asarray(other.center[1:]))

    def straight(obs, key):  # toward B, 3 cm a step: into the boxes now and then
        return jnp.clip(obs[9:12] / 0.03, -1.0, 1.0)

    ro = rollout(env, straight, held)
    for a, b in zip(ro.layout, lays, strict=True):  # (drawn inside the rollout's program)
        np.testing.assert_allclose(a, np.asarray(b), atol=1e-6, rtol=0)
    geoms = replay._obstacle_geoms(env.clearance_model)
    for i in range(n):
        record, found = replay._native_episode(env.cell, {"collision": bool(ro.collision[i])}, ro,
                                               i, 0.02, 2e-3, None, 0, geoms)
        assert found == [], found
        assert record["collision"] == bool(ro.collision[i])


@pytest.mark.slow
def test_layout_em_sac_learns_on_the_cpu_and_evaluates_on_held_out_layouts(tmp_path):
    """``make train EXP=layout_em_sac`` (its CPU profile, shortened, with the config's default
    layout ranges) and ``make eval`` on held-out layouts: success on layouts never trained on,
    every path replayed in native MuJoCo in its own layout with no disagreement. On the 2-core
    CPU one seed had 0.78 held-out success after 25,600 env steps (BENCHMARKS.md,
    "Layouts")."""
    from textile_mjx import experiments, train
    from textile_mjx.evaluate import evaluate_run

    exp = experiments.load("layout_em_sac", {
        "run.total_steps": 51_200, "run.seeds": 1, "run.eval_every": 4, "run.eval_episodes": 32,
        "env.layout_min_boxes": 0, "env.layout_spool_gap": 0.10,
        "env.layout_half_hi": (0.10, 0.10, 0.17)})
    result = train.run(exp, runs_dir=tmp_path, progress=False, log=lambda *_: None)
    report = evaluate_run(result.run_dir, episodes=32, native_check=True, write=True)
    success = float(report["aggregate"]["success"]["mean"])
    first = report["seeds"][0]["episodes"][0]["layout"]  # the paper's cell, recorded
    np.testing.assert_allclose(first["center"], np.asarray(layouts.paper_layout(
        exp.make_env().clearance_model).center), atol=1e-6)
    assert success >= 0.6, f"held-out success {success:.2f} on 32 unseen layouts"
    assert report["native"]["checked"] and report["native"]["count"] == 0


def test_baselines_plan_in_each_episodes_layout():
    """RRT-Connect and the straight line on held-out layouts: each query planned (natively)
    and scored (in JAX) in its episode's layout, and the native replay agrees."""
    from textile_mjx.baselines import compare

    overrides = {"layout_max_boxes": 4, "layout_min_boxes": 3, "layout_spool_gap": 0.02,
                 "layout_half_hi": (0.15, 0.15, 0.40)}
    out = compare.compare("reach_em", 3, ("straight_line", "rrt_connect"),
                          env_overrides=overrides, rrt_time_limit=0.5, workers=0)
    assert out["env_overrides"]["layout_max_boxes"] == 4
    env = reach.ReachEnv(config.default_config("em", **overrides))
    from textile_mjx.agents import evaluation

    lays = env.evaluation_layouts(evaluation.held_out_targets(env, 3))
    for name in ("straight_line", "rrt_connect"):
        entry = out["planners"][name]
        assert entry["native"]["checked"] and entry["native"]["count"] == 0, name
        for i, ep in enumerate(entry["episodes"]):
            np.testing.assert_allclose(ep["layout"]["center"], np.asarray(lays.center[i]),
                                       atol=1e-6)
    assert out["planners"]["rrt_connect"]["metrics"]["success"] > 0


def test_held_out_layouts_leave_the_goal_reachable(env):
    """Every drawn box of the evaluation layouts is ``layout_goal_gap`` clear of the arm at its
    goal configuration (the env's IK at B), as the training draws are."""
    from textile_mjx.agents import evaluation

    targets = evaluation.held_out_targets(env, 16)
    lay = env.evaluation_layouts(targets)
    caps = jax.jit(jax.vmap(env.goal_capsules))(targets)
    d = np.asarray(jax.vmap(lambda c, la: layouts.box_clearance(c, la.center, la.half,
                                                                la.yaw))(caps, lay))
    drawn = np.asarray(lay.active)[1:]  # episode 0 is the paper's cell
    assert drawn.sum() >= 16 and np.all(d[1:][drawn] >= env.cfg.layout_goal_gap)
