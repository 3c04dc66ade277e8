"""Straight-line IK, via-point plans, open-loop execution, trajectory optimisation, comparison."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from textile_mjx import envs, evaluate
from textile_mjx.agents import evaluation
from textile_mjx.baselines import compare, straight, trajopt

N = 4  # held-out episodes (the first N of the evaluator's set)


@pytest.fixture(scope="module")
def env():
    return envs.make("reach_em")


@pytest.fixture(scope="module")
def targets(env):
    return evaluation.held_out_targets(env, N)


@pytest.fixture(scope="module")
def straight_ro(env, targets):
    return evaluate.rollout(env, straight.straight_line_policy(env), targets)


@pytest.fixture(scope="module")
def via_ro(env, targets):
    key = jax.random.PRNGKey(evaluation.EVAL_SEED + 1)
    tcp0 = np.asarray(straight.start_states(env, targets, key).info["tcp"])
    plans = straight.via_point_plans(tcp0, np.asarray(targets), (0.15,), env.cfg.episode_length,
                                     env.cfg.max_step)[:, 0]
    return evaluate.rollout_actions(env, plans, targets)


def test_straight_line_collides_on_every_held_out_query(straight_ro):
    # the straight line from A to B passes through the gantry's cross beam (Fig. 1 of the paper)
    assert straight_ro.collision.all() and not straight_ro.success.any()
    assert (straight_ro.steps < 50).all()  # it hits before it could reach B


def test_via_point_route_succeeds_on_every_held_out_query(env, via_ro):
    assert via_ro.success.all() and not via_ro.collision.any()
    n = via_ro.steps
    ends = via_ro.tcp[np.arange(N), n]
    assert (np.linalg.norm(ends - via_ro.targets, axis=1) <= env.cfg.success_tolerance).all()
    assert (via_ro.d_min[via_ro.valid] > 0).all()


def test_via_point_plan_is_the_polyline():
    p0, b = np.array([0.0, 0.0, 1.0]), np.array([0.3, 0.0, 0.9])
    u = straight.via_point_plan(p0, b, 0.1, horizon=40, max_step=0.03, spacing=1.0)
    pts = p0 + 0.03 * np.cumsum(u, axis=0)
    np.testing.assert_allclose(pts[-1], b, atol=1e-12)  # ends at B, then zero actions
    assert np.all(np.linalg.norm(u, axis=1) <= 1 + 1e-12)
    assert np.isclose(pts[:, 2].max(), 1.1)  # 10 cm over the higher end
    # straight up first, in ceil(0.1 / 0.03) = 4 equal steps, then across, then down
    np.testing.assert_allclose(pts[:4], [[0.0, 0.0, 1.0 + 0.025 * k] for k in range(1, 5)])
    assert np.allclose(pts[4:14, 2], 1.1) and np.allclose(pts[13], [0.3, 0.0, 1.1])
    with pytest.raises(straight.BaselineInputError):
        straight.via_point_plan(p0, b, -0.1, 40, 0.03)
    with pytest.raises(straight.BaselineInputError):
        straight.via_point_plan(p0, [np.nan, 0, 0], 0.1, 40, 0.03)


def test_open_loop_actions_reproduce_the_policy_rollout(env, targets, straight_ro):
    # the straight-line policy's actions, recorded from its rollout, executed open-loop
    n = straight_ro.q.shape[1] - 1
    actions = (straight_ro.targets[:, None] - straight_ro.tcp[:, :n]) / env.cfg.max_step
    again = evaluate.rollout_actions(env, actions, targets)
    np.testing.assert_array_equal(again.steps, straight_ro.steps)
    np.testing.assert_array_equal(again.collision, straight_ro.collision)
    # the same steps up to float32 rounding (the policy takes delta from its observation)
    np.testing.assert_allclose(again.q[again.valid], straight_ro.q[straight_ro.valid], atol=1e-5)
    with pytest.raises(evaluate.EvaluationInputError):
        evaluate.rollout_actions(env, actions[:, :, :2], targets)


def test_joint_path_rollouts_match_the_env_on_its_own_paths(env, targets, via_ro):
    paths = [via_ro.path(i)[0] for i in range(N)]
    ro = compare.joint_path_rollouts(env, paths, targets, [True] * N)
    np.testing.assert_array_equal(ro.steps, via_ro.steps)
    assert ro.success.all() and not ro.collision.any() and not ro.at_limit.any()
    for i in range(N):
        n = ro.steps[i] + 1
        for name in ("tcp", "d_min", "d_obstacles", "tilt"):
            np.testing.assert_allclose(getattr(ro, name)[i, :n], getattr(via_ro, name)[i, :n],
                                       atol=2e-5, err_msg=name)
        np.testing.assert_allclose(ro.stability[i, :n - 1], via_ro.stability[i, :n - 1],
                                   atol=1e-5)
    # a path that stays at the start is a time-out; unsolved paths never succeed
    stay = compare.joint_path_rollouts(env, [p[:1] for p in paths], targets, [True] * N)
    assert stay.timeout.all() and (stay.steps == 1).all()
    unsolved = compare.joint_path_rollouts(env, paths, targets, [False] * N)
    assert not unsolved.success.any()
    with pytest.raises(straight.BaselineInputError):
        compare.joint_path_rollouts(env, paths[:2], targets, [True] * N)


def test_trajopt_objective_gradient_matches_finite_differences(env, targets):
    """jax.grad of the path objective J(u) (through IK, kinematics and clearance) against a
    central difference along random directions, on a short path near the gantry."""
    cfg = trajopt.TrajOptConfig(horizon=4)
    key = jax.random.PRNGKey(evaluation.EVAL_SEED + 1)
    k_reset, _ = jax.random.split(key)
    s0 = jax.jit(env.reset_at)(evaluation.episode_keys(k_reset, 1)[0], targets[0])
    # a plan up and over: clearance, f1..f4 and the goal terms all vary with u
    u = jnp.asarray(straight.via_point_plan(np.asarray(s0.info["tcp"]), np.asarray(targets[0]),
                                            0.15, cfg.horizon, env.cfg.max_step), jnp.float32)
    u = u + 0.3 * jax.random.normal(jax.random.PRNGKey(3), u.shape)

    def j(u):
        return trajopt._path_terms(env, cfg, s0, u)[0]

    vg = jax.jit(jax.value_and_grad(j))  # one compiled program for the values and the gradient
    _, g = vg(u)
    assert np.isfinite(np.asarray(g)).all() and float(jnp.abs(g).max()) > 0
    eps = 1e-2
    for seed in range(3):
        v = jax.random.normal(jax.random.PRNGKey(10 + seed), u.shape)
        v = v / jnp.linalg.norm(v)
        fd = (float(vg(u + eps * v)[0]) - float(vg(u - eps * v)[0])) / (2 * eps)
        np.testing.assert_allclose(float(jnp.sum(g * v)), fd, rtol=0.05, atol=0.02)


def test_trajopt_input_errors():
    with pytest.raises(straight.BaselineInputError):
        trajopt.TrajOptConfig(horizon=0).check()
    with pytest.raises(straight.BaselineInputError):
        trajopt.TrajOptConfig(learning_rate=float("nan")).check()
    with pytest.raises(straight.BaselineInputError):
        compare.compare(planners=("dijkstra",))


def test_a_held_back_trajopt_is_compiled_first_and_planned_after_the_wait(monkeypatch):
    """With ``wait_for_device`` the accelerator's planner compiles before the others plan and
    plans after the wait returns; the result keeps the order of ``planners``."""
    events = []
    monkeypatch.setattr(trajopt, "prepare", lambda *a, **k: events.append("compile"))
    monkeypatch.setattr(compare, "_run_planner",
                        lambda name, *a, **k: events.append(name) or {"name": name})
    out = compare.compare(episodes=1, planners=("trajopt", "straight_line", "rrt_connect"),
                          native_check=False, wait_for_device=lambda: events.append("wait"))
    assert events == ["compile", "straight_line", "rrt_connect", "wait", "trajopt"]
    assert list(out["planners"]) == ["trajopt", "straight_line", "rrt_connect"]
    events.clear()  # nothing to hold without trajopt, and nothing held without a wait
    compare.compare(episodes=1, planners=("via_point",), native_check=False,
                    wait_for_device=lambda: events.append("wait"))
    compare.compare(episodes=1, planners=("trajopt", "via_point"), native_check=False)
    assert events == ["via_point", "trajopt", "via_point"]


@pytest.mark.slow
def test_a_prepared_trajopt_solver_is_the_one_optimise_runs(env, targets):
    """``prepare`` compiles what ``optimise`` then runs (no second compile; its
    ``compile_seconds`` is the first's)."""
    cfg = trajopt.TrajOptConfig(horizon=3, iterations=2, heights=(0.0,))
    compile_s = trajopt.prepare(env, targets, cfg=cfg)
    cached = dict(trajopt._SOLVERS)
    res = trajopt.optimise(env, targets, cfg=cfg)
    assert trajopt._SOLVERS == cached and res.compile_seconds == compile_s > 0
    assert res.actions.shape == (N, 3, 3) and np.isfinite(res.objective).all()


@pytest.mark.slow
def test_trajopt_improves_and_finds_feasible_paths(env, targets):
    cfg = trajopt.TrajOptConfig(iterations=40)
    res = trajopt.optimise(env, targets, cfg=cfg)
    assert (res.objective <= res.objective_start + 1e-3).all()
    assert res.feasible.any(axis=1).all()
    ro = evaluate.rollout_actions(env, res.actions, targets)
    assert ro.success.all() and not ro.collision.any()


@pytest.mark.slow
def test_compare_scores_every_planner():
    out = compare.compare(episodes=2, trajopt_cfg=trajopt.TrajOptConfig(iterations=20),
                          native_check=True)
    p = out["planners"]
    assert set(p) == set(compare.PLANNERS)
    assert p["straight_line"]["metrics"]["collision"] == 1.0
    assert p["via_point"]["metrics"]["success"] == 1.0
    assert p["rrt_connect"]["metrics"]["success"] == 1.0
    assert p["rrt_connect"]["native"]["count"] == 0
    for rec in p.values():
        assert rec["seconds_per_query"] > 0 and len(rec["episodes"]) == 2


@pytest.mark.slow
def test_rrt_connect_and_its_replay_in_worker_processes_give_the_same_paths():
    """Each query plans in a spawned worker with its own cell, reseeded as here: the same
    paths, verdicts and native records as in this process."""
    here = compare.compare(episodes=3, planners=("rrt_connect",), workers=0)
    pooled = compare.compare(episodes=3, planners=("rrt_connect",), workers=2)
    a, b = here["planners"]["rrt_connect"], pooled["planners"]["rrt_connect"]
    assert a["settings"]["status"] == b["settings"]["status"]
    assert a["metrics"] == b["metrics"] and a["native"] == b["native"]
    assert [ep["q"] for ep in a["episodes"]] == [ep["q"] for ep in b["episodes"]]
