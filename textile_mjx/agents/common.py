"""Pieces every trainer shares: batched collection with auto-reset, episode statistics,
observation normalisation and the optimizer factory (the held-out evaluation is in
:mod:`.evaluation`).

The trainers (:mod:`.ppo`, :mod:`.sac`, :mod:`.td3`) all follow the :class:`Trainer` protocol:
``init(key) -> state`` and ``update(state) -> (state, metrics)`` are pure functions of pytrees,
so the runner jit-compiles them once and ``vmap``s them over seeds. ``update`` performs
``updates_per_call`` updates (collection included) inside one ``lax.scan``.

Data-parallel training (:mod:`textile_mjx.parallel`) builds a trainer with ``axis_name``, the
name of the device axis of a ``jax.shard_map``: its step functions then average across the
devices, through :func:`pmean` and :func:`psum`, what must be global (gradients, normaliser
updates, K-FAC factors, metrics). Both are the identity when ``axis_name`` is None.

Auto-reset: every env that finishes during a collection is replaced by a fresh reset state from a
*pool* drawn once per ``update`` (``vmap(env.reset)`` over new keys), so each episode gets its own
spool position without paying a reset per env step. An env that finishes twice within one
``update`` restarts from the same pool state the second time (harmless: the pool is redrawn at the
next call). ``init`` holds placeholders (:func:`unstarted_envs`, so it compiles no env code); the
first ``update`` starts every env from its pool (:func:`start_envs`).

Transitions follow :class:`brax.training.types.Transition`: ``discount = 1 - done`` and
``extras["state_extras"]["truncation"]`` (1 on a time-limit end), so bootstrapping treats a time
limit as non-terminal.
"""

from __future__ import annotations

import warnings
from collections.abc import Callable
from typing import Any, NamedTuple, Protocol

import jax
import jax.numpy as jnp
import numpy as np
import optax
from brax.training import types
from brax.training.acme import running_statistics, specs

__all__ = [
    "OPTIMIZERS",
    "AgentConfigError",
    "EpisodeStats",
    "Trainer",
    "auto_reset_step",
    "axis_size",
    "check_config",
    "episode_metrics",
    "init_keys",
    "init_normalizer",
    "make_optimizer",
    "pmean",
    "psum",
    "reset_pool",
    "start_envs",
    "unstarted_envs",
]

#: Optimizer names accepted by every trainer config (``optimizer=...``).
OPTIMIZERS = ("adam", "kfac")


class AgentConfigError(ValueError):
    """An agent configuration value is invalid (raised before anything compiles)."""


class Trainer(Protocol):
    """What the runner needs from a trainer (see the module docstring)."""

    env: Any
    cfg: Any
    env_steps_per_update: int  # env steps (over all parallel envs) consumed by one update()
    axis_name: str | None  # the device axis to average over (data-parallel), or None

    def init(self, key: jax.Array) -> Any: ...

    def update(self, state: Any) -> tuple[Any, dict[str, jax.Array]]: ...

    def policy_params(self, state: Any) -> Any:
        """``(normalizer_params, policy_params)``: everything :meth:`make_policy` needs."""

    def make_policy(self, params: Any, deterministic: bool = True) -> Callable: ...


# ----------------------------------------------------------------------------- validation
def check_config(cfg: Any) -> None:
    """Named errors for bad values of the fields every agent config has (before compiling)."""
    positive_int = ("num_envs", "batch_size", "updates_per_call", "unroll_length", "num_epochs",
                    "grad_updates_per_step", "replay_size", "policy_delay", "n_critics")
    for name in positive_int:
        if hasattr(cfg, name):
            value = getattr(cfg, name)
            if not (isinstance(value, (int, np.integer)) and value >= 1):
                raise AgentConfigError(f"{name} must be an integer >= 1, got {value!r}")
    if hasattr(cfg, "learning_rate") and not cfg.learning_rate > 0:
        raise AgentConfigError(f"learning_rate must be > 0, got {cfg.learning_rate!r}")
    if hasattr(cfg, "gamma") and not 0.0 < cfg.gamma <= 1.0:
        raise AgentConfigError(f"gamma must be in (0, 1], got {cfg.gamma!r}")
    if hasattr(cfg, "optimizer") and cfg.optimizer not in OPTIMIZERS:
        raise AgentConfigError(f"optimizer {cfg.optimizer!r} is not one of {OPTIMIZERS}")
    for name in ("hidden_sizes", "policy_hidden_sizes", "value_hidden_sizes"):
        if hasattr(cfg, name):
            sizes = getattr(cfg, name)
            if not (len(sizes) >= 1 and all(isinstance(s, int) and s >= 1 for s in sizes)):
                raise AgentConfigError(f"{name} must be positive integers, got {sizes!r}")


# ----------------------------------------------------------------------------- devices
def pmean(tree: Any, axis_name: str | None) -> Any:
    """The mean of every leaf of ``tree`` over the devices of ``axis_name``
    (``jax.lax.pmean``); ``tree`` itself when ``axis_name`` is None."""
    return tree if axis_name is None else jax.lax.pmean(tree, axis_name)


def psum(tree: Any, axis_name: str | None) -> Any:
    """The sum of every leaf of ``tree`` over the devices of ``axis_name``
    (``jax.lax.psum``); ``tree`` itself when ``axis_name`` is None."""
    return tree if axis_name is None else jax.lax.psum(tree, axis_name)


def init_keys(key: jax.Array, axis_name: str | None) -> tuple[jax.Array, ...]:
    """The three keys of a trainer's ``init``: ``(networks, networks, run)``. The first two (the
    networks' initial weights) depend on ``key`` alone, so every device along ``axis_name``
    starts from the same parameters; the run's key stream (the env pools, exploration, batches)
    is then ``key`` folded with the device index, one stream per device."""
    k_a, k_b, _, k_run = jax.random.split(key, 4)
    if axis_name is not None:
        _, k_run = jax.random.split(jax.random.fold_in(key, jax.lax.axis_index(axis_name)))
    return k_a, k_b, k_run


def axis_size(axis_name: str | None) -> int:
    """The number of devices along ``axis_name`` (1 when None)."""
    return 1 if axis_name is None else jax.lax.axis_size(axis_name)


# ----------------------------------------------------------------------------- optimizers
def make_optimizer(name: str, learning_rate: float, max_grad_norm: float | None = None,
                   **kfac_options) -> optax.GradientTransformationExtraArgs:
    """An optax optimizer by name; its ``update(grads, state, params, **extra)`` takes params.

    ``"adam"`` ignores extra args (``kfac_factors``) and warns about K-FAC options; ``"kfac"`` is
    :func:`textile_mjx.optim.kfac` and uses them. ``max_grad_norm`` clips the global gradient
    norm first (Adam only: K-FAC bounds its step with its own KL/norm constraint).
    """
    if name == "adam":
        if kfac_options:
            warnings.warn(f"K-FAC options {sorted(kfac_options)} are not used: the optimizer "
                          "is adam", UserWarning, stacklevel=2)
        tx = optax.adam(learning_rate)
        if max_grad_norm is not None:
            tx = optax.chain(optax.clip_by_global_norm(max_grad_norm), tx)
        return optax.with_extra_args_support(tx)
    if name == "kfac":
        from textile_mjx import optim

        return optim.kfac(learning_rate, **kfac_options)
    raise AgentConfigError(f"optimizer {name!r} is not one of {OPTIMIZERS}")


# ----------------------------------------------------------------------------- normaliser
def init_normalizer(obs_size: int):
    """Running mean/std state of the observations (brax's ``running_statistics``).

    Its ``std_eps`` (a Python float there) is made a float32 array: a weakly typed leaf comes
    back from a checkpoint strongly typed, and the update program would compile again on
    resume."""
    state = running_statistics.init_state(specs.Array((obs_size,), jnp.dtype("float32")))
    return state.replace(std_eps=jnp.asarray(state.std_eps, jnp.float32))


def update_normalizer(norm_state, obs: jax.Array, enabled: bool = True,
                      axis_name: str | None = None):
    """Fold a batch of observations ``(..., obs_size)`` into the running statistics; with
    ``axis_name``, the batches of all devices along it together (brax's ``pmap_axis_name``)."""
    if not enabled:
        return norm_state
    return running_statistics.update(norm_state, obs.reshape(-1, obs.shape[-1]),
                                     pmap_axis_name=axis_name)


# ----------------------------------------------------------------------------- collection
class EpisodeStats(NamedTuple):
    """Per-env running return and length of the current episode."""

    ret: jax.Array  # (num_envs,)
    length: jax.Array  # (num_envs,)

    @staticmethod
    def zeros(num_envs: int) -> EpisodeStats:
        return EpisodeStats(jnp.zeros(num_envs), jnp.zeros(num_envs))


class EndedEpisodes(NamedTuple):
    """What one vectorised env step says about the episodes it ended (per env)."""

    done: jax.Array  # 1 where an episode ended at this step
    ret: jax.Array  # its undiscounted return (valid where done)
    length: jax.Array  # its length in steps
    success: jax.Array  # 1 where it ended at B
    collision: jax.Array  # 1 where it ended in a collision
    from_a: jax.Array  # 1 where it ended and had started near A (not an exploring start)


def reset_pool(env, key: jax.Array, num_envs: int):
    """``num_envs`` fresh reset states (new spool positions) for auto-reset."""
    return jax.vmap(env.reset)(jax.random.split(key, num_envs))


def unstarted_envs(env, num_envs: int):
    """Zeros with the layout of :func:`reset_pool`'s ``num_envs`` states, computed by no env
    code: what a trainer's ``init`` holds until its first ``update`` starts the envs
    (:func:`start_envs`), so that ``init`` compiles without the env."""
    shapes = jax.eval_shape(lambda k: reset_pool(env, k, num_envs), jax.random.PRNGKey(0))
    return jax.tree_util.tree_map(lambda s: jnp.zeros(s.shape, s.dtype), shapes)


def start_envs(env_state, pool, started: jax.Array):
    """``env_state`` once ``started``; before the first collection (``init``'s
    :func:`unstarted_envs`) the update's reset ``pool`` rolled by one env, so that an env's
    first episode and its auto-reset from the same pool start apart."""
    first = jax.tree_util.tree_map(lambda x: jnp.roll(x, 1, axis=0), pool)
    return jax.tree_util.tree_map(lambda f, e: jnp.where(started, e, f), first, env_state)


def auto_reset_step(env, state, action: jax.Array, pool, stats: EpisodeStats):
    """Step a batch of envs; envs that finish restart from ``pool``.

    Returns ``(state, stats, transition, ended)``: ``transition`` holds the observation before
    and after the step (the terminal observation, not the reset one), ``ended`` the finished
    episodes' statistics.
    """
    nxt = jax.vmap(env.step)(state, action)
    done = nxt.done
    ret = stats.ret + nxt.reward
    length = stats.length + 1.0
    explored = nxt.info.get("explore_start", jnp.zeros_like(done))
    ended = EndedEpisodes(done, ret, length, nxt.metrics["success"] * done,
                          nxt.metrics["collision"] * done, done * (1.0 - explored))
    transition = types.Transition(
        observation=state.obs, action=action, reward=nxt.reward, discount=1.0 - done,
        next_observation=nxt.obs,
        extras={"state_extras": {"truncation": nxt.info["truncation"]}})

    def pick(fresh, cont):
        mask = done.reshape(done.shape + (1,) * (cont.ndim - 1)) > 0
        return jnp.where(mask, fresh, cont)

    state = jax.tree_util.tree_map(pick, pool, nxt)
    stats = EpisodeStats(ret * (1.0 - done), length * (1.0 - done))
    return state, stats, transition, ended


def episode_metrics(ended: EndedEpisodes, axis_name: str | None = None) -> dict[str, jax.Array]:
    """Mean return, length, success and collision rate of the episodes that ended (any shape),
    over the episodes of all devices along ``axis_name`` if given; the same with the suffix
    ``_from_a`` over those that started near A (all of them unless the env has exploring
    starts, whose episodes begin next to B and so end sooner and succeed more often).

    With no finished episode the rates are NaN-free zeros and ``episodes`` is 0.
    """
    sums = psum({suffix: tuple(jnp.sum(v * mask) for v in (1.0, ended.ret, ended.length,
                                                             ended.success, ended.collision))
                 for suffix, mask in (("", ended.done), ("_from_a", ended.from_a))}, axis_name)
    out = {}
    for suffix, (n, ret, length, success, collision) in sums.items():
        denom = jnp.maximum(n, 1.0)
        out.update({
            f"episodes{suffix}": n,
            f"episode_return{suffix}": ret / denom,
            f"episode_length{suffix}": length / denom,
            f"success{suffix}": success / denom,
            f"collision{suffix}": collision / denom,
        })
    return out
