"""Deterministic rollouts of a policy on held-out targets, one jitted ``lax.scan``."""

from __future__ import annotations

import weakref
from collections.abc import Callable
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from textile_mjx.agents import evaluation
from textile_mjx.evaluate.base import CLEARANCE_EXCLUDE, EvaluationInputError, NonFiniteError


class Rollouts(NamedTuple):
    """One deterministic episode per target (numpy arrays; ``T = env.cfg.episode_length``).

    Configuration index 0 is the reset state, index t the state after step t; after an
    episode's last step its arrays repeat the last state (``valid`` is False there).
    """

    targets: np.ndarray  # (N, 3) B [m]
    spool_pos: np.ndarray  # (N, 3) spool body origin [m]
    q: np.ndarray  # (N, T+1, 6) joint angles [rad]
    tcp: np.ndarray  # (N, T+1, 3) TCP [m]
    d_min: np.ndarray  # (N, T+1) clearance of each configuration [m]
    d_obstacles: np.ndarray  # (N, T+1) the clearance without CLEARANCE_EXCLUDE [m]
    closest: np.ndarray  # (N, T+1) int index (clearance model) of the obstacle giving d_obstacles
    tilt: np.ndarray  # (N, T+1) tool tilt from vertical-down [rad]
    valid: np.ndarray  # (N, T+1) bool, True for real configurations (a prefix)
    steps: np.ndarray  # (N,) int steps taken
    success: np.ndarray  # (N,) bool ended at B
    collision: np.ndarray  # (N,) bool ended in a collision (JAX clearance < 0)
    at_limit: np.ndarray  # (N,) bool ended at a joint limit
    reward: np.ndarray  # (N, T) per-step reward (0 after the end)
    stability: np.ndarray  # (N, T) per-step S, Eq. 12 (0 after the end)
    bad_action: np.ndarray  # (N, T) 1 where the action was non-finite (zeroed by the env)
    increments: np.ndarray  # (N, T, 4) the env's per-step increments of f1..f4 (Eqs 14-21)
    # the table's boxes of each episode (a Layout of (N, K, ...) arrays) where the env draws
    # layouts, else None
    layout: object = None

    @property
    def timeout(self) -> np.ndarray:
        """(N,) bool: the episode reached the time limit without another ending."""
        return ~(self.success | self.collision | self.at_limit)

    def path(self, i: int) -> tuple[np.ndarray, np.ndarray]:
        """Joint path (steps+1, 6) [rad] and TCP path (steps+1, 3) [m] of episode ``i``."""
        n = int(self.steps[i]) + 1
        return self.q[i, :n], self.tcp[i, :n]


def _to_rollouts(raw: dict, targets) -> Rollouts:
    raw = jax.device_get(raw)
    alive = np.asarray(raw["alive"]) > 0
    valid = np.concatenate([np.ones((alive.shape[0], 1), bool), alive], axis=1)

    def ended(name):
        return np.asarray(raw[name]).sum(axis=1) > 0

    inc = np.stack([np.asarray(raw[f"f{i}"]) for i in range(1, 5)], axis=-1)
    for name in ("q", "tcp", "d_min", "d_obstacles", "reward", "stability"):
        arr = np.asarray(raw[name])
        bad = ~np.all(np.isfinite(arr), axis=tuple(range(1, arr.ndim)))
        if bad.any():
            raise NonFiniteError(f"the rollout's {name} is not finite in episode(s) "
                                 f"{np.flatnonzero(bad).tolist()}")
    return Rollouts(np.asarray(targets), np.asarray(raw["spool_pos"]), np.asarray(raw["q"]),
                    np.asarray(raw["tcp"]), np.asarray(raw["d_min"]),
                    np.asarray(raw["d_obstacles"]), np.asarray(raw["closest"]),
                    np.asarray(raw["tilt"]),
                    valid, alive.sum(axis=1).astype(int), ended("success"), ended("collision"),
                    ended("at_limit"), np.asarray(raw["reward"]), np.asarray(raw["stability"]),
                    np.asarray(raw["bad_action"]), inc,
                    jax.tree.map(np.asarray, raw["layout"]) if "layout" in raw else None)


def _check_targets(targets) -> jax.Array:
    targets = jnp.asarray(targets, jnp.float32)
    if targets.ndim != 2 or targets.shape[1] != 3 or targets.shape[0] < 1:
        raise EvaluationInputError(f"targets must have shape (N, 3), N >= 1, got {targets.shape}")
    return targets


def _default_key() -> jax.Array:
    return jax.random.PRNGKey(evaluation.EVAL_SEED + 1)


_LOADED_FNS: weakref.WeakKeyDictionary = weakref.WeakKeyDictionary()


def _obstacle_clearance(env, q, spool_pos, layout=None):
    """Clearance without ``CLEARANCE_EXCLUDE`` [m] and its obstacle index, per configuration.

    ``q`` (N, T+1, 6) [rad], ``spool_pos`` (N, 3) [m], ``layout`` each episode's table boxes
    (a batched Layout, or None: the cell's) -> two (N, T+1) arrays.
    """
    cm = env.clearance_model
    keep = jnp.asarray([name not in CLEARANCE_EXCLUDE for name in cm.obstacle_names])

    def one(qi, spool, lay):
        per = jnp.where(keep, env.clearance_at(qi, spool, lay).per_obstacle, jnp.inf)
        return jnp.min(per), jnp.argmin(per)

    return jax.vmap(jax.vmap(one, in_axes=(0, None, None)))(q, spool_pos, layout)


def _rollout_arrays(env, policy, targets, key) -> dict:
    """:func:`textile_mjx.agents.evaluation.rollout_steps` plus ``d_obstacles`` and ``closest``."""
    raw = evaluation.rollout_steps(env, policy, targets, key)
    raw["d_obstacles"], raw["closest"] = _obstacle_clearance(env, raw["q"], raw["spool_pos"],
                                                             raw.get("layout"))
    return raw


def _loaded_rollout_fn(env, experiment) -> Callable:
    """``jit((params, targets, key) -> rollout_steps)`` for a saved policy of ``experiment``.

    The policy parameters are an argument, not constants, so one compiled program serves every
    seed of a run (and, through JAX's compilation cache, every run of the same experiment).
    """
    from textile_mjx import agents

    per_env = _LOADED_FNS.setdefault(env, {})
    cache_key = (experiment.algorithm, repr(experiment.agent))  # the config holds dicts
    if cache_key not in per_env:
        trainer = agents.make_trainer(experiment.algorithm, env, experiment.agent)

        def run(params, targets, key):
            policy = trainer.make_policy(params, deterministic=True)
            return _rollout_arrays(env, policy, targets, key)

        per_env[cache_key] = jax.jit(run)
    return per_env[cache_key]


def rollout(env, policy: Callable, targets, key: jax.Array | None = None) -> Rollouts:
    """Roll ``policy`` out once per target, deterministically, in one jitted ``lax.scan``.

    Args:
        env: a reach env (:mod:`textile_mjx.envs`).
        policy: a :class:`textile_mjx.train.LoadedPolicy` (its parameters go in as an argument
            of a program compiled once per env and experiment), or ``policy(obs, key) ->
            action`` (e.g. a trainer's ``make_policy(params, deterministic=True)``; compiled
            per call).
        targets: ``(N, 3)`` spool positions B [m] (e.g. ``evaluation.held_out_targets(env, N)``).
        key: PRNG key of the start perturbations around A; default ``PRNGKey(EVAL_SEED + 1)``.

    Returns:
        :class:`Rollouts`.
    """
    from textile_mjx.train import LoadedPolicy

    targets = _check_targets(targets)
    key = _default_key() if key is None else key
    if isinstance(policy, LoadedPolicy):
        raw = _loaded_rollout_fn(env, policy.experiment)(policy.params, targets, key)
    else:
        raw = jax.jit(lambda t, k: _rollout_arrays(env, policy, t, k))(targets, key)
    return _to_rollouts(raw, targets)




def rollout_actions(env, actions, targets, key: jax.Array | None = None) -> Rollouts:
    """Execute open-loop plans in the env: :func:`rollout` with ``actions`` ``(N, H, 3)`` in
    place of a policy (step t of episode i takes ``actions[i, t]``, a zero action after ``H``;
    :func:`textile_mjx.agents.evaluation.actions_steps`). The same ``key`` gives the same start
    states as :func:`rollout`, so a plan and a policy are scored on identical episodes."""
    targets = _check_targets(targets)
    actions = jnp.asarray(actions, jnp.float32)
    if actions.ndim != 3 or actions.shape[0] != targets.shape[0] or actions.shape[2] != 3:
        raise EvaluationInputError(
            f"actions must have shape ({targets.shape[0]}, H, 3), got {actions.shape}")
    key = _default_key() if key is None else key
    raw = _actions_fn(env)(actions, targets, key)
    return _to_rollouts(raw, targets)


def _actions_fn(env) -> Callable:
    per_env = _LOADED_FNS.setdefault(env, {})
    if "actions" not in per_env:
        def run(actions, targets, key):
            raw = evaluation.actions_steps(env, actions, targets, key)
            raw["d_obstacles"], raw["closest"] = _obstacle_clearance(
                env, raw["q"], raw["spool_pos"], raw.get("layout"))
            return raw

        per_env["actions"] = jax.jit(run)
    return per_env["actions"]
