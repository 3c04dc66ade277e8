"""Held-out evaluation: path metrics by hand, trajectory export, native replay, eval.json.

The end-to-end tests share one run directory (module fixture) holding a saved, untrained
two-seed policy: it is written with ``train.save_policy`` exactly as a training run writes it,
so ``evaluate_run`` sees a real run; the slow test trains one with ``train.run`` first.
Programs compiled once (the rollout of a policy, the batched metrics) are reused through the
session's compilation cache (``conftest``).
"""

from __future__ import annotations

import json
import math
import shutil

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from scipy import stats

from textile_mjx import cli, collision, costs, evaluate, experiments, native, train, trajectory
from textile_mjx.agents import common, evaluation
from textile_mjx.evaluate import base, replay, rollouts

VMAX = np.deg2rad([170.0, 150.0, 146.0, 360.0, 360.0, 550.0])  # Table 2 [rad/s]
TINY_PPO = {"agent.num_envs": 2, "agent.unroll_length": 2, "agent.batch_size": 4,
            "agent.num_epochs": 1, "agent.policy_hidden_sizes": (8,),
            "agent.value_hidden_sizes": (8,), "env.episode_length": 12, "run.seeds": 2,
            "run.eval_episodes": 0}
EPISODES = 4


def _params(dt=0.1, w=(1.0, 1.0, 1.0, 1.0)):
    safety = costs.SafetyParams(lower=-3.0, upper=3.0, vmax=VMAX, amax=5 * VMAX, sigma=0.3,
                                d_safe=0.05, delta=0.01, w=w)
    return evaluate.MetricParams(VMAX, dt, safety, 20.0, 0.15)


def _straight(n=5):
    """TCP along x in 2 cm steps; J1 turns 0.1 rad and J2 0.05 rad per step."""
    k = np.arange(n, dtype=float)
    tcp = np.stack([0.02 * k, np.zeros(n), np.ones(n)], axis=1)
    q = np.zeros((n, 6))
    q[:, 0], q[:, 1] = 0.1 * k, -0.05 * k
    return q, tcp


# ----------------------------------------------------------------------------- path metrics
def test_path_metrics_of_a_straight_path_match_hand_computed_values():
    q, tcp = _straight(5)
    d_min = np.array([0.3, 0.2, 0.1, 0.2, 0.3])
    m = evaluate.path_metrics(q, tcp, _params(dt=0.1), d_min, d_obstacles=d_min + [0, 0, 1, 0, 0])
    assert m["path_length"] == pytest.approx(0.08, rel=1e-6)
    # each step: J1 needs 0.1 / 2.967 s, J2 0.05 / 2.618 s: J1 sets the pace
    tau = max(0.1 / VMAX[0], 0.05 / VMAX[1])
    assert m["f1"] == pytest.approx(4 * tau, rel=1e-5)
    assert m["duration"] == pytest.approx(4 * tau, rel=1e-5)
    assert m["control_time"] == pytest.approx(0.4, rel=1e-6)
    np.testing.assert_allclose(m["joint_speed_mean"], [1.0, 0.5, 0, 0, 0, 0], atol=1e-6)
    np.testing.assert_allclose(m["joint_speed_max"], [1.0, 0.5, 0, 0, 0, 0], atol=1e-6)
    assert m["joint_speed"] == pytest.approx(1.0, rel=1e-6)
    assert m["joint_speed_limit_ratio"] == pytest.approx(0.1 / (VMAX[0] * 0.1), rel=1e-5)
    assert m["f2"] == pytest.approx(4 * 0.15, rel=1e-6)
    assert m["f4"] == pytest.approx(0.0, abs=1e-12)  # constant steps: no TCP acceleration
    assert m["min_clearance"] == pytest.approx(0.1, rel=1e-6)
    assert m["min_clearance_obstacles"] == pytest.approx(0.2, rel=1e-6)
    s = 1.0 / (1.0 + math.exp(-20.0 * (math.hypot(0.1, 0.05) - 0.15)))
    assert m["stability"] == pytest.approx(s, rel=1e-5)
    # f3 with only the velocity term: sum over 4 steps of (1/v1)^2 + (0.5/v2)^2 (Eq 18)
    m_v = evaluate.path_metrics(q, tcp, _params(w=(0.0, 1.0, 0.0, 0.0)), d_min)
    assert m_v["f3"] == pytest.approx(4 * ((1.0 / VMAX[0]) ** 2 + (0.5 / VMAX[1]) ** 2),
                                      rel=1e-5)
    # and the whole f3 equals the cost module's path function on the same path
    p = _params()
    ref = costs.path_costs(tcp, 1.0, q, 0.1, d_min, p.safety)
    assert m["f3"] == pytest.approx(float(ref.safety), rel=1e-5)
    assert m["f2"] == pytest.approx(float(ref.energy), rel=1e-6)


def test_path_metrics_of_a_corner_and_of_joints_turning_in_place():
    q, tcp = _straight(5)
    tcp[2:, 1] = tcp[2:, 0] - 0.04  # turn 90 degrees at point 2: y takes over from x
    tcp[2:, 0] = 0.04
    tcp[4] = tcp[3]  # the last step turns the joints but leaves the TCP where it was
    m = evaluate.path_metrics(q, tcp, _params())
    assert not {"f3", "min_clearance", "min_clearance_obstacles"} & set(m)  # no clearance
    assert m["path_length"] == pytest.approx(0.06, rel=1e-6)
    # f4 (Eq 21): second differences (0,0), (-0.02, 0.02), (0, -0.02) at points 1, 2, 3
    assert m["f4"] == pytest.approx(0.02**2 * 2 + 0.02**2, rel=1e-5)
    tau = max(0.1 / VMAX[0], 0.05 / VMAX[1])
    assert m["duration"] == pytest.approx(4 * tau, rel=1e-5)
    assert m["f1"] == pytest.approx(3 * tau, rel=1e-5)  # the in-place step adds no f1


@pytest.mark.parametrize("q, tcp", [(np.zeros((1, 6)), np.zeros((1, 3))),
                                    (np.zeros((3, 5)), np.zeros((3, 3))),
                                    (np.zeros((3, 6)), np.zeros((2, 3))),
                                    (np.full((3, 6), np.nan), np.zeros((3, 3)))])
def test_path_metrics_reject_bad_paths_by_name(q, tcp):
    with pytest.raises(evaluate.EvaluationInputError, match="q|tcp"):
        evaluate.path_metrics(q, tcp, _params())


def test_confidence_interval_is_students_t_over_seeds():
    vals = [0.2, 0.5, 0.4, 0.9]
    expect = stats.t.ppf(0.975, 3) * np.std(vals, ddof=1) / 2.0
    assert evaluate.confidence_interval(vals) == pytest.approx(expect, rel=1e-12)
    assert evaluate.confidence_interval([0.3]) is None
    agg = evaluate.aggregate([{"a": 1.0, "b": None, "c": [1.0, 2.0]},
                              {"a": 3.0, "b": 2.0, "c": [3.0, 2.0]}])
    assert agg["a"]["mean"] == 2.0 and agg["a"]["n"] == 2
    assert agg["b"] == {"mean": 2.0, "ci95": None, "n": 1, "per_seed": [None, 2.0]}
    assert agg["c"]["mean"] == [2.0, 2.0] and agg["c"]["ci95"][1] == 0.0


# ----------------------------------------------------------------------------- export
def test_export_respects_the_speed_limits_and_round_trips(tmp_path, cell):
    rng = np.random.default_rng(0)
    q = np.cumsum(rng.normal(scale=0.05, size=(30, 6)), axis=0)
    q[10] = q[9]  # a step without motion is dropped
    traj = trajectory.export_trajectory(q, tmp_path, "ep", metadata={"episode": 7})
    assert traj.q.shape == (29, 6)
    dt = np.diff(traj.t)
    assert np.all(dt > 0)
    speed = np.abs(np.diff(traj.q, axis=0)) / dt[:, None]
    vmax = cell.task.max_joint_speed
    assert np.all(speed <= vmax * (1 + 1e-12))
    np.testing.assert_allclose(np.max(speed / vmax, axis=1), 1.0, rtol=1e-12)  # one at its limit
    t, q_back = trajectory.read_trajectory_csv(traj.csv)
    assert np.array_equal(q_back, np.delete(q, 10, axis=0)) and np.array_equal(t, traj.t)
    assert traj.csv.read_text().splitlines()[0] == "t,q1,q2,q3,q4,q5,q6"
    doc = json.loads(traj.json.read_text())
    assert doc["joint_names"] == [f"er10_joint{j}" for j in range(1, 7)]
    assert doc["units"]["t"] == "s" and doc["units"]["q"] == "rad"
    np.testing.assert_allclose(doc["limits"]["max_joint_speed_deg_s"],
                               [170, 150, 146, 360, 360, 550])
    assert doc["limits"]["acceleration"] is None and doc["metadata"] == {"episode": 7}
    assert np.array_equal(np.array(doc["q"]), q_back) and doc["duration"] == t[-1]
    half = trajectory.export_trajectory(q, tmp_path, "half", speed_fraction=0.5)
    assert half.t[-1] == pytest.approx(2 * traj.t[-1], rel=1e-12)
    with pytest.raises(evaluate.EvaluationInputError, match="speed_fraction"):
        trajectory.export_trajectory(q, tmp_path, speed_fraction=1.5)
    with pytest.raises(evaluate.EvaluationInputError, match="q_path"):
        trajectory.time_parameterize(q[:, :5], vmax)


# ----------------------------------------------------------------------------- native replay
def _through_floor(cell):
    """Two safe configurations whose joint-space segment dips link 4 into the floor."""
    mid = cell.task.home_qpos.copy()
    mid[1] -= 1.45
    a, b = mid.copy(), mid.copy()
    a[2] += 0.7
    b[2] -= 0.7
    return a, mid, b


def test_native_replay_flags_a_path_through_an_obstacle_and_passes_a_safe_one(cell):
    a, mid, b = _through_floor(cell)
    assert not native.arm_contacts(cell, a) and not native.arm_contacts(cell, b)
    bad = evaluate.native_replay(cell, np.stack([a, b]))
    assert bad.collision and 0.0 < bad.first_step < 1.0  # found between the two waypoints
    assert any(c.env_geom == "floor" for c in bad.contacts)
    assert bad.configs >= 3  # interpolated configurations checked, not only the endpoints
    home = cell.task.home_qpos
    safe = home + np.outer(np.linspace(0.0, 1.0, 6), [0.3, 0.05, -0.05, 0.0, 0.1, 0.0])
    ok = evaluate.native_replay(cell, safe)
    assert not ok.collision and ok.first_step is None and ok.contacts == ()
    assert 1 + 5 * 12 <= ok.configs <= 1 + 5 * 13  # 0.06 rad steps cut into 0.005 rad parts
    with pytest.raises(evaluate.EvaluationInputError, match="resolution"):
        evaluate.native_replay(cell, safe, resolution=0.0)


def test_native_clearance_agrees_with_the_jax_clearance(cell):
    cm = collision.build(cell)
    spool = cell.make_data().xpos[cell.ids.spool_body]
    for q in _through_floor(cell):
        data = cell.make_data(q)
        xpos, xmat = collision.arm_poses(cm, data.xpos, data.xmat)
        d_jax = float(collision.clearance(cm, xpos, xmat, jnp.asarray(spool)).d_min)
        assert evaluate.native_clearance(cell, q, spool) == pytest.approx(d_jax, abs=1e-4)
    assert d_jax >= 0 and evaluate.native_clearance(cell, _through_floor(cell)[1]) < -0.02


def _one_episode(q, d_min, collision):
    """Rollouts of one episode along ``q`` (n, 6) with the JAX clearance ``d_min`` (n,)."""
    n = len(q)
    return evaluate.Rollouts(
        targets=np.zeros((1, 3)), spool_pos=np.array([[0.75, -1.3, 0.9]]), q=q[None],
        tcp=np.zeros((1, n, 3)), d_min=np.asarray(d_min, float)[None],
        d_obstacles=np.asarray(d_min, float)[None], closest=np.zeros((1, n), int),
        tilt=np.zeros((1, n)),
        valid=np.ones((1, n), bool), steps=np.array([n - 1]), success=np.array([False]),
        collision=np.array([collision]), at_limit=np.array([False]),
        reward=np.zeros((1, n - 1)), stability=np.zeros((1, n - 1)),
        bad_action=np.zeros((1, n - 1)), increments=np.zeros((1, n - 1, 4)))


def test_disagreements_between_the_jax_flags_and_native_mujoco_are_reported(cell):
    import mujoco

    data = mujoco.MjData(cell.model)
    a, _, b = _through_floor(cell)
    # the env checked only the two step configurations and saw clearance: native finds the floor
    ro = _one_episode(np.stack([a, b]), [0.2, 0.2], collision=False)
    rec, found = replay._native_episode(cell, {"collision": False}, ro, 0, 0.005, 0.004, data,
                                          seed_index=3)
    assert rec["collision"] and rec["contacts"] and 0 < rec["first_step"] < 1
    flag = [d for d in found if d["kind"] == "collision_flag"]
    assert len(flag) == 1 and flag[0]["between_steps"] and flag[0]["native_collision"]
    assert (flag[0]["seed_index"], flag[0]["episode"]) == (3, 0)
    assert flag[0]["native_depth"] < 0 and "floor" in {c[1] for c in flag[0]["contacts"]}
    clear = [d for d in found if d["kind"] == "clearance"]  # 0.2 m is not what MuJoCo measures
    assert len(clear) == 1 and clear[0]["native_d_min"] == pytest.approx(rec["min_clearance"])
    # a JAX collision that native MuJoCo does not see
    home = np.stack([cell.task.home_qpos] * 2)
    d_home = evaluate.native_clearance(cell, home[0], ro.spool_pos[0], data)
    ro = _one_episode(home, [d_home, -0.01], collision=True)
    rec, found = replay._native_episode(cell, {"collision": True}, ro, 0, 0.005, 0.004, data, 0)
    assert not rec["collision"] and rec["first_step"] is None
    assert [d["kind"] for d in found] == ["collision_flag", "clearance"]
    assert found[0]["jax_collision"] and found[0]["jax_d_min"] == -0.01
    assert found[0]["native_d_min"] == pytest.approx(d_home, abs=1e-6)
    # agreement: nothing reported, also for the clearance to the obstacles to avoid
    ro = _one_episode(home, [d_home, d_home], collision=False)
    geoms = replay._obstacle_geoms(collision.build(cell))
    assert len(geoms) == len(cell.ids.env_geoms) - 1 - 12  # no pedestal, no spool ring
    d_obst = evaluate.native_clearance(cell, home[0], ro.spool_pos[0], data, geoms=geoms)
    assert d_obst > d_home + 0.05  # the pedestal is what is closest at home
    ro.d_obstacles[:] = d_obst
    rec, found = replay._native_episode(cell, {"collision": False}, ro, 0, 0.005, 0.004, data,
                                          0, geoms)
    assert found == [] and rec["min_clearance_obstacles"] == pytest.approx(d_obst)
    ro.d_obstacles[:] = d_obst + 0.01
    found = replay._native_episode(cell, {"collision": False}, ro, 0, 0.005, 0.004, data, 0,
                                     geoms)[1]
    assert [(d["kind"], d["which"]) for d in found] == [("clearance", "obstacles")]


def test_a_non_finite_rollout_is_a_named_error():
    n, T = 3, 4
    raw = {name: np.zeros((n, T)) for name in ("success", "collision", "at_limit", "reward",
                                              "stability", "bad_action", "f1", "f2", "f3", "f4")}
    raw.update(alive=np.ones((n, T)), spool_pos=np.zeros((n, 3)), q=np.zeros((n, T + 1, 6)),
               tcp=np.zeros((n, T + 1, 3)), d_min=np.ones((n, T + 1)), tilt=np.zeros((n, T + 1)),
               d_obstacles=np.ones((n, T + 1)), closest=np.zeros((n, T + 1), int))
    assert rollouts._to_rollouts(raw, np.zeros((n, 3))).steps.tolist() == [T] * n
    raw["q"][2, 3, 1] = np.nan
    with pytest.raises(evaluate.NonFiniteError, match=r"q .*episode\(s\) \[2\]"):
        rollouts._to_rollouts(raw, np.zeros((n, 3)))


# ----------------------------------------------------------------------------- end to end
@pytest.fixture(scope="module")
def run_dir(tmp_path_factory):
    """A run directory with an untrained two-seed PPO policy saved as ``train.run`` saves it."""
    from textile_mjx import agents

    exp = experiments.load("ea_ppo", TINY_PPO)
    env = exp.make_env()
    trainer = agents.make_trainer(exp.algorithm, env, exp.agent)
    keys = jax.random.split(jax.random.PRNGKey(3), exp.run.seeds)
    policy = jax.jit(jax.vmap(trainer.networks.policy_network.init))(keys)
    norm = jax.tree_util.tree_map(lambda x: jnp.stack([x] * exp.run.seeds),
                                  common.init_normalizer(env.observation_size))
    path = tmp_path_factory.mktemp("runs") / exp.name / "untrained"
    path.mkdir(parents=True)
    (path / "experiment.json").write_text(json.dumps(exp.to_dict()))
    train.save_policy(path / "policy", exp, (norm, policy))
    return path


@pytest.fixture(scope="module")
def result(run_dir):
    return evaluate.evaluate_run(run_dir, episodes=EPISODES)


def test_time_policies_times_each_run_on_the_held_out_spools(run_dir):
    """The baselines' policy timing: one entry per run, named by its experiment."""
    from textile_mjx.baselines import compare, straight

    out = compare.time_policies([run_dir], episodes=EPISODES)
    assert list(out) == ["ea_ppo"] and out["ea_ppo"]["run_dir"] == str(run_dir)
    assert out["ea_ppo"]["seconds_per_query"] > 0 and out["ea_ppo"]["compile_seconds"] > 0
    with pytest.raises(straight.BaselineInputError, match="episodes must be >= 1"):
        compare.time_policies([run_dir], episodes=0)


def _check_eval(res: dict, episodes: int, seeds: int, native_checked: bool) -> None:
    """Schema and internal consistency of an eval.json dict."""
    assert res["schema"] == evaluate.SCHEMA_VERSION and res["episodes"] == episodes
    assert (res["experiment"], res["algorithm"], res["env"]) == ("ea_ppo", "ppo", "reach_ea")
    assert [sd["seed_index"] for sd in res["seeds"]] == list(range(seeds))
    targets = None
    for sd in res["seeds"]:
        eps = sd["episodes"]
        assert [ep["episode"] for ep in eps] == list(range(episodes))
        if targets is None:
            targets = [ep["target"] for ep in eps]
        assert [ep["target"] for ep in eps] == targets  # every seed sees the same spools
        for ep in eps:
            assert len(ep["q"]) == len(ep["tcp"]) == len(ep["d_min"]) == ep["steps"] + 1
            assert sum(ep[f] for f in ("success", "collision", "at_limit", "timeout")) >= 1
            assert ep["collision"] == (ep["d_min"][-1] < 0)
            assert ep["min_clearance"] == pytest.approx(min(ep["d_min"]), abs=1e-7)
            assert ep["min_clearance_obstacles"] >= ep["min_clearance"]
            assert ep["closest_obstacle"] not in base.CLEARANCE_EXCLUDE
            assert len(ep["joint_speed_mean"]) == 6
            assert (ep["native"] is not None) == native_checked
        m = sd["metrics"]
        for flag in ("success", "collision", "timeout"):
            assert m[flag] == pytest.approx(np.mean([ep[flag] for ep in eps]))
        assert m["path_length"] == pytest.approx(np.mean([ep["path_length"] for ep in eps]))
        np.testing.assert_allclose(m["joint_speed_max"],
                                   np.mean([ep["joint_speed_max"] for ep in eps], axis=0))
        if not any(ep["success"] for ep in eps):
            assert m["path_length_success"] is None
    for name, agg in res["aggregate"].items():
        per_seed = [sd["metrics"][name] for sd in res["seeds"]]
        assert agg["per_seed"] == per_seed
        have = [v for v in per_seed if v is not None]
        assert agg["n"] == len(have)
        if have:
            np.testing.assert_allclose(agg["mean"], np.mean(have, axis=0))
    assert set(res["units"]) >= {"f1", "f2", "f3", "f4", "min_clearance", "stability"}


def test_evaluate_run_writes_a_consistent_eval_json(result, run_dir, cell):
    on_disk = json.loads((run_dir / evaluate.EVAL_FILE).read_text())
    assert on_disk == result
    _check_eval(result, EPISODES, seeds=2, native_checked=True)
    nat = result["native"]
    assert nat["checked"] and nat["configs"] >= 2 * EPISODES
    # the JAX clearance model agrees with MuJoCo's distances on every episode's closest
    # configurations (to every obstacle, and to those the path must avoid)
    assert [d for d in nat["disagreements"] if d["kind"] == "clearance"] == []
    assert all("obstacle_step" in ep["native"] for sd in result["seeds"] for ep in sd["episodes"])
    assert nat["count"] == len({(d["seed_index"], d["episode"]) for d in nat["disagreements"]})
    for sd in result["seeds"]:
        for ep in sd["episodes"]:
            flag = ep["collision"] != ep["native"]["collision"]
            listed = [d for d in nat["disagreements"] if d["kind"] == "collision_flag"
                      and (d["seed_index"], d["episode"]) == (sd["seed_index"], ep["episode"])]
            assert bool(listed) == flag
    # the per-episode metrics are path_metrics of the stored path
    ep = result["seeds"][1]["episodes"][2]
    env = train.load_policy(run_dir).env
    again = evaluate.path_metrics(ep["q"], ep["tcp"], evaluate.MetricParams.from_env(env),
                                  ep["d_min"])
    for name, value in again.items():
        np.testing.assert_allclose(ep[name], value, rtol=2e-5, atol=1e-7, err_msg=name)
    assert "min_clearance_obstacles" not in again  # path_metrics got no d_obstacles
    assert result["params"]["joint_names"][0] == "er10_joint1"
    np.testing.assert_allclose(result["params"]["max_joint_speed"], cell.task.max_joint_speed)


def test_held_out_spools_and_starts_are_nested(run_dir):
    """Episode i of a held-out set is the same spool (and start key) whatever the set's size,
    so the evaluations during training are a prefix of a later, larger one."""
    env = train.load_policy(run_dir).env
    few, many = evaluation.held_out_targets(env, 3), evaluation.held_out_targets(env, 7)
    np.testing.assert_array_equal(few, many[:3])
    assert len({tuple(p) for p in np.asarray(many).tolist()}) == 7
    assert env.cell.task.region_1.contains(np.asarray(many), tol=1e-6).all()  # float32
    key = jax.random.PRNGKey(3)
    np.testing.assert_array_equal(evaluation.episode_keys(key, 2),
                                  evaluation.episode_keys(key, 5)[:2])


def test_rollout_of_a_loaded_policy_reproduces_eval_json_and_the_env_costs(result, run_dir):
    policy = train.load_policy(run_dir, seed_index=1)
    env = policy.env
    targets = evaluation.held_out_targets(env, EPISODES)
    ro = evaluate.rollout(env, policy, targets)
    T = env.cfg.episode_length
    assert ro.q.shape == (EPISODES, T + 1, 6) and ro.valid.shape == (EPISODES, T + 1)
    assert ro.stability.shape == (EPISODES, T)
    assert np.all(ro.d_obstacles >= ro.d_min)  # fewer obstacles, never closer
    for i, ep in enumerate(result["seeds"][1]["episodes"]):
        n = ep["steps"] + 1
        assert ro.valid[i].tolist() == [True] * n + [False] * (T + 1 - n)
        np.testing.assert_array_equal(ro.q[i, :n].astype(np.float32),
                                      np.asarray(ep["q"], np.float32))
        assert np.all(ro.q[i, n:] == ro.q[i, n - 1])  # frozen after the end
        # f1, f2 and f4 as the env summed them while stepping
        inc = ro.increments[i].sum(axis=0)
        np.testing.assert_allclose([ep["f1"], ep["f2"], ep["f4"]], inc[[0, 1, 3]],
                                   rtol=1e-4, atol=1e-7)
        np.testing.assert_allclose(ep["stability"], ro.stability[i].sum() / ep["steps"],
                                   rtol=1e-5)


def test_bad_run_inputs_raise_named_errors(tmp_path, run_dir):
    with pytest.raises(evaluate.RunNotFoundError):
        evaluate.evaluate_run(tmp_path / "missing")
    with pytest.raises(evaluate.PolicyNotFoundError, match="policy"):
        evaluate.evaluate_run(tmp_path)
    for bad in (0, -3, 2.5, True):
        with pytest.raises(evaluate.EvaluationInputError, match="episodes"):
            evaluate.evaluate_run(run_dir, episodes=bad)
    with pytest.raises(evaluate.RunNotFoundError, match="eval"):
        trajectory.export_run(tmp_path, tmp_path / "out")
    assert cli.main(["eval", str(tmp_path / "missing")]) == cli.BAD_INPUT
    assert cli.main(["eval", str(run_dir), "--episodes", "0"]) == cli.BAD_INPUT
    assert cli.main(["eval", str(run_dir), "--export", str(tmp_path), "--speed-fraction", "2"]) \
        == cli.BAD_INPUT
    assert cli.main(["eval", str(run_dir), "--episode", "1"]) == cli.BAD_INPUT  # no --export


def test_cli_eval_exports_a_chosen_episode(result, run_dir, tmp_path, capsys):
    run_dir = shutil.copytree(run_dir, tmp_path / "run")  # leave the shared eval.json alone
    out = tmp_path / "traj"
    rc = cli.main(["eval", str(run_dir), "--episodes", str(EPISODES), "--no-native",
                   "--export", str(out), "--seed", "1", "--episode", "2"])
    assert rc == 0
    printed = capsys.readouterr().out
    assert "success" in printed and "eval.json" in printed
    res = json.loads((run_dir / evaluate.EVAL_FILE).read_text())
    assert not res["native"]["checked"]
    _check_eval(res, EPISODES, seeds=2, native_checked=False)
    ep = res["seeds"][1]["episodes"][2]
    assert ep["q"] == result["seeds"][1]["episodes"][2]["q"]  # deterministic
    t, q = trajectory.read_trajectory_csv(out / "seed1_ep002.csv")
    keep = np.concatenate([[True], np.any(np.diff(ep["q"], axis=0) != 0, axis=1)])
    assert np.array_equal(q, np.asarray(ep["q"])[keep])
    assert t[-1] == pytest.approx(ep["duration"], rel=1e-4)
    meta = json.loads((out / "seed1_ep002.json").read_text())["metadata"]
    assert (meta["seed_index"], meta["episode"], meta["success"]) == (1, 2, ep["success"])
    with pytest.raises(evaluate.EvaluationInputError, match="seed_index"):
        trajectory.export_run(run_dir, out, seed_index=5)


@pytest.mark.slow
def test_trained_run_end_to_end(tmp_path):
    """``train.run`` (tiny PPO, 2 seeds, 1 update) then ``evaluate_run`` and the export."""
    from textile_mjx import agents

    exp = experiments.load("ea_ppo", TINY_PPO)
    per_update = agents.make_trainer(exp.algorithm, exp.make_env(),
                                     exp.agent).env_steps_per_update
    exp = experiments.load("ea_ppo", {**TINY_PPO, "run.total_steps": per_update})
    run = train.run(exp, runs_dir=tmp_path, progress=False, log=lambda *_: None)
    res = evaluate.evaluate_run(run.run_dir, episodes=EPISODES)
    _check_eval(res, EPISODES, seeds=2, native_checked=True)
    written = trajectory.export_run(run.run_dir, tmp_path / "traj", seed_index=0, episode=0)
    assert len(written) == 1 and written[0].csv.exists()


def test_native_replay_in_worker_processes_gives_the_same_eval_json(result, run_dir,
                                                                     monkeypatch):
    """Two spawned workers, one episode per task: the episodes come back in order, each with
    the record and the disagreements the in-process replay gives."""
    from textile_mjx.evaluate import workers

    monkeypatch.setattr(workers, "CHUNK", 1)
    assert workers.chunks(EPISODES) == [range(i, i + 1) for i in range(EPISODES)]
    pooled = evaluate.evaluate_run(run_dir, episodes=EPISODES, workers=2, write=False)
    assert pooled["native"]["checked"] and pooled["native"]["configs"] > 0
    for key in set(result) | set(pooled):
        if key != "created":
            assert pooled[key] == result[key], key
