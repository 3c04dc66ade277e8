"""Robustness of a trained policy: noisy sensing and actuation, moved obstacles, new spools.

Each perturbation has one scalar level; level 0 is the nominal held-out evaluation.

* ``observation`` (sigma [m]): the policy sees the TCP and B each with independent Gaussian
  noise of that standard deviation per axis and step (a position sensor and a spool
  localiser); ``delta`` and the goal direction are rebuilt from the noisy pair, the joint
  angles (encoders) are exact. The env itself steps on the true state.
* ``actuation`` (sigma [m]): the TCP translation the env executes is the commanded one plus
  Gaussian noise of that standard deviation per axis (added to the action in units of
  ``max_step``); the IK then tracks the perturbed target.
* ``obstacles`` (d [m]): every obstacle matching :data:`DISPLACED` (the beams and the four
  obstacles; floor, pedestal, table and platform stay) is moved horizontally by d in a random
  direction, its own per draw; ``draws`` independent layouts, each on every held-out spool.
  The env's collision test and clearance see the moved boxes (the clearance model's centres).
* ``spool_region`` (m [m]): the spool placed outside Region 1, uniformly in Region 1 grown by m
  in x and y minus Region 1 itself (the training never saw these), keeping only positions
  whose spool ring clears every obstacle by 5 mm (``mj_geomDistance`` on the real geoms).

One compiled program serves every level and draw of a perturbation (levels, layouts and
targets are arguments). :func:`sweep` returns one record per (perturbation, level): success,
collision, time-out rates with Wilson 95% intervals, and the mean and lowest per-episode
minimum clearance to the obstacles.

Example (a run trained by ``make train``)::

    from textile_mjx import load_policy
    from textile_mjx.evaluate import robustness
    rows = robustness.sweep(load_policy("runs/em_sac/<id>"), episodes=50)
"""

from __future__ import annotations

import copy
import dataclasses
import fnmatch
from collections.abc import Mapping, Sequence

import jax
import jax.numpy as jnp
import mujoco
import numpy as np

from textile_mjx.agents import evaluation
from textile_mjx.envs.reach import observation
from textile_mjx.evaluate.base import EvaluationInputError
from textile_mjx.evaluate.metrics import wilson
from textile_mjx.evaluate.rollouts import _LOADED_FNS, _rollout_arrays

__all__ = ["DEFAULT_LEVELS", "DISPLACED", "PERTURBATIONS", "displaced_boxes", "displaced_model",
           "noisy_policy", "outside_targets", "perturbed_rollout", "sweep"]

#: obstacles that ``obstacles`` moves (fnmatch patterns on the clearance model's names)
DISPLACED = ("beam_*", "obstacle_*")
PERTURBATIONS = ("observation", "actuation", "obstacles", "spool_region")
DEFAULT_LEVELS: dict[str, tuple[float, ...]] = {
    "observation": (0.0, 0.002, 0.005, 0.01, 0.02),
    "actuation": (0.0, 0.002, 0.005, 0.01, 0.02),
    "obstacles": (0.0, 0.02, 0.035, 0.05),
    "spool_region": (0.0, 0.05, 0.10, 0.15),
}
SPOOL_CLEARANCE = 0.005  # [m] a new spool position's ring must clear every obstacle by this


def _obs_parts(env, obs):
    """``(tcp, theta, delta, done)`` of an observation (theta None for the base variant)."""
    if env.cfg.variant == "base":
        return obs[:3], None, obs[3:6], obs[6]
    return obs[:3], obs[3:9], obs[9:12], obs[12]


def noisy_policy(env, policy, obs_sigma, act_sigma):
    """``policy(obs, key)`` seen through sensing noise and executed with actuation noise
    (standard deviations [m], traced values: one compile for every level)."""
    variant, scale = env.cfg.variant, env.cfg.goal_direction_scale

    def act(obs, key):
        k_tcp, k_b, k_act, k_pol = jax.random.split(key, 4)
        tcp, theta, delta, done = _obs_parts(env, obs)
        b = tcp + delta
        tcp_seen = tcp + obs_sigma * jax.random.normal(k_tcp, (3,))
        b_seen = b + obs_sigma * jax.random.normal(k_b, (3,))
        seen = observation(variant, tcp_seen, theta, b_seen - tcp_seen, done, scale)
        a = policy(jnp.where(obs_sigma > 0, seen, obs), k_pol)  # level 0: the very obs
        return a + (act_sigma / env.cfg.max_step) * jax.random.normal(k_act, (3,))

    return act


def displaced_model(cm, offsets):
    """The clearance model with the boxes of :data:`DISPLACED` moved by ``offsets``
    ``(n_displaced, 3)`` [m] (in :func:`displaced_boxes` order; traceable)."""
    idx = displaced_boxes(cm)
    centre = jnp.asarray(cm.box_center).at[jnp.asarray(idx)].add(offsets)
    return dataclasses.replace(cm, box_center=centre)


def displaced_boxes(cm) -> np.ndarray:
    """Indices into the clearance model's boxes of the obstacles :data:`DISPLACED` moves."""
    box_obstacle = np.asarray(cm.box_obstacle)
    names = [cm.obstacle_names[int(o)] for o in box_obstacle]
    return np.array([i for i, name in enumerate(names)
                     if any(fnmatch.fnmatch(name, p) for p in DISPLACED)], dtype=int)


def _layouts(cm, d: float, draws: int, rng: np.random.Generator) -> np.ndarray:
    """``(draws, n_displaced, 3)`` horizontal offsets of length ``d`` in random directions."""
    n = len(displaced_boxes(cm))
    phi = rng.uniform(0.0, 2 * np.pi, (draws, n))
    return np.stack([d * np.cos(phi), d * np.sin(phi), np.zeros_like(phi)], -1)


def outside_targets(env, margin: float, n: int, seed: int = 0) -> np.ndarray:
    """``n`` B positions (n, 3) uniform in Region 1 grown by ``margin`` [m] in x and y, outside
    Region 1, with the spool still standing wholly on what holds it in Region 1 (the table top)
    and its ring clearing every other obstacle by ``SPOOL_CLEARANCE`` (native MuJoCo)."""
    cell = env.cell
    lo, hi = np.asarray(cell.task.region_1.lo), np.asarray(cell.task.region_1.hi)
    grow = np.array([margin, margin, 0.0])
    rng = np.random.default_rng(seed)
    model, data = cell.model, mujoco.MjData(cell.model)
    spool_geoms = [int(g) for g in cell.ids.spool_geoms]
    others = [int(g) for g in cell.ids.env_geoms if int(g) not in set(spool_geoms)]
    r_out = float(env.clearance_model.spool_dims[1])

    def gaps(b):
        data.mocap_pos[cell.ids.spool_mocap] = b - np.asarray(cell.task.spool_to_B)
        mujoco.mj_kinematics(model, data)
        return np.array([min(mujoco.mj_geomDistance(model, data, s, g, 1.0, None)
                             for s in spool_geoms) for g in others])

    support = np.flatnonzero(gaps((lo + hi) / 2) <= 1e-4)  # what the spool stands on

    def on_support(b):
        spool = b - np.asarray(cell.task.spool_to_B)
        for j in support:
            g = others[j]
            local = data.geom_xmat[g].reshape(3, 3).T @ (spool - data.geom_xpos[g])
            if np.any(np.abs(local[:2]) > model.geom_size[g][:2] - r_out):
                return False
        return True

    out: list[np.ndarray] = []
    for _ in range(200 * n):
        if len(out) == n:
            break
        b = rng.uniform(lo - grow, hi + grow)
        if np.all((b[:2] >= lo[:2]) & (b[:2] <= hi[:2])):
            continue
        rest = np.delete(gaps(b), support)
        if on_support(b) and np.all(rest >= SPOOL_CLEARANCE):
            out.append(b)
    if len(out) < n:
        raise EvaluationInputError(f"only {len(out)} of {n} spool positions found outside "
                                   f"Region 1 within margin {margin} m")
    return np.array(out)


def _rollout_fn(policy):
    """``jit((params, targets, key, obs_sigma, act_sigma, offsets) -> per-episode arrays)``,
    compiled once per (env, experiment), cached beside the evaluator's rollout programs."""
    from textile_mjx import agents

    env, exp = policy.env, policy.experiment
    per_env = _LOADED_FNS.setdefault(env, {})
    cache_key = ("robustness", exp.algorithm, repr(exp.agent))
    if cache_key in per_env:
        return per_env[cache_key]
    trainer = agents.make_trainer(exp.algorithm, env, exp.agent)
    cm0 = env.clearance_model

    def run(params, targets, key, obs_sigma, act_sigma, offsets):
        moved = copy.copy(env)  # the same env with its obstacles moved (traced box centres)
        moved.clearance_model = displaced_model(cm0, offsets)
        pol = noisy_policy(moved, trainer.make_policy(params, deterministic=True),
                           obs_sigma, act_sigma)
        raw = _rollout_arrays(moved, pol, targets, key)  # d_obstacles: the moved boxes
        alive = jnp.concatenate([jnp.ones_like(raw["alive"][:, :1]), raw["alive"]], 1)
        return {"success": jnp.sum(raw["success"], 1) > 0,
                "collision": jnp.sum(raw["collision"], 1) > 0,
                "at_limit": jnp.sum(raw["at_limit"], 1) > 0,
                "steps": jnp.sum(raw["alive"], 1),
                "min_clearance": jnp.min(jnp.where(alive > 0, raw["d_obstacles"], jnp.inf), 1)}

    per_env[cache_key] = jax.jit(run)
    return per_env[cache_key]


def perturbed_rollout(policy, targets, obs_sigma: float = 0.0, act_sigma: float = 0.0,
                      offsets=None, key: jax.Array | None = None) -> dict[str, np.ndarray]:
    """Per-episode outcome of ``policy`` (a LoadedPolicy) on ``targets`` (N, 3) under one
    perturbation setting: ``success``, ``collision``, ``at_limit`` (N,) bool, ``steps`` (N,),
    ``min_clearance`` (N,) [m] to the obstacles (without ``CLEARANCE_EXCLUDE``, the moved
    ones where moved). ``offsets`` (n_displaced, 3) [m] moves :data:`DISPLACED`; ``key``
    defaults to the evaluator's (:func:`textile_mjx.evaluate.rollout`), so that all zero
    gives exactly its episodes."""
    cm = policy.env.clearance_model
    n_moved = len(displaced_boxes(cm))
    offsets = np.zeros((n_moved, 3)) if offsets is None else np.asarray(offsets)
    if offsets.shape != (n_moved, 3):
        raise EvaluationInputError(f"offsets must have shape ({n_moved}, 3), got {offsets.shape}")
    key = jax.random.PRNGKey(evaluation.EVAL_SEED + 1) if key is None else key
    out = _rollout_fn(policy)(policy.params, jnp.asarray(targets, jnp.float32), key,
                              jnp.float32(obs_sigma), jnp.float32(act_sigma),
                              jnp.asarray(offsets, jnp.float32))
    return {k: np.asarray(v) for k, v in jax.device_get(out).items()}


def sweep(policy, episodes: int = 50, levels: Mapping[str, Sequence[float]] | None = None,
          draws: int = 4, seed: int = 0) -> list[dict]:
    """Every perturbation at every level for a :class:`~textile_mjx.train.LoadedPolicy`.

    Args:
        policy: a saved policy (``textile_mjx.load_policy``).
        episodes: held-out spools per level (the evaluator's set, ``held_out_targets``).
        levels: ``{perturbation: levels}``, default :data:`DEFAULT_LEVELS`; names from
            :data:`PERTURBATIONS`.
        draws: obstacle layouts per ``obstacles`` level (each on all ``episodes`` spools).
        seed: noise, layouts and new spool positions.

    Returns:
        Records ``{"perturbation", "level", "episodes", "success", "success_ci95",
        "collision", "collision_ci95", "timeout", "min_clearance_mean", "min_clearance_min"}``.
    """
    levels = dict(DEFAULT_LEVELS if levels is None else levels)
    unknown = sorted(set(levels) - set(PERTURBATIONS))
    if unknown:
        raise EvaluationInputError(f"unknown perturbations {unknown}; valid: {PERTURBATIONS}")
    if episodes <= 0 or draws <= 0:
        raise EvaluationInputError("need episodes > 0 and draws > 0")
    for name, vals in levels.items():
        if any(not np.isfinite(v) or v < 0 for v in vals):
            raise EvaluationInputError(f"{name} levels must be finite and >= 0, got {vals}")
    env = policy.env
    if env.cfg.segment != 1:
        raise EvaluationInputError(f"the robustness suite perturbs segment 1 (A -> B); "
                                   f"{policy.experiment.name} is a segment-{env.cfg.segment} "
                                   "policy")
    cm = env.clearance_model
    held_out = np.asarray(evaluation.held_out_targets(env, episodes))
    rng = np.random.default_rng(seed)
    key = jax.random.fold_in(jax.random.PRNGKey(evaluation.EVAL_SEED + 1), seed)
    records = []
    for name, vals in levels.items():
        for level in vals:
            targets, layouts = held_out, [None]
            if name == "spool_region" and level > 0:
                targets = outside_targets(env, level, episodes, seed)
            if name == "obstacles" and level > 0:
                layouts = list(_layouts(cm, level, draws, rng))
            outs = [perturbed_rollout(policy, targets,
                                      level if name == "observation" else 0.0,
                                      level if name == "actuation" else 0.0, off, key)
                    for off in layouts]
            records.append(_record(name, level,
                                   {f: np.concatenate([o[f] for o in outs]) for f in outs[0]}))
    return records


def _record(name: str, level: float, out: dict) -> dict:
    n = len(out["success"])
    s, c = float(np.sum(out["success"])), float(np.sum(out["collision"]))
    t = float(np.sum(~(out["success"] | out["collision"] | out["at_limit"])))
    d = np.asarray(out["min_clearance"], float)
    return {"perturbation": name, "level": float(level), "episodes": n,
            "success": s / n, "success_ci95": wilson(s, n),
            "collision": c / n, "collision_ci95": wilson(c, n), "timeout": t / n,
            "min_clearance_mean": float(np.mean(d)), "min_clearance_min": float(np.min(d))}


SCHEMA = 1


def sweep_runs(run_dirs: Sequence, episodes: int = 50, levels=None, draws: int = 4,
               seed_indices: Sequence[int] = (0,), seed: int = 0, log=print) -> dict:
    """:func:`sweep` for the saved policies (``seed_indices``) of each run in ``run_dirs``:
    the contents of ``robustness.json`` (schema :data:`SCHEMA`)."""
    import time

    from textile_mjx.train import load_policy

    out = {"schema": SCHEMA, "episodes": episodes, "draws": draws, "seed": seed,
           "levels": {k: list(v) for k, v in dict(DEFAULT_LEVELS if levels is None
                                                   else levels).items()},
           "displaced": list(DISPLACED), "policies": []}
    for run in run_dirs:
        for i in seed_indices:
            t0 = time.perf_counter()
            policy = load_policy(run, seed_index=i)
            records = sweep(policy, episodes, levels, draws, seed)
            out["policies"].append({"run": str(run), "experiment": policy.experiment.name,
                                    "seed_index": i, "records": records,
                                    "seconds": round(time.perf_counter() - t0, 1)})
            log(f"{run} seed {i}: {len(records)} settings in {time.perf_counter() - t0:.0f} s")
    return out
