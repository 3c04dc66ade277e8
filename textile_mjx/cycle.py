"""The whole yarn cycle of Section 6.2, chained: segment 1, the grasp, segment 2, the placing,
segment 3.

The paper trains and runs segment 1 only. Here each segment is a task of its own
(``ReachConfig.segment``, :mod:`textile_mjx.envs.reach`) with its own policy, and the moves
between them are scripted straight lines of the TCP (:func:`straight_move`), each checked for
collisions at every IK step::

    segment 1   A -> B                     policy 1 (spool on the table below B)
    grasp       align to B; down grasp_depth (the fingers into the hole); attach;
                up grasp_depth (the spool lifted with the gripper)
    segment 2   B -> C                     policy 2 (spool held at the grasp site)
    place       align to C; down grasp_depth - release_height; release (the spool drops
                release_height onto the platform); up to C
    segment 3   C -> A                     policy 3 (spool on the platform below C)

The grasp is the MJCF's: ``scene.TaskConstants.grasp_*`` come from the gripper's ``grasp``
site, so at the bottom of the grasp move the held pose of the spool equals its pose on the
table (up to the IK's error; :func:`evaluate_cycle` reports the jump, ``grasp_offset``).
A cycle succeeds when every segment ends in success and every move reaches its end without a
collision; each stage runs from where the last one ended, whatever happened there, and is
scored only on the cycles that reached it.

Example::

    from textile_mjx import cycle, cycle_results, load_policy
    policies = [load_policy(p) for p in ("runs/em_sac/a", "runs/seg2_em_sac/b",
                                         "runs/seg3_em_sac/c")]
    result = cycle.evaluate_cycle(policies, episodes=50)
    print(cycle_results.summary(result))
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import jax
import jax.numpy as jnp
import numpy as np

from textile_mjx._checks import positive_number
from textile_mjx.agents import evaluation
from textile_mjx.cycle_results import seed_summary
from textile_mjx.cycle_results import summarise as _summarise
from textile_mjx.ik import solve as ik

__all__ = [
    "CycleConfig",
    "CycleError",
    "evaluate_cycle",
    "run_cycle",
    "straight_move",
]


class CycleError(ValueError):
    """The policies or settings given to the cycle do not make one cycle."""


@dataclass(frozen=True)
class CycleConfig:
    """The scripted moves between the segments.

    Args:
        substep: TCP travel per IK step of a move [m] (each IK step is one ``control_dt``).
        release_height: the held spool's bottom above the platform where it is let go [m].
        end_tolerance: a move reaches its end when the TCP is within this of it [m].
    """

    substep: float = 0.01
    release_height: float = 0.002
    end_tolerance: float = 0.002

    def __post_init__(self):
        for name in ("substep", "release_height", "end_tolerance"):
            positive_number(name, getattr(self, name), CycleError)


def _substeps(distance: float, substep: float) -> int:
    return max(1, math.ceil(distance / substep - 1e-9))


def straight_move(env, q, end, spool_pos, substeps: int):
    """Move the TCP in a straight line from where it is at ``q`` to ``end``, tool down.

    ``substeps`` IK steps (each ``env.cfg.ik_steps`` QP iterations within Table 2's joint speeds
    over one ``control_dt``), the clearance of the env (``env.clearance_at``: the spool at
    ``spool_pos`` or held) after each. One configuration, jit-able; vmap for a batch.

    Returns:
        ``(q (substeps, 6), tcp (substeps, 3), d_min (substeps,), tilt (substeps,))`` after
        each IK step; ``q[-1]`` is where the move ends.
    """
    from textile_mjx.envs.reach import tool_tilt

    start = env.arm.body_poses(q)[2]
    home = jnp.asarray(env.cell.task.home_qpos, q.dtype)

    def body(qi, i):
        target = start + (end - start) * (i + 1) / substeps
        qi = ik.solve_to_target(env.arm.tcp_kinematics, env.ik_spec, qi, env._target(target),
                                home, horizon=env.cfg.control_dt, steps=env.cfg.ik_steps).q
        _, _, tcp, tcp_rot = env.arm.body_poses(qi)
        return qi, (qi, tcp, env.clearance_at(qi, spool_pos).d_min, tool_tilt(tcp_rot))

    _, out = jax.lax.scan(body, q, jnp.arange(substeps))
    return out


def _move_record(env, cfg: CycleConfig, end, out, spool) -> dict:
    qs, tcp, d_min, tilt = out
    reached = jnp.linalg.norm(tcp[-1] - end) <= cfg.end_tolerance
    upright = jnp.max(tilt) <= jnp.deg2rad(env.cfg.success_angle_deg)
    held = jnp.full(tcp.shape[:1], env.holding)
    return {"q": qs[-1], "d_min": jnp.min(d_min), "steps": tcp.shape[0], "tcp": tcp,
            "qs": qs, "held": held, "spool": jnp.broadcast_to(spool, tcp.shape),
            "ok": reached & upright & (jnp.min(d_min) > 0.0)}


def _grasp(envs, cfg: CycleConfig, q, b):
    """Align to B, down to the grasp, attach, lift: per episode (vmapped by the caller)."""
    env1, env2 = envs[0], envs[1]
    t = env1.cell.task
    spool = b - jnp.asarray(t.spool_to_B, jnp.float32)
    down = jnp.array([0.0, 0.0, t.grasp_depth], jnp.float32)
    reach = env1.cfg.success_tolerance
    align = _move_record(env1, cfg, b, straight_move(
        env1, q, b, spool, _substeps(reach, cfg.substep)), spool)
    descend = _move_record(env1, cfg, b - down, straight_move(
        env1, align["q"], b - down, spool, _substeps(t.grasp_depth, cfg.substep)), spool)
    held, _ = env2.held_spool_pose(descend["q"])
    lift = _move_record(env2, cfg, b, straight_move(
        env2, descend["q"], b, spool, _substeps(t.grasp_depth, cfg.substep)), spool)
    moves = (align, descend, lift)
    return lift["q"], _combine(moves), jnp.linalg.norm(held - spool)


def _place(envs, cfg: CycleConfig, q, c):
    """Align to C, down, release, up to C (the spool left on the platform)."""
    env2, env3 = envs[1], envs[2]
    t = env2.cell.task
    placed = c - jnp.asarray(t.spool_to_B, jnp.float32)
    drop = t.grasp_depth - cfg.release_height
    low = c - jnp.array([0.0, 0.0, drop], jnp.float32)
    reach = env2.cfg.success_tolerance
    align = _move_record(env2, cfg, c, straight_move(
        env2, q, c, placed, _substeps(reach, cfg.substep)), placed)
    descend = _move_record(env2, cfg, low, straight_move(
        env2, align["q"], low, placed, _substeps(drop, cfg.substep)), placed)
    retract = _move_record(env3, cfg, c, straight_move(
        env3, descend["q"], c, placed, _substeps(drop, cfg.substep)), placed)
    return retract["q"], _combine((align, descend, retract)), placed


def _combine(moves) -> dict:
    return {"ok": jnp.all(jnp.stack([m["ok"] for m in moves])),
            "d_min": jnp.min(jnp.stack([m["d_min"] for m in moves])),
            "steps": sum(m["steps"] for m in moves),
            **{k: jnp.concatenate([m[k] for m in moves]) for k in ("tcp", "qs", "held", "spool")}}


def _segment_record(raw: dict, held: bool) -> dict:
    alive = raw["alive"]
    valid = jnp.concatenate([jnp.ones_like(alive[:, :1]), alive], axis=1) > 0
    step_len = jnp.linalg.norm(raw["tcp"][:, 1:] - raw["tcp"][:, :-1], axis=-1)
    return {"ok": jnp.sum(raw["success"], axis=1) > 0,
            "collision": jnp.sum(raw["collision"], axis=1) > 0,
            "steps": jnp.sum(alive, axis=1),
            "d_min": jnp.min(jnp.where(valid, raw["d_min"], jnp.inf), axis=1),
            "path_length": jnp.sum(alive * step_len, axis=1),
            "f": jnp.stack([jnp.sum(raw[f"f{i}"], axis=1) for i in range(1, 5)], axis=-1),
            "q_end": raw["q"][:, -1], "tcp": raw["tcp"], "valid": valid, "qs": raw["q"],
            "held": jnp.full(valid.shape, held),
            "spool": jnp.broadcast_to(raw["spool_pos"][:, None], raw["tcp"].shape)}


def _stages(envs, policies, cfg: CycleConfig, b, c, key) -> dict:
    """Every stage of ``n`` cycles (traceable): ``policies`` are ``policy(obs, key)``."""
    k1, k2, k3 = jax.random.split(key, 3)
    seg1 = _segment_record(evaluation.rollout_steps(envs[0], policies[0], b, k1), False)
    q_g, grasp, offset = jax.vmap(lambda q, bb: _grasp(envs, cfg, q, bb))(seg1["q_end"], b)
    start2 = jax.vmap(envs[1].reset_from)(q_g, c, b)
    seg2 = _segment_record(evaluation.rollout_steps_from(envs[1], policies[1], start2, k2), True)
    q_p, place, placed = jax.vmap(lambda q, cc: _place(envs, cfg, q, cc))(seg2["q_end"], c)
    a = jnp.broadcast_to(jnp.asarray(envs[2].cell.task.A, jnp.float32), c.shape)
    start3 = jax.vmap(envs[2].reset_from)(q_p, a, placed)
    seg3 = _segment_record(evaluation.rollout_steps_from(envs[2], policies[2], start3, k3), False)
    return {"segment_1": seg1, "grasp": grasp, "segment_2": seg2, "place": place,
            "segment_3": seg3, "grasp_offset": offset}


def _check_envs(envs) -> tuple:
    if len(envs) != 3:
        raise CycleError(f"need 3 policies and envs (segments 1, 2, 3), got {len(envs)}")
    for i, env in enumerate(envs, start=1):
        if env.cfg.segment != i:
            raise CycleError(f"the env of segment {i} is a segment-{env.cfg.segment} env")
        if env.cfg.mode != "kinematic":
            raise CycleError(f"the segment-{i} env is in {env.cfg.mode} mode; the cycle "
                             "chains kinematic-mode segments")
    return tuple(envs)


def _points(envs, b, c):
    b, c = (np.asarray(x, np.float32) for x in (b, c))
    if b.ndim != 2 or b.shape[1] != 3 or c.shape != b.shape or len(b) < 1:
        raise CycleError(f"B and C must both have shape (n, 3), n >= 1; got {b.shape}, "
                         f"{c.shape}")
    for name, x, region in (("B", b, envs[0].episode_region), ("C", c, envs[1].episode_region)):
        if not np.all(np.isfinite(x)):
            raise CycleError(f"{name} is not finite")
        if not np.all(region.contains(x, tol=1e-6)):
            raise CycleError(f"every {name} must lie in its region ({region.lo} .. {region.hi})")
    return jnp.asarray(b), jnp.asarray(c)


def run_cycle(envs: Sequence, policies: Sequence, b, c, key: jax.Array | None = None,
              config: CycleConfig | None = None) -> dict:
    """Run one cycle per (B, C) pair with ``policies`` ``policy(obs, key) -> action`` on the
    ``envs`` of segments 1, 2 and 3 (compiled per call); returns as :func:`evaluate_cycle`."""
    envs = _check_envs(envs)
    if len(policies) != 3:
        raise CycleError(f"need 3 policies (segments 1, 2, 3), got {len(policies)}")
    cfg = CycleConfig() if config is None else config
    b, c = _points(envs, b, c)
    key = jax.random.PRNGKey(evaluation.EVAL_SEED + 2) if key is None else key
    out = jax.jit(lambda bb, cc, k: _stages(envs, policies, cfg, bb, cc, k))(b, c, key)
    return _summarise(jax.device_get(out), envs, np.asarray(b), np.asarray(c))


def evaluate_cycle(policies: Sequence, episodes: int = 50, config: CycleConfig | None = None,
                   seed: int = evaluation.EVAL_SEED,
                   seed_indices: Sequence[int] | None = None) -> dict:
    """Run ``episodes`` whole cycles with three loaded policies (segments 1, 2, 3).

    Args:
        policies: :class:`textile_mjx.train.LoadedPolicy` of segments 1, 2 and 3, in order
            (each runs on its own saved env).
        episodes: cycles; cycle i takes the i-th held-out B (Region 1) and C (Region 2),
            ``evaluation.held_out_targets`` of the segment-1 env (``seed``) and of the segment-2
            env (``seed + 1``: C drawn independently of B).
        config: the scripted moves (:class:`CycleConfig`).
        seed: the held-out positions' seed.
        seed_indices: which of the runs' seeds to chain (seed i of each run, from the loaded
            ``all_seeds``), compiled once and run on the same pairs; None: the loaded
            ``params``.

    Returns:
        A JSON-able dict: per stage the fraction of cycles that reached it and, of those, the
        fraction that passed it (``reached``, ``passed``) and the least clearance; per segment
        also the collisions, steps, path length and f1..f4 of the passed ones;
        ``cycle_success``, the complete cycles' mean time [s] (every env step and move step is
        one ``control_dt``) and ``grasp_offset`` (the spool's largest jump at the grasp [m]).
        With ``seed_indices``, that of the first seed (``seed_index``) and under ``seeds`` every
        seed's :func:`seed_summary`.
    """
    from textile_mjx import agents

    if not (isinstance(episodes, int) and not isinstance(episodes, bool) and episodes >= 1):
        raise CycleError(f"episodes must be an integer >= 1, got {episodes!r}")
    if len(policies) != 3:
        raise CycleError(f"need 3 policies (segments 1, 2, 3), got {len(policies)}")
    envs = _check_envs([p.env for p in policies])
    cfg = CycleConfig() if config is None else config
    b = evaluation.held_out_targets(envs[0], episodes, seed)
    c = evaluation.held_out_targets(envs[1], episodes, seed + 1)  # independent of B
    trainers = [agents.make_trainer(p.experiment.algorithm, p.env, p.experiment.agent)
                for p in policies]

    def run(params, bb, cc, key):
        pols = [t.make_policy(pp, deterministic=True)
                for t, pp in zip(trainers, params, strict=True)]
        return _stages(envs, pols, cfg, bb, cc, key)

    if seed_indices is None:
        params = [tuple(p.params for p in policies)]
    else:
        params = [tuple(_seed_params(p, i) for p in policies) for i in _indices(seed_indices)]
    run = jax.jit(run)
    # the paths and the native replay of the first seed only: the others give a summary line
    results = [_summarise(jax.device_get(run(pp, b, c, jax.random.PRNGKey(seed + 2))), envs,
                          np.asarray(b), np.asarray(c), detail=k == 0)
               for k, pp in enumerate(params)]
    result = results[0]
    result["policies"] = [p.experiment.name for p in policies]
    if seed_indices is not None:
        result["seed_index"] = int(seed_indices[0])
        result["seeds"] = [seed_summary(r, int(i))
                           for r, i in zip(results, seed_indices, strict=True)]
    return result


def _indices(seed_indices: Sequence[int]) -> list[int]:
    idx = list(seed_indices)
    if not idx or not all(isinstance(i, int | np.integer) and not isinstance(i, bool)
                          for i in idx):
        raise CycleError(f"seed_indices must be a non-empty list of integers, got "
                         f"{seed_indices!r}")
    if len(set(idx)) != len(idx):
        raise CycleError(f"seed_indices repeat a seed: {idx}")
    return idx


def _seed_params(policy, i: int):
    """Seed ``i``'s params of a loaded policy (its ``all_seeds``, stacked on axis 0)."""
    n = jax.tree_util.tree_leaves(policy.all_seeds)[0].shape[0]
    if not 0 <= i < n:
        raise CycleError(f"seed index {i} out of range: {policy.experiment.name} has {n} "
                         "seeds")
    return jax.tree_util.tree_map(lambda x: x[i], policy.all_seeds)


def over_the_top(env, height: float = 1.75):
    """A scripted ``policy(obs, key)`` for any segment: up to ``height`` [m], across to above
    the goal, down onto it (the TCP moves at the full step). A reference route for the
    cycle (and its tests), not a planner: it knows nothing of the obstacles."""
    positive_number("height", height, CycleError)
    i = 3 if env.cfg.variant == "base" else 9  # delta's place in the observation
    max_step = env.cfg.max_step

    def policy(obs, key):
        tcp, goal = obs[:3], obs[:3] + obs[i:i + 3]
        across = jnp.linalg.norm(goal[:2] - tcp[:2]) > 0.5 * max_step
        low = tcp[2] < height - 0.5 * max_step
        waypoint = jnp.where(across & low, tcp.at[2].set(height),
                             jnp.where(across, goal.at[2].set(height), goal))
        return (waypoint - tcp) / max_step

    return policy
