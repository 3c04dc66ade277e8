"""The RRT-Connect baseline (textile_mjx.baselines.rrt): goal IK, plans on the real cell, errors."""

import mujoco
import numpy as np
import pytest

from textile_mjx import envs, native
from textile_mjx.agents import evaluation
from textile_mjx.baselines import joint_space, rrt
from textile_mjx.evaluate.replay import native_replay

N_QUERIES = 3  # held-out B targets in the default suite
SEED = 0


@pytest.fixture(scope="module")
def targets():
    """The first held-out B targets of the evaluation (the env's ``held_out_targets``)."""
    return np.asarray(evaluation.held_out_targets(envs.make("reach_ea"), N_QUERIES), dtype=float)


@pytest.fixture(scope="module")
def data(cell):
    return mujoco.MjData(cell.model)


@pytest.fixture(scope="module")
def queries(cell, targets, data):
    """(b, spool_pos, q_goal) per target, the goal from home (the env's start at A)."""
    home = cell.task.home_qpos
    return [(b, joint_space.spool_position(cell, b),
             joint_space.goal_configuration(cell, b, home, data=data)) for b in targets]


@pytest.fixture(scope="module")
def plans(cell, queries, data):
    return [rrt.plan_rrt_connect(cell, cell.task.home_qpos, q_goal, spool, seed=SEED, data=data)
            for _, spool, q_goal in queries]


def _tcp(cell, data, q):
    data.qpos[cell.ids.arm_qpos] = q
    mujoco.mj_kinematics(cell.model, data)
    site = cell.ids.tcp_site
    return data.site_xpos[site].copy(), data.site_xmat[site].reshape(3, 3).copy()


def test_spool_sits_below_b_as_in_the_env(cell, targets):
    b = targets[0]
    np.testing.assert_allclose(joint_space.spool_position(cell, b), b - cell.task.spool_to_B)
    np.testing.assert_allclose(joint_space.spool_position(cell, cell.task.B),
                               cell.model.body_pos[cell.ids.spool_body], atol=1e-9)


def test_goal_configuration_reaches_b_tool_down(cell, queries, data):
    lo, hi = cell.task.joint_lower, cell.task.joint_upper
    for b, spool, q in queries:
        pos, rot = _tcp(cell, data, q)
        assert np.linalg.norm(pos - b) < 1e-3
        rel = rot.T @ native.tool_down_rotation(b)
        assert np.arccos(np.clip((np.trace(rel) - 1) / 2, -1, 1)) < np.deg2rad(0.5)
        assert np.all((q >= lo) & (q <= hi))
        assert native.arm_contacts(cell, q, spool, data) == []


def test_plans_are_solved_and_collision_free(cell, queries, plans, data):
    t = cell.task
    step = joint_space.default_max_step(cell)
    for (_, spool, q_goal), plan in zip(queries, plans, strict=True):
        assert plan.solved and plan.status == "Exact solution"
        assert np.array_equal(plan.q[0], t.home_qpos) and np.array_equal(plan.q[-1], q_goal)
        assert np.all((plan.q >= t.joint_lower) & (plan.q <= t.joint_upper))
        assert np.all(np.abs(np.diff(plan.q, axis=0)) <= step + 1e-12)
        replay = native_replay(cell, plan.q, spool, data=data)  # DEFAULT_RESOLUTION, 5 mrad
        assert not replay.collision, replay.contacts
        assert plan.planning_time >= plan.solve_time > 0
        assert plan.collision_checks >= replay.configs - 1  # every checked one, and more
        assert plan.raw_states >= 2 and plan.length == pytest.approx(
            joint_space.joint_path_length(plan.q))


def test_same_seed_same_path(cell, queries, plans, data):
    _, spool, q_goal = queries[0]
    other = rrt.plan_rrt_connect(cell, cell.task.home_qpos, q_goal, spool, seed=SEED + 1,
                                 data=data)  # another seed in between must not matter
    again = rrt.plan_rrt_connect(cell, cell.task.home_qpos, q_goal, spool, seed=SEED, data=data)
    assert np.array_equal(again.q, plans[0].q)
    assert again.collision_checks == plans[0].collision_checks
    assert not np.array_equal(other.raw_length, plans[0].raw_length)


def test_simplification_shortens(cell, queries, plans, data):
    _, spool, q_goal = queries[0]
    raw = rrt.plan_rrt_connect(cell, cell.task.home_qpos, q_goal, spool, seed=SEED,
                               simplify=False, data=data)
    assert raw.solved and not raw.simplified
    assert raw.length == pytest.approx(raw.raw_length)
    assert raw.raw_length == plans[0].raw_length  # the same RRT-Connect path before shortcuts
    for plan in plans:
        assert plan.length <= plan.raw_length
    assert any(plan.simplified and plan.length < plan.raw_length - 1e-6 for plan in plans)


def test_endpoint_in_collision_or_outside_limits_raises(cell, queries, data):
    b, spool, q_goal = queries[0]
    home = cell.task.home_qpos
    lo, hi = cell.task.joint_lower, cell.task.joint_upper
    q_lo = np.clip(q_goal, lo, hi)
    q_lo[1] = lo[1] - 0.01
    with pytest.raises(joint_space.InvalidEndpointError, match="q_goal is outside the joint range"):
        rrt.plan_rrt_connect(cell, home, q_lo, spool, data=data)
    # a valid IK solution of B on the other side of the arm: the arm lies in the cell's beams
    branches, valid = joint_space._ik_branches(cell, b, native.tool_down_rotation(b), home)
    colliding = [q for q, ok in zip(branches, valid, strict=True)
                 if ok and native.arm_contacts(cell, q, spool, data)]
    assert colliding
    with pytest.raises(joint_space.InvalidEndpointError, match="q_goal is in collision"):
        rrt.plan_rrt_connect(cell, home, colliding[0], spool, data=data)
    with pytest.raises(joint_space.InvalidEndpointError, match="q_start is in collision"):
        rrt.plan_rrt_connect(cell, colliding[0], q_goal, spool, data=data)


def test_unreachable_goal_raises(cell, data):
    with pytest.raises(joint_space.GoalConfigurationError, match="no collision-free"):
        joint_space.goal_configuration(cell, [4.0, 0.0, 1.0], data=data)
    # B inside the spool: every branch collides
    with pytest.raises(joint_space.GoalConfigurationError):
        joint_space.goal_configuration(cell, cell.task.B - [0.0, 0.0, 0.25], data=data,
                                       spool_pos=joint_space.spool_position(cell, cell.task.B))


@pytest.mark.parametrize("kwargs", [
    {"q_start": np.zeros(5)}, {"q_goal": np.full(6, np.nan)}, {"spool_pos": np.zeros(2)},
    {"time_limit": 0.0}, {"range_": -1.0}, {"resolution": float("inf")}, {"max_step": 0.0},
    {"max_step": np.ones(3)}, {"seed": -1}, {"seed": 1.5},
])
def test_bad_input_raises_before_planning(cell, queries, kwargs):
    _, spool, q_goal = queries[0]
    args = {"q_start": cell.task.home_qpos, "q_goal": q_goal, "spool_pos": spool, **kwargs}
    with pytest.raises(joint_space.PlanningInputError):
        rrt.plan_rrt_connect(cell, args.pop("q_start"), args.pop("q_goal"),
                             args.pop("spool_pos"), **args)
    assert issubclass(joint_space.PlanningInputError, ValueError)


@pytest.mark.slow
def test_many_held_out_queries(cell, data):
    """Ten held-out targets x two seeds: every plan solved and natively collision-free."""
    targets = np.asarray(evaluation.held_out_targets(envs.make("reach_ea"), 10), dtype=float)
    for b in targets:
        spool = joint_space.spool_position(cell, b)
        q_goal = joint_space.goal_configuration(cell, b, cell.task.home_qpos, data=data)
        for seed in (1, 2):
            plan = rrt.plan_rrt_connect(cell, cell.task.home_qpos, q_goal, spool, seed=seed,
                                        time_limit=5.0, data=data)
            assert plan.solved
            assert not native_replay(cell, plan.q, spool, data=data).collision
