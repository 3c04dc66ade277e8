"""Every baseline on the evaluator's held-out set, scored by the evaluator's metrics.

:func:`compare` plans one path per held-out spool position B (the B positions and start
states of :func:`textile_mjx.evaluate.evaluate_run`: ``held_out_targets(env, episodes)`` and
the key ``EVAL_SEED + 1``), with each planner of ``PLANNERS``:

    straight_line   the TCP straight at B, one env step (``max_step``) at a time, the env's IK
                    keeping the tool vertical-down (the paper's "traditional" method)
    via_point       open-loop env actions along start -> lift -> above B -> B (a hand-made route,
                    ``via_height`` above the higher end)
    trajopt         gradient-based optimisation of the actions on F(X) (:mod:`.trajopt`),
                    executed open-loop in the env
    rrt_connect     OMPL RRT-Connect in joint space, native MuJoCo collision checking,
                    shortcutting (:mod:`.rrt`), from the same start configuration to the
                    closed-form tool-down IK solution at B nearest it

The first three run through the env (so their paths are env rollouts, ended by the env's own
success / collision / joint-limit / time-limit rules); the RRT path is a joint path, scored by
the same rules on its configurations (:func:`joint_path_rollouts`). Every path then gets
:func:`textile_mjx.evaluate.rollout_metrics` and the native-MuJoCo replay of the evaluator, so
the numbers are those of ``eval.json`` for a policy.

``seconds_per_query`` is the wall time from the query (start state, B) to the joint path, on
this machine, compile excluded: for the batched planners (the env's rollout, the batched
trajectory optimisation and its execution) the batch's time divided by the number of queries;
for RRT-Connect, which plans one query at a time on one core, the mean over queries of the goal
IK plus the planning. ``compile_seconds`` is reported separately.
"""

from __future__ import annotations

import datetime
import functools
import platform
import time
from collections.abc import Callable, Sequence
from concurrent.futures import Executor
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from textile_mjx import collision, costs
from textile_mjx.agents import evaluation
from textile_mjx.baselines.straight import (
    BaselineInputError,
    start_states,
    straight_line_policy,
    via_point_plans,
)
from textile_mjx.baselines.trajopt import TrajOptConfig
from textile_mjx.evaluate.workers import pool as replay_pool

__all__ = ["PLANNERS", "SCHEMA_VERSION", "compare", "joint_path_rollouts", "time_policies",
           "write"]

PLANNERS = ("straight_line", "via_point", "trajopt", "rrt_connect")
SCHEMA_VERSION = 1


def _timed(fn: Callable, *args) -> tuple[Any, float, float]:
    """``fn(*args)`` twice: the first call's time (compile + run) less the second's is the
    compile time; the second call's result and time are returned."""
    t0 = time.perf_counter()
    jax.block_until_ready(fn(*args))
    first = time.perf_counter() - t0
    t0 = time.perf_counter()
    out = jax.block_until_ready(fn(*args))
    run = time.perf_counter() - t0
    return out, run, max(first - run, 0.0)


def joint_path_rollouts(env, paths: Sequence[np.ndarray], targets, solved: Sequence[bool]):
    """Joint paths (each ``(n_i, 6)`` [rad], ``n_i >= 1``) as :class:`Rollouts` of ``env``.

    Configuration 0 is the start; the TCP, tilt and clearances come from the env's kinematics
    and clearance model with the spool where the env puts it for each B. The env's rules end a
    path: ``collision`` if the clearance is negative anywhere, else ``at_limit`` if a joint
    comes within ``joint_limit_margin`` of its range, else ``success`` if the planner solved it
    and the last configuration meets the env's success test (TCP within ``success_tolerance``
    of B, tool within ``success_angle_deg`` of vertical), else a time-out. A path of one
    configuration (nothing planned) is held for one step. Reward and the env's increments are
    0 (a planner has no reward); S per step is Eq. 12's. An env with layouts scores each path
    in its episode's layout (``env.evaluation_layouts(targets)``).
    """
    from textile_mjx.evaluate.rollouts import Rollouts, _check_targets

    targets = np.asarray(_check_targets(targets))
    if len(paths) != len(targets) or len(solved) != len(targets):
        raise BaselineInputError(f"need one path and one solved flag per target "
                                 f"({len(targets)}), got {len(paths)} and {len(solved)}")
    paths = [np.asarray(p, np.float32) for p in paths]
    for i, p in enumerate(paths):
        if p.ndim != 2 or p.shape[1] != 6 or len(p) < 1 or not np.isfinite(p).all():
            raise BaselineInputError(f"path {i} must be a finite (n, 6) array, got {p.shape}")
    paths = [p if len(p) > 1 else np.repeat(p, 2, axis=0) for p in paths]
    steps = np.array([len(p) - 1 for p in paths])
    t = int(steps.max())
    q = np.stack([np.concatenate([p, np.repeat(p[-1:], t + 1 - len(p), axis=0)]) for p in paths])
    valid = np.arange(t + 1)[None, :] <= steps[:, None]
    spool = targets - np.asarray(env.cell.task.spool_to_B, np.float32)
    lays = env.evaluation_layouts(targets) if env.layout_config is not None else None

    cfg = env.cfg
    tcp, tilt, d_min, d_obst, closest, stab = (
        np.asarray(x) for x in jax.jit(functools.partial(_path_geometry, env))(q, spool, lays))
    lower = np.asarray(env._lower) + cfg.joint_limit_margin
    upper = np.asarray(env._upper) - cfg.joint_limit_margin
    collided = np.any(valid & (d_min < 0), axis=1)
    at_limit = ~collided & np.any(valid[..., None] & ((q <= lower) | (q >= upper)), axis=(1, 2))
    last = steps
    dist = np.linalg.norm(tcp[np.arange(len(q)), last] - targets, axis=1)
    reached = (dist <= cfg.success_tolerance) & (
        tilt[np.arange(len(q)), last] <= np.deg2rad(cfg.success_angle_deg))
    success = np.asarray(solved, bool) & reached & ~collided & ~at_limit
    zeros = np.zeros((len(q), t), np.float32)
    stab = np.where(valid[:, 1:], stab, 0.0)
    return Rollouts(targets, spool, q, tcp, d_min, d_obst, closest, tilt, valid, steps, success,
                    collided, at_limit, zeros, stab, zeros, np.zeros((len(q), t, 4), np.float32),
                    None if lays is None else jax.tree.map(np.asarray, lays))


def _path_geometry(env, q, spool, lays):
    """Per configuration of the paths ``q`` (N, T+1, 6): TCP, tilt, d_min, the clearance
    without ``CLEARANCE_EXCLUDE`` and its obstacle, and S per step (Eq. 12), each episode with
    its spool (N, 3) and layout (a batched Layout, or None)."""
    from textile_mjx.envs.reach import tool_tilt
    from textile_mjx.evaluate.rollouts import _obstacle_clearance

    def one(qi, s, lay):
        xpos, xmat, tcp, rot = env.arm.body_poses(qi)
        return tcp, tool_tilt(rot), collision.clearance(env.clearance_model_of(lay), xpos,
                                                        xmat, s).d_min

    cfg = env.cfg
    tcp, tilt, d_min = jax.vmap(jax.vmap(one, in_axes=(0, None, None)))(q, spool, lays)
    d_obst, closest = _obstacle_clearance(env, q, spool, lays)
    s = jax.vmap(jax.vmap(lambda a, b: costs.stability(a, b, cfg.stability_k,
                                                       cfg.stability_d)))(q[:, :-1], q[:, 1:])
    return tcp, tilt, d_min, d_obst, closest, s


def _plan_straight(env, targets, key, **_):
    from textile_mjx.evaluate.rollouts import _rollout_arrays, _to_rollouts

    fn = jax.jit(lambda t, k: _rollout_arrays(env, straight_line_policy(env), t, k))
    raw, run, comp = _timed(fn, targets, key)
    return _to_rollouts(raw, targets), run, comp, {}


def _plan_via_point(env, targets, key, via_height: float = 0.15, **_):
    from textile_mjx.evaluate.rollouts import _actions_fn, _to_rollouts

    horizon = env.cfg.episode_length
    tcp0 = np.asarray(start_states(env, targets, key).info["tcp"])  # the query, not planning
    t0 = time.perf_counter()
    plans = via_point_plans(tcp0, np.asarray(targets), (via_height,), horizon,
                            env.cfg.max_step)[:, 0].astype(np.float32)
    build = time.perf_counter() - t0
    raw, run, comp = _timed(_actions_fn(env), jnp.asarray(plans), targets, key)
    return _to_rollouts(raw, targets), run + build, comp, {"via_height": via_height}


def _plan_trajopt(env, targets, key, trajopt_cfg: TrajOptConfig | None = None, **_):
    from textile_mjx.baselines import trajopt
    from textile_mjx.evaluate.rollouts import _actions_fn, _to_rollouts

    cfg = trajopt_cfg or TrajOptConfig()
    res = trajopt.optimise(env, targets, key, cfg)
    raw, run, comp = _timed(_actions_fn(env), jnp.asarray(res.actions), targets, key)
    extra = {"config": cfg._asdict(), "start_index": res.start_index.tolist(),
             "objective": res.objective.tolist(), "objective_start": res.objective_start.tolist(),
             "feasible": res.feasible.tolist()}
    return (_to_rollouts(raw, targets), res.plan_seconds + run, res.compile_seconds + comp,
            extra)


def _rrt_query(cell, data, i: int, q_start, b, rrt_time_limit: float, layout=None):
    """RRT-Connect for query ``i`` (start ``q_start``, spool position B ``b``, the table's boxes
    of ``layout``, None: the cell's): ``(joint path, solved, status, seconds)``; a
    one-configuration path when there is no plan."""
    from textile_mjx.baselines import joint_space, rrt
    from textile_mjx.evaluate.replay import with_layout

    if layout is not None:
        import mujoco

        cell = with_layout(cell, layout)
        data = mujoco.MjData(cell.model)
    spool = joint_space.spool_position(cell, b)
    t0 = time.perf_counter()
    try:
        q_goal = joint_space.goal_configuration(cell, b, q_ref=q_start, spool_pos=spool,
                                                data=data)
        plan = rrt.plan_rrt_connect(cell, q_start, q_goal, spool, time_limit=rrt_time_limit,
                                    seed=i, data=data)
        out = (plan.q, plan.solved, plan.status)
    except joint_space.PlanningInputError as err:  # no collision-free goal or start: no plan
        out = (q_start[None], False, f"{type(err).__name__}: {err}")
    return (*out, time.perf_counter() - t0)


def _rrt_queries(cell_path: str, queries: list, rrt_time_limit: float) -> list:
    """:func:`_rrt_query` of each ``(i, q_start, b)`` in a worker process (its own cell)."""
    import mujoco

    from textile_mjx import scene

    cell = scene.load_scene(cell_path)
    data = mujoco.MjData(cell.model)
    return [_rrt_query(cell, data, i, q, b, rrt_time_limit, lay) for i, q, b, lay in queries]


def _plan_rrt(env, targets, key, rrt_time_limit: float = 1.0, pool=None, **_):
    import mujoco

    from textile_mjx.evaluate.workers import chunks

    cell = env.cell
    starts = start_states(env, targets, key)
    q0 = np.asarray(starts.info["qpos"], float)
    lays = [None] * len(q0)
    if "layout" in starts.info:
        lay = jax.tree.map(np.asarray, starts.info["layout"])
        lays = [type(lay)(*(a[i] for a in lay)) for i in range(len(q0))]
    queries = list(zip(range(len(q0)), q0, np.asarray(targets, float), lays, strict=True))
    if pool is None:
        data = mujoco.MjData(cell.model)
        found = [_rrt_query(cell, data, i, q, b, rrt_time_limit, lay)
                 for i, q, b, lay in queries]
    else:  # one query per task: each plans on one core, as here
        futures = [pool.submit(_rrt_queries, str(cell.path), queries[r.start:r.stop],
                               rrt_time_limit) for r in chunks(len(queries), 1)]
        found = [x for f in futures for x in f.result()]
    paths, solved, status, seconds = (list(x) for x in zip(*found, strict=True))
    ro = joint_path_rollouts(env, paths, targets, solved)
    return ro, float(np.sum(seconds)), 0.0, {"time_limit": rrt_time_limit, "status": status,
                                             "seconds": seconds}


def _score(env, ro, native_check: bool, pool=None) -> dict:
    """The evaluator's per-episode metrics, their means and native replay of ``ro`` (in
    ``pool``'s processes when given)."""
    from textile_mjx.evaluate.base import DEFAULT_RESOLUTION
    from textile_mjx.evaluate.metrics import MetricParams, seed_metrics
    from textile_mjx.evaluate.runner import _native_summary, _NativeCheck, _seed_episodes

    tol = float(env.clearance_model.spool_ring_error) + 1e-4
    check = _NativeCheck(env, DEFAULT_RESOLUTION, tol, pool) if native_check else None
    eps = _seed_episodes(env, MetricParams.from_env(env), ro, 0, check)
    return {"metrics": seed_metrics(eps), "episodes": eps,
            "native": _native_summary(check, DEFAULT_RESOLUTION, tol)}


def _run_planner(name: str, env, targets, key, native_check: bool, pool, log, **settings):
    """One planner's entry of :func:`compare`'s ``planners``, and its log line."""
    ro, seconds, compile_s, extra = _PLANNER_FNS[name](env, targets, key, pool=pool, **settings)
    out = {**_score(env, ro, native_check, pool), "seconds_per_query": seconds / len(targets),
           "compile_seconds": compile_s, "settings": extra}
    m = out["metrics"]
    log(f"{name}: success {m['success']:.2f}, collision {m['collision']:.2f}, "
        f"{1e3 * seconds / len(targets):.1f} ms per query")
    return out


_PLANNER_FNS = {"straight_line": _plan_straight, "via_point": _plan_via_point,
                "trajopt": _plan_trajopt, "rrt_connect": _plan_rrt}


def _plan_all(planners, env, targets, key, native_check, pool, log, wait_for_device,
              **settings) -> dict:
    """Every planner's entry, in the order of ``planners``; with ``wait_for_device``, trajopt
    compiled first and planned last, after the wait."""
    held = wait_for_device is not None and "trajopt" in planners
    if held:
        from textile_mjx.baselines import trajopt

        trajopt.prepare(env, targets, key, settings["trajopt_cfg"])
    run = lambda name: _run_planner(name, env, targets, key, native_check, pool, log,  # noqa: E731
                                    **settings)
    out = {name: run(name) for name in planners if not (held and name == "trajopt")}
    if held:
        wait_for_device()
        out["trajopt"] = run("trajopt")
    return {name: out[name] for name in planners}


def compare(env_name: str = "reach_em", episodes: int = 100,
            planners: Sequence[str] = PLANNERS, *, env_overrides: dict | None = None,
            key: jax.Array | None = None,
            native_check: bool = True, via_height: float = 0.15,
            trajopt_cfg: TrajOptConfig | None = None, rrt_time_limit: float = 1.0,
            log: Callable[[str], Any] | None = None,
            workers: int | Executor | None = None,
            wait_for_device: Callable[[], Any] | None = None) -> dict:
    """Plan and score every planner of ``planners`` on ``episodes`` held-out spools.

    Args:
        env_name: the env whose IK, rules and MIEGO weights the planners use (``reach_em``:
            the weights trajopt minimises; the held-out episodes are those of every variant).
        env_overrides: its config changes (e.g. an experiment's ``env_overrides``; with
            ``layout_max_boxes`` > 0 every planner plans and is scored in each episode's
            layout, those of the evaluator).
        episodes: held-out spool positions (>= 1), the evaluator's set.
        planners: names from ``PLANNERS``.
        key: start perturbations (default: the evaluator's ``PRNGKey(EVAL_SEED + 1)``).
        native_check: replay every path in native MuJoCo (as ``evaluate_run`` does).
        via_height, trajopt_cfg, rrt_time_limit: the planners' settings (see the modules).
        log: called with one line per planner.
        workers: processes for the CPU parts, RRT-Connect's queries and the native replay
            (:mod:`textile_mjx.evaluate.workers`; the numbers are the same): a number (0 or 1:
            in this process), an executor to use, or None: every core on a machine with more
            than two, else in this process.

    Returns:
        ``{"schema", "env", "created", "episodes", "eval_seed", "machine", "planners": {name:
        {"metrics": per-episode means (``seed_metrics``), "episodes": [... as in eval.json],
        "native": the native block, "seconds_per_query", "compile_seconds", "settings"}}}``.
    """
    from textile_mjx import envs
    from textile_mjx.evaluate.rollouts import _default_key

    unknown = [p for p in planners if p not in _PLANNER_FNS]
    if unknown or not planners:
        raise BaselineInputError(f"unknown planner(s) {unknown}; valid: {', '.join(PLANNERS)}")
    if int(episodes) < 1:
        raise BaselineInputError(f"episodes must be >= 1, got {episodes}")
    env = envs.make(env_name, **(env_overrides or {}))
    targets = evaluation.held_out_targets(env, int(episodes))
    key = _default_key() if key is None else key
    log = log or (lambda _msg: None)
    given = isinstance(workers, Executor)
    pool = workers if given else replay_pool(workers)
    try:
        out = _plan_all(planners, env, targets, key, native_check, pool, log, wait_for_device,
                        via_height=via_height, trajopt_cfg=trajopt_cfg,
                        rrt_time_limit=rrt_time_limit)
    finally:
        if pool is not None and not given:
            pool.shutdown()
    return {"schema": SCHEMA_VERSION, "env": env_name, "env_overrides": dict(env_overrides or {}),
            "episodes": int(episodes),
            "eval_seed": evaluation.EVAL_SEED,
            "created": datetime.datetime.now(datetime.UTC).isoformat(timespec="seconds"),
            "machine": {"processor": platform.processor() or platform.machine(),
                        "devices": [str(d) for d in jax.devices()], "jax": jax.__version__},
            "planners": out}


def time_policies(run_dirs: Sequence, episodes: int = 100,
                  key: jax.Array | None = None) -> dict[str, dict]:
    """Time per query of trained policies, measured as the planners' is: one deterministic
    rollout of seed 0's policy of each run on the first ``episodes`` held-out spools, compile
    excluded, divided by ``episodes``. Returns ``{experiment: {"run_dir", "seconds_per_query",
    "compile_seconds"}}`` (the policies' metrics come from their own ``eval.json``)."""
    from textile_mjx import train
    from textile_mjx.evaluate.rollouts import _default_key, _loaded_rollout_fn
    from textile_mjx.evaluate.runner import run_paths

    if int(episodes) < 1:
        raise BaselineInputError(f"episodes must be >= 1, got {episodes}")
    key = _default_key() if key is None else key
    out = {}
    for run_dir in run_dirs:
        _, policy_path = run_paths(run_dir)
        loaded = train.load_policy(policy_path, 0)
        env, exp = loaded.env, loaded.experiment
        if env.cfg.segment != 1:
            raise BaselineInputError(f"the baselines plan segment 1 (A -> B); {exp.name} is "
                                     f"a segment-{env.cfg.segment} policy")
        targets = evaluation.held_out_targets(env, int(episodes))
        fn = _loaded_rollout_fn(env, exp)
        params = jax.tree_util.tree_map(lambda x: x[0], loaded.all_seeds)
        _, run, comp = _timed(fn, params, targets, key)
        out[exp.name] = {"run_dir": str(run_dir), "seconds_per_query": run / int(episodes),
                         "compile_seconds": comp}
    return out


def write(result: dict, path) -> None:
    """Write a :func:`compare` result as JSON (atomically)."""
    from pathlib import Path

    from textile_mjx.evaluate.runner import _write_json

    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    _write_json(path, result)
