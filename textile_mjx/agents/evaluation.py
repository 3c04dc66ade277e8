"""Held-out evaluation of a trainer's policy: fixed episode points from their own seed, and
deterministic rollouts of whole episodes in one ``lax.scan`` (the training loop's periodic
evaluation, :mod:`textile_mjx.evaluate`, the baselines and the cycle all roll out through these).
"""

from __future__ import annotations

from collections.abc import Callable

import jax
import jax.numpy as jnp

__all__ = ["EVAL_SEED", "VALIDATION_SEED", "actions_steps", "episode_keys", "episode_starts",
           "evaluate", "held_out_targets", "rollout_steps", "rollout_steps_from",
           "validation_targets"]

#: Seed of the held-out evaluation set (training resets draw from the trainer's own key stream).
EVAL_SEED = 20240607
#: Seed of the validation set: the spools on which a ``run.keep_best`` run picks its policy,
#: drawn apart from the held-out ones, which then judge the picked policy only.
VALIDATION_SEED = 19700101


def episode_keys(key: jax.Array, n: int) -> jax.Array:
    """``n`` keys, the i-th ``fold_in(key, i)``: the first ``k`` are the same for every
    ``n >= k`` (``jax.random.split(key, n)`` changes them all with ``n``)."""
    return jax.vmap(lambda i: jax.random.fold_in(key, i))(jnp.arange(n))


def held_out_targets(env, n: int, seed: int = EVAL_SEED) -> jax.Array:
    """``n`` fixed episode points (B in Region 1; C in Region 2 for segments 2 and 3, the env's
    ``episode_region``) from their own seed (never a training draw).

    Nested: the first ``k`` of ``n`` are the ``k`` positions, so an evaluation on fewer
    episodes (during training) is a prefix of one on more (``textile_mjx eval``)."""
    region = getattr(env, "episode_region", env.cell.task.region_1)
    return jax.vmap(region.uniform)(episode_keys(jax.random.PRNGKey(seed), n))


def validation_targets(env, n: int) -> jax.Array:
    """``n`` validation episode points: :func:`held_out_targets` from ``VALIDATION_SEED``
    (the same region, an independent draw; nested like the held-out set)."""
    return held_out_targets(env, n, VALIDATION_SEED)


def rollout_steps(env, policy: Callable, targets: jax.Array,
                  key: jax.Array) -> dict[str, jax.Array]:
    """Run one episode per target with ``policy(obs, key) -> action`` (deterministic policies
    ignore the key), each to its end or the time limit, all in one ``lax.scan``; every step kept.

    Args:
        env: a reach env (``reset_at``, ``step``). policy: ``policy(obs, key) -> action``.
        targets: ``(n, 3)`` B positions [m]. key: PRNG key (start perturbations, policy noise).

    Returns:
        A dict of arrays, episode axis first, ``T = env.cfg.episode_length``. Per configuration
        (index 0 after the reset, index t after step t; frozen at the last real state once the
        episode has ended): ``q`` (n, T+1, 6) joint angles [rad], ``tcp`` (n, T+1, 3) [m],
        ``d_min`` (n, T+1) clearance [m], ``tilt`` (n, T+1) tool tilt [rad]. Per step:
        ``alive`` (n, T) 1 where step t+1 was taken (the episode had not ended before it), and
        the env's step metrics, 0 where not alive: ``reward``, ``success``, ``collision``,
        ``at_limit``, ``stability`` (S, Eq. 12), ``joint_speed`` (max over joints [rad/s]),
        ``bad_action`` (1 where the action was non-finite and zeroed), ``f1``..``f4`` (the
        step's increments of Eqs 14-21). Per episode: ``spool_pos``
        (n, 3) [m], and with layouts ``layout`` (a batched :class:`textile_mjx.layouts.Layout`,
        the env's ``evaluation_layouts(targets)``).
    """
    return _episodes(env, _policy_act(policy, targets.shape[0]), targets, key)


def rollout_steps_from(env, policy: Callable, state, key: jax.Array) -> dict[str, jax.Array]:
    """:func:`rollout_steps` from given start states: ``state`` a batched env ``State`` (e.g.
    ``jax.vmap(env.reset_from)(...)``, the next segment of a chained cycle) instead of
    ``reset_at`` on targets; ``key`` drives the policy only."""
    return _scan_episodes(env, _policy_act(policy, state.obs.shape[0]), state, key)


def _policy_act(policy: Callable, n: int) -> Callable:
    """``act(obs, t, key)`` of :func:`_scan_episodes` for ``policy(obs, key)`` over ``n`` envs,
    each with its own key."""
    return lambda obs, t, k: jax.vmap(policy)(obs, jax.random.split(k, n))


def actions_steps(env, actions: jax.Array, targets: jax.Array,
                  key: jax.Array) -> dict[str, jax.Array]:
    """:func:`rollout_steps` with an open-loop plan instead of a policy: ``actions`` ``(n, H,
    3)``, step t of episode i takes ``actions[i, t]`` (a zero action after ``H`` steps), each
    episode to its end or the time limit. ``key`` perturbs the starts exactly as in
    :func:`rollout_steps`, so the same key gives the same start states for both."""
    n = targets.shape[0]
    if actions.ndim != 3 or actions.shape[0] != n or actions.shape[2] != 3:
        raise ValueError(f"actions must have shape ({n}, H, 3), got {actions.shape}")
    horizon = actions.shape[1]

    def act(obs, t, k):
        a = jax.lax.dynamic_index_in_dim(actions, jnp.minimum(t, horizon - 1), axis=1,
                                         keepdims=False)
        return jnp.where(t < horizon, a, 0.0)

    return _episodes(env, act, targets, key)


def episode_starts(env, targets: jax.Array, k_reset: jax.Array):
    """The start states (a batched ``State``) of evaluation episodes at ``targets`` (n, 3):
    ``reset_at`` with ``episode_keys(k_reset, n)`` (episode i gets the same start perturbation
    whatever n), in the env's ``evaluation_layouts(targets)`` where it draws layouts."""
    keys = episode_keys(k_reset, targets.shape[0])
    if getattr(env, "layout_config", None) is None:
        return jax.vmap(env.reset_at)(keys, targets)
    return jax.vmap(env.reset_at)(keys, targets, env.evaluation_layouts(targets))


def _episodes(env, act: Callable, targets: jax.Array, key: jax.Array) -> dict[str, jax.Array]:
    """The scan of :func:`rollout_steps`; ``act(obs (n, obs), t, key) -> (n, 3)`` actions."""
    k_reset, k_act = jax.random.split(key)
    return _scan_episodes(env, act, episode_starts(env, targets, k_reset), k_act)


def _scan_episodes(env, act: Callable, state, k_act: jax.Array) -> dict[str, jax.Array]:
    n = state.obs.shape[0]
    step_keys = ("reward", "success", "collision", "at_limit", "stability", "joint_speed",
                 "bad_action", "f1", "f2", "f3", "f4")

    def config(s):
        return {"q": s.info["qpos"], "tcp": s.info["tcp"], "d_min": s.metrics["d_min"],
                "tilt": s.metrics["tilt"]}

    def body(carry, xs):
        state, alive = carry
        k, t = xs
        action = act(state.obs, t, k)
        nxt = jax.vmap(env.step)(state, action)
        out = {name: alive * nxt.metrics[name] for name in step_keys if name != "reward"}
        out["reward"] = alive * nxt.reward
        out["alive"] = alive
        # a finished episode stays frozen at its last state
        state = jax.tree_util.tree_map(
            lambda new, old: jnp.where(
                (alive > 0).reshape((n,) + (1,) * (new.ndim - 1)), new, old), nxt, state)
        out.update(config(state))
        return (state, alive * (1.0 - nxt.done)), out

    steps = env.cfg.episode_length
    (_, _), per_step = jax.lax.scan(
        body, (state, jnp.ones(n)), (jax.random.split(k_act, steps), jnp.arange(steps)))
    out = {name: jnp.swapaxes(v, 0, 1) for name, v in per_step.items()}  # (n, T, ...)
    for name, first in config(state).items():
        out[name] = jnp.concatenate([first[:, None], out[name]], axis=1)
    out["spool_pos"] = state.info["spool_pos"]
    if "layout" in state.info:
        out["layout"] = state.info["layout"]
    return out


def evaluate(env, policy: Callable, targets: jax.Array, key: jax.Array) -> dict[str, jax.Array]:
    """Held-out means of :func:`rollout_steps` (one episode per target, one ``lax.scan``).

    Returns per-episode means: ``success`` (ended at B, collision-free by construction of the
    termination), ``collision``, ``return``, ``length`` [steps], ``path_length`` [m] of the TCP,
    ``stability`` (mean S), ``joint_speed`` (mean max joint speed [rad/s]), and the MIEGO path
    costs ``f1``..``f4`` (sums of the per-step increments); ``path_length_success`` averages
    the successful episodes only (0 when none succeeded). :mod:`textile_mjx.evaluate` reports
    the full per-episode metrics.
    """
    r = rollout_steps(env, policy, targets, key)
    acc = {name: jnp.sum(r[name], axis=1)
           for name in ("success", "collision", "stability", "joint_speed",
                        "f1", "f2", "f3", "f4")}
    acc["return"] = jnp.sum(r["reward"], axis=1)
    acc["length"] = jnp.sum(r["alive"], axis=1)
    step_len = jnp.linalg.norm(r["tcp"][:, 1:] - r["tcp"][:, :-1], axis=-1)
    acc["path_length"] = jnp.sum(r["alive"] * step_len, axis=1)
    length = jnp.maximum(acc["length"], 1.0)
    out = {k: jnp.mean(v) for k, v in acc.items()}
    out["stability"] = jnp.mean(acc["stability"] / length)
    out["joint_speed"] = jnp.mean(acc["joint_speed"] / length)
    # path length over successful episodes only (a crash's path is not a path)
    succ = acc["success"]
    out["path_length_success"] = jnp.sum(acc["path_length"] * succ) / jnp.maximum(
        jnp.sum(succ), 1.0)
    return out
