"""Native-MuJoCo replay of joint paths: densified contact checks and clearance comparison."""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Sequence
from typing import NamedTuple

import mujoco
import numpy as np

from textile_mjx import collision, layouts, native
from textile_mjx.collision.spool_ring import held_spool_capsules
from textile_mjx.evaluate.base import (
    CLEARANCE_EXCLUDE,
    DEFAULT_RESOLUTION,
    EvaluationInputError,
    _number,
)
from textile_mjx.evaluate.rollouts import Rollouts
from textile_mjx.scene import Scene


class NativeReplay(NamedTuple):
    """Native-MuJoCo replay of one joint path (see :func:`native_replay`)."""

    collision: bool  # a penetrating arm-environment contact somewhere along the path
    configs: int  # configurations checked
    first_step: float | None  # where the first contact is, in steps (k + fraction); None: none
    contacts: tuple  # native.Contact at the first colliding configuration


def native_replay(cell: Scene, q_path, spool_pos=None, resolution: float = DEFAULT_RESOLUTION,
                  data: mujoco.MjData | None = None) -> NativeReplay:
    """Replay a joint path in native MuJoCo, densified in joint space, and look for contacts.

    Every step ``q_k -> q_{k+1}`` is cut into ``ceil(max_j |dq_j| / resolution)`` equal parts
    (linear interpolation in joint space, the motion the exported trajectory commands); every
    configuration, the first included, is checked with :func:`textile_mjx.native.arm_contacts`
    (penetrating contacts, signed distance < 0).

    Args:
        cell: the loaded scene. q_path: ``(n, 6)`` joint angles [rad].
        spool_pos: ``(3,)`` spool body origin [m]; default: the model's.
        resolution: largest joint motion between checked configurations [rad], > 0.
        data: an ``MjData`` of ``cell.model`` to reuse (default: a fresh one).

    Returns:
        :class:`NativeReplay`; ``first_step = k + j / parts`` locates the first contact.
    """
    q_path = np.asarray(q_path, dtype=float)
    if q_path.ndim != 2 or q_path.shape[1] != 6 or q_path.shape[0] < 1:
        raise EvaluationInputError(f"q_path must have shape (n, 6), got {q_path.shape}")
    if not resolution > 0:
        raise EvaluationInputError(f"resolution must be > 0 rad, got {resolution!r}")
    data = mujoco.MjData(cell.model) if data is None else data
    if spool_pos is None:
        spool_pos = cell.model.body_pos[cell.ids.spool_body]
    spool_pos = np.asarray(spool_pos, dtype=float)
    configs = 1
    found = native.arm_contacts(cell, q_path[0], spool_pos, data=data)
    if found:
        return NativeReplay(True, configs, 0.0, tuple(found))
    for k in range(len(q_path) - 1):
        a, b = q_path[k], q_path[k + 1]
        parts = max(1, math.ceil(float(np.max(np.abs(b - a))) / resolution))
        for j in range(1, parts + 1):
            configs += 1
            found = native.arm_contacts(cell, a + (b - a) * (j / parts), spool_pos, data=data)
            if found:
                return NativeReplay(True, configs, k + j / parts, tuple(found))
    return NativeReplay(False, configs, None, ())


def native_clearance(cell: Scene, q, spool_pos=None, data: mujoco.MjData | None = None,
                     distmax: float = 10.0, geoms: Sequence[int] | None = None,
                     held: bool = False) -> float:
    """MuJoCo's minimum signed distance [m] between the arm's collision capsules and the cell.

    ``mujoco.mj_geomDistance`` over every pair of ``cell.ids.arm_collision_geoms`` and
    ``geoms`` (default ``cell.ids.env_geoms``, every geom the arm can touch) at ``q`` (6,) [rad]
    with the spool at ``spool_pos`` (3,) [m]; distances beyond ``distmax`` read as ``distmax``.
    ``held``: the spool held at the gripper's ``grasp`` site instead (``spool_pos`` ignored),
    its ring geoms colliding with ``geoms`` as the arm's do (not with the ring itself) and with
    the arm's capsules that move relative to the gripper (with ``geoms`` left at its default;
    :func:`textile_mjx.collision.spool_ring.held_spool_capsules`).
    The native counterpart of :func:`textile_mjx.collision.clearance`'s ``d_min`` (held:
    :func:`textile_mjx.collision.held.clearance_holding`'s).
    """
    model, ids = cell.model, cell.ids
    data = mujoco.MjData(model) if data is None else data
    data.qpos[ids.arm_qpos] = np.asarray(q, dtype=float)
    if spool_pos is not None:
        data.mocap_pos[ids.spool_mocap] = np.asarray(spool_pos, dtype=float)
        data.mocap_quat[ids.spool_mocap] = (1.0, 0.0, 0.0, 0.0)
    mujoco.mj_kinematics(model, data)
    targets = list(ids.env_geoms if geoms is None else geoms)
    pairs = []  # (source, target) beyond the arm's capsules against the targets
    if held:
        data.mocap_pos[ids.spool_mocap] = data.site_xpos[ids.grasp_site]
        mujoco.mju_mat2Quat(data.mocap_quat[ids.spool_mocap], data.site_xmat[ids.grasp_site])
        mujoco.mj_kinematics(model, data)
        ring = set(ids.spool_geoms.tolist())
        targets = [g for g in targets if int(g) not in ring]
        links = list(held_spool_capsules(cell)) if geoms is None else []
        pairs = [(s, g) for s in ids.spool_geoms for g in [*targets, *links]]
    pairs += [(a, g) for a in ids.arm_collision_geoms for g in targets]
    return float(min(mujoco.mj_geomDistance(model, data, int(g1), int(g2), distmax, None)
                     for g1, g2 in pairs))


def _obstacle_geoms(cm) -> list[int]:
    """MuJoCo geoms of the clearance model's obstacles not in ``CLEARANCE_EXCLUDE``."""
    return [g for name, gs in zip(cm.obstacle_names, cm.obstacle_geoms, strict=True)
            if name not in CLEARANCE_EXCLUDE for g in gs]


def with_layout(cell: Scene, layout: layouts.Layout) -> Scene:
    """``cell`` with its native model's ``obstacle_*`` geoms placed as ``layout``'s boxes (one
    layout): :func:`textile_mjx.layouts.mujoco_model` on the cell's clearance model."""
    key = id(cell)
    if key not in _MODELS or _MODELS[key][0] is not cell:
        _MODELS[key] = (cell, collision.build(cell))
    return dataclasses.replace(cell, model=layouts.mujoco_model(cell.model, _MODELS[key][1],
                                                                layout))


#: the clearance model of each cell replayed with layouts, built once per process
_MODELS: dict = {}


def _native_episode(cell, ep: dict, ro: Rollouts, i: int, resolution: float, tol: float,
                    data, seed_index: int,
                    obstacle_geoms: Sequence[int] = ()) -> tuple[dict, list[dict]]:
    """Native replay and clearance of episode ``i``: its ``native`` record and disagreements.

    The clearance is compared at the JAX minimum of ``d_min`` (every geom) and, with
    ``obstacle_geoms``, at the JAX minimum of ``d_obstacles`` (those geoms only).
    """
    q, _ = ro.path(i)
    spool = ro.spool_pos[i]
    if ro.layout is not None:  # the episode's own boxes, in a copy of the model
        cell = with_layout(cell, layouts.Layout(*(a[i] for a in ro.layout)))
        data = mujoco.MjData(cell.model)
    rep = native_replay(cell, q, spool, resolution, data)
    n = int(ro.steps[i]) + 1
    d_jax = ro.d_min[i, :n]
    k = int(np.argmin(d_jax))
    d_native = native_clearance(cell, q[k], spool, data)
    record = {"collision": rep.collision, "configs": rep.configs,
              "first_step": None if rep.first_step is None else float(rep.first_step),
              "contacts": [[c.arm_geom, c.env_geom, _number(c.dist)] for c in rep.contacts],
              "clearance_step": k, "min_clearance": _number(d_native)}
    where = {"seed_index": seed_index, "episode": i}
    out = []
    checks = [("all", k, float(d_jax[k]), d_native)]
    if len(obstacle_geoms):
        d_obst = ro.d_obstacles[i, :n]
        k_o = int(np.argmin(d_obst))
        d_native_o = native_clearance(cell, q[k_o], spool, data, geoms=obstacle_geoms)
        record.update(obstacle_step=k_o, min_clearance_obstacles=_number(d_native_o))
        checks.append(("obstacles", k_o, float(d_obst[k_o]), d_native_o))
    if rep.collision != ep["collision"]:
        if rep.collision:  # native only: where, and what the JAX model says at that step
            step = min(math.ceil(rep.first_step), n - 1)
            depth = min(c.dist for c in rep.contacts)
            out.append({**where, "kind": "collision_flag", "jax_collision": False,
                        "native_collision": True, "first_step": float(rep.first_step),
                        "between_steps": not float(rep.first_step).is_integer(),
                        "contacts": record["contacts"], "jax_d_min": _number(d_jax[step]),
                        "native_depth": _number(depth), "within_tol": bool(-depth <= tol)})
        else:  # JAX only: its penetration at the last configuration
            out.append({**where, "kind": "collision_flag", "jax_collision": True,
                        "native_collision": False, "first_step": None, "between_steps": False,
                        "contacts": [], "jax_d_min": _number(d_jax[-1]),
                        "native_d_min": _number(native_clearance(cell, q[-1], spool, data)),
                        "within_tol": bool(-d_jax[-1] <= tol)})
    for which, step, d_j, d_n in checks:
        if abs(d_n - d_j) > tol:
            out.append({**where, "kind": "clearance", "which": which, "step": step,
                        "jax_d_min": _number(d_j), "native_d_min": _number(d_n),
                        "difference": _number(d_j - d_n)})
    return record, out


