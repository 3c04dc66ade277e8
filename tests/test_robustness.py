"""The robustness suite: level 0 is the evaluator, noise has its stated size, moved obstacles
match native MuJoCo with the geoms moved, new spools stand outside Region 1 and clear."""

import json

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest

from textile_mjx import collision, envs, evaluate, experiments, train
from textile_mjx.agents import common, evaluation
from textile_mjx.evaluate import robustness

TINY_PPO = {"agent.num_envs": 2, "agent.unroll_length": 2, "agent.batch_size": 4,
            "agent.num_epochs": 1, "agent.policy_hidden_sizes": (8,),
            "agent.value_hidden_sizes": (8,), "env.episode_length": 24, "run.seeds": 1,
            "run.eval_episodes": 0}
EPISODES = 4


@pytest.fixture(scope="module")
def policy(tmp_path_factory):
    """An untrained EA-PPO policy saved as ``train.run`` saves it, loaded back."""
    from textile_mjx import agents

    exp = experiments.load("ea_ppo", TINY_PPO)
    env = exp.make_env()
    trainer = agents.make_trainer(exp.algorithm, env, exp.agent)
    params = jax.jit(jax.vmap(trainer.networks.policy_network.init))(
        jax.random.split(jax.random.PRNGKey(5), 1))
    norm = jax.tree_util.tree_map(lambda x: jnp.stack([x]),
                                  common.init_normalizer(env.observation_size))
    path = tmp_path_factory.mktemp("runs") / exp.name / "untrained"
    path.mkdir(parents=True)
    (path / "experiment.json").write_text(json.dumps(exp.to_dict()))
    train.save_policy(path / "policy", exp, (norm, params))
    return train.load_policy(path)


def test_level_zero_is_the_evaluators_rollout(policy):
    targets = evaluation.held_out_targets(policy.env, EPISODES)
    ref = evaluate.rollout(policy.env, policy, targets)
    got = robustness.perturbed_rollout(policy, targets)
    np.testing.assert_array_equal(got["success"], ref.success)
    np.testing.assert_array_equal(got["collision"], ref.collision)
    np.testing.assert_array_equal(got["steps"], ref.steps)
    d_ref = np.where(ref.valid, ref.d_obstacles, np.inf).min(axis=1)
    np.testing.assert_allclose(got["min_clearance"], d_ref, atol=1e-6)
    with pytest.raises(evaluate.EvaluationInputError, match="offsets"):
        robustness.perturbed_rollout(policy, targets, offsets=np.zeros((1, 3)))


def test_noise_has_the_stated_size():
    env = envs.make("reach_ea", goal_direction_scale=0.02)
    state = env.jit_reset(jax.random.PRNGKey(0))
    obs = np.asarray(state.obs)
    keys = jax.random.split(jax.random.PRNGKey(1), 4000)

    def seen(part):  # what the policy saw of the observation slice ``part``
        probe = robustness.noisy_policy(env, lambda o, k: o[part], 0.01, 0.0)
        return np.asarray(jax.jit(jax.vmap(probe, in_axes=(None, 0)))(state.obs, keys))

    tcp_err, delta_err = seen(slice(0, 3)) - obs[:3], seen(slice(9, 12)) - obs[9:12]
    assert np.std(tcp_err) == pytest.approx(0.01, rel=0.05)
    assert np.std(delta_err) == pytest.approx(0.01 * np.sqrt(2), rel=0.05)  # B and TCP noisy
    np.testing.assert_array_equal(seen(slice(3, 6)), np.broadcast_to(obs[3:6], (4000, 3)))
    act = jax.jit(jax.vmap(robustness.noisy_policy(env, lambda o, k: jnp.zeros(3), 0.0, 0.006),
                           in_axes=(None, 0)))(obs, jax.random.split(jax.random.PRNGKey(2), 4000))
    assert np.std(np.asarray(act) * env.cfg.max_step) == pytest.approx(0.006, rel=0.05)


def test_moved_obstacles_match_native_mujoco_with_the_geoms_moved():
    env = envs.make("reach")
    cell, cm = env.cell, env.clearance_model
    idx = robustness.displaced_boxes(cm)
    names = [cm.obstacle_names[int(cm.box_obstacle[i])] for i in idx]
    assert sorted(names) == sorted(n for n in cm.obstacle_names
                                   if n.startswith(("beam_", "obstacle_")))
    offsets = robustness._layouts(cm, 0.05, 1, np.random.default_rng(0))[0]
    np.testing.assert_allclose(np.linalg.norm(offsets, axis=1), 0.05)
    moved = robustness.displaced_model(cm, jnp.asarray(offsets))
    model = cell.model
    saved = model.geom_pos.copy()
    try:
        for i, off in zip(idx, offsets, strict=True):
            g = cm.obstacle_geoms[int(cm.box_obstacle[i])][0]
            assert model.geom_bodyid[g] == 0  # a world geom: geom_pos is its world position
            model.geom_pos[g] += off
        data = mujoco.MjData(model)
        rng = np.random.default_rng(1)
        for _ in range(5):
            q = cell.task.home_qpos + rng.uniform(-0.6, 0.6, 6)
            data.qpos[cell.ids.arm_qpos] = q
            mujoco.mj_kinematics(model, data)
            xpos, xmat = collision.arm_poses(cm, data.xpos, data.xmat)
            spool = jnp.asarray(data.xpos[cell.ids.spool_body])
            per = np.asarray(collision.clearance(moved, xpos, xmat, spool).per_obstacle)
            for i in idx:
                o = int(cm.box_obstacle[i])
                g = cm.obstacle_geoms[o][0]
                ref = min(mujoco.mj_geomDistance(model, data, int(a), g, 10.0, None)
                          for a in cell.ids.arm_collision_geoms)
                if ref > 0:  # separated pairs: exact (deep penetrations differ, see clearance)
                    assert per[o] == pytest.approx(ref, abs=1e-5), cm.obstacle_names[o]
    finally:
        model.geom_pos[:] = saved


def test_new_spool_positions_lie_outside_region_1_and_clear():
    env = envs.make("reach")
    region = env.cell.task.region_1
    lo, hi = np.asarray(region.lo), np.asarray(region.hi)
    b = robustness.outside_targets(env, 0.1, 12, seed=3)
    inside = np.all((b[:, :2] >= lo[:2]) & (b[:, :2] <= hi[:2]), axis=1)
    assert b.shape == (12, 3) and not inside.any()
    assert np.all(b[:, :2] >= lo[:2] - 0.1) and np.all(b[:, :2] <= hi[:2] + 0.1)
    np.testing.assert_allclose(b[:, 2], lo[2])
    with pytest.raises(evaluate.EvaluationInputError, match="only 0 of 3"):
        robustness.outside_targets(env, 0.0, 3)


def test_sweep_records_and_named_errors(policy):
    rows = robustness.sweep(policy, episodes=EPISODES, draws=2,
                            levels={"observation": (0.0,), "obstacles": (0.03,)})
    assert [(r["perturbation"], r["level"], r["episodes"]) for r in rows] == [
        ("observation", 0.0, EPISODES), ("obstacles", 0.03, 2 * EPISODES)]
    for r in rows:
        assert r["success"] + r["collision"] + r["timeout"] <= 1.0 + 1e-9
        lo, hi = r["success_ci95"]
        assert lo <= r["success"] <= hi
    with pytest.raises(evaluate.EvaluationInputError, match="unknown perturbations"):
        robustness.sweep(policy, levels={"wind": (1.0,)})
    with pytest.raises(evaluate.EvaluationInputError, match=">= 0"):
        robustness.sweep(policy, levels={"actuation": (-0.01,)})
