"""Machinery shared by the off-policy trainers: SAC (:mod:`.sac`), TD3 and DDPG (:mod:`.td3`).

* The replay buffer, :class:`ReplayState`: a pure ring buffer, O(batch) scatter on insert and
  uniform sampling with replacement, a pytree that lives in the trainer state (so it runs under
  ``vmap``, ``jit`` and ``scan``). brax's ``UniformSamplingQueue`` instead shifts the whole
  buffer (``jnp.roll``) on every insert once full, O(capacity) per env step (under ``vmap`` its
  ``cond`` becomes a select, so always), and its checked ``insert``/``sample`` keep a
  Python-side size counter that is wrong inside ``jit``/``scan``.
* The shared maths: :func:`polyak` target updates and the one-step Bellman target
  :func:`td_target`. A transition is terminal only where it ended and was not a time-limit
  truncation, ``target = reward_scaling r + gamma (1 - (1 - discount)(1 - truncation)) V(s')``
  (:func:`bootstrap_mask`), with ``s'`` the true last observation
  (:func:`textile_mjx.agents.common.auto_reset_step` keeps it); the critics regress onto it
  with :func:`critic_regression_loss`.
* The collect/train loop, :func:`offpolicy_update`: ``updates_per_call`` x
  (:func:`collect_step`, :func:`train_step`) in one ``lax.scan``, generic over the trainer's
  ``explore`` and ``sgd_step`` hooks.

Data-parallel (the trainer's ``axis_name`` set, :mod:`textile_mjx.parallel`), every device steps
its own envs into its own buffer and samples its own share of every gradient step's batch; the
trainers' ``sgd_step`` averages the gradients (and K-FAC factors) across the devices, the loop
here the normaliser updates and the metrics. All devices fill their buffers at the same rate, so
they leave the warm-up together.
"""

from __future__ import annotations

from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from brax.training import types
from brax.training.acme import running_statistics

from textile_mjx.agents import common

__all__ = [
    "ReplayState",
    "bootstrap_mask",
    "check_offpolicy_config",
    "collect_step",
    "critic_regression_loss",
    "dummy_transition",
    "observation_preprocessor",
    "offpolicy_update",
    "polyak",
    "replay_init",
    "replay_insert",
    "replay_sample",
    "td_target",
    "train_step",
]


# ----------------------------------------------------------------------------- config
def observation_preprocessor(normalize: bool):
    """``fn(obs, normalizer_params)``: brax's running-statistics normalisation, or identity."""
    if normalize:
        return running_statistics.normalize
    return lambda obs, _: obs


def check_offpolicy_config(cfg: Any) -> None:
    """Named errors for the fields SAC, DDPG and TD3 configs share (before compiling)."""
    common.check_config(cfg)  # positive integers among them
    if cfg.replay_size < cfg.num_envs:
        raise common.AgentConfigError(
            f"replay_size = {cfg.replay_size} must hold one step of all num_envs = "
            f"{cfg.num_envs} envs")
    if not (isinstance(cfg.min_replay_size, (int, np.integer))
            and 0 <= cfg.min_replay_size <= cfg.replay_size):
        raise common.AgentConfigError(
            f"min_replay_size must be an integer in [0, replay_size = {cfg.replay_size}], "
            f"got {cfg.min_replay_size!r}")
    if not 0.0 < cfg.tau <= 1.0:
        raise common.AgentConfigError(f"tau must be in (0, 1], got {cfg.tau!r}")
    if not cfg.reward_scaling > 0:
        raise common.AgentConfigError(f"reward_scaling must be > 0, got {cfg.reward_scaling!r}")
    if cfg.max_grad_norm is not None and not cfg.max_grad_norm > 0:
        raise common.AgentConfigError(f"max_grad_norm must be > 0 or None, got "
                                      f"{cfg.max_grad_norm!r}")


# ----------------------------------------------------------------------------- replay buffer
class ReplayState(NamedTuple):
    """A ring buffer of transitions: a pure pytree, so it lives in the trainer state.

    ``data`` mirrors one transition with a leading ``capacity`` axis; ``position`` is the next
    slot to write, ``size`` the number of valid slots. When full, the oldest are overwritten.
    """

    data: Any
    position: jax.Array  # () int32
    size: jax.Array  # () int32


def replay_init(example: Any, capacity: int) -> ReplayState:
    """An empty buffer of ``capacity`` transitions shaped like ``example`` (one, unbatched)."""
    data = jax.tree_util.tree_map(
        lambda x: jnp.zeros((capacity,) + jnp.shape(x), jnp.asarray(x).dtype), example)
    return ReplayState(data, jnp.zeros((), jnp.int32), jnp.zeros((), jnp.int32))


def replay_insert(buffer: ReplayState, batch: Any) -> ReplayState:
    """Write a batch (leading axis ``n <= capacity``) at the ring position, O(n)."""
    capacity = jax.tree_util.tree_leaves(buffer.data)[0].shape[0]
    n = jax.tree_util.tree_leaves(batch)[0].shape[0]
    idx = (buffer.position + jnp.arange(n)) % capacity
    data = jax.tree_util.tree_map(lambda d, x: d.at[idx].set(x.astype(d.dtype)), buffer.data,
                                  batch)
    return ReplayState(data, (buffer.position + n) % capacity,
                       jnp.minimum(buffer.size + n, capacity))


def replay_sample(buffer: ReplayState, key: jax.Array, batch_size: int) -> Any:
    """``batch_size`` transitions drawn uniformly with replacement from the valid slots."""
    idx = jax.random.randint(key, (batch_size,), 0, jnp.maximum(buffer.size, 1))
    return jax.tree_util.tree_map(lambda d: d[idx], buffer.data)


def dummy_transition(env) -> types.Transition:
    """One zero transition with the layout :func:`common.auto_reset_step` produces."""
    zero = jnp.zeros((), jnp.float32)
    obs = jnp.zeros((env.observation_size,), jnp.float32)
    return types.Transition(
        observation=obs, action=jnp.zeros((env.action_size,), jnp.float32), reward=zero,
        discount=zero, next_observation=obs, extras={"state_extras": {"truncation": zero}})


# ----------------------------------------------------------------------------- shared maths
def polyak(target: Any, online: Any, tau: float) -> Any:
    """Target-network update ``target <- (1 - tau) target + tau online`` (leafwise)."""
    return jax.tree_util.tree_map(lambda t, o: (1.0 - tau) * t + tau * o, target, online)


def bootstrap_mask(batch: types.Transition) -> jax.Array:
    """1 where the next state's value counts: not ended, or ended by the time limit only."""
    truncation = batch.extras["state_extras"]["truncation"]
    return 1.0 - (1.0 - batch.discount) * (1.0 - truncation)


def td_target(batch: types.Transition, next_value: jax.Array, gamma: float,
              reward_scaling: float = 1.0) -> jax.Array:
    """One-step Bellman target ``reward_scaling r + gamma mask V(s')`` (see the module doc)."""
    return reward_scaling * batch.reward + gamma * bootstrap_mask(batch) * next_value


def critic_regression_loss(q: jax.Array, target: jax.Array) -> jax.Array:
    """``1/2 sum_i mean_batch (Q_i - y)^2`` over the critics ``q`` (batch, n_critics)."""
    return 0.5 * jnp.sum(jnp.mean(jnp.square(q - target[:, None]), axis=0))


# ------------------------------------------------------------------------- off-policy loop
def collect_step(trainer, state, pool, key: jax.Array):
    """One auto-reset step of all envs, into the normaliser and the replay buffer.

    Actions are uniform in ``[-1, 1]`` while the buffer holds fewer than ``min_replay_size``
    transitions, ``trainer.explore`` after. Returns ``(state, transition, ended)``.
    """
    cfg, env = trainer.cfg, trainer.env
    k_explore, k_random = jax.random.split(key)
    obs = state.env_state.obs
    warm_up = state.buffer.size < cfg.min_replay_size
    random_action = jax.random.uniform(k_random, (cfg.num_envs, env.action_size),
                                       minval=-1.0, maxval=1.0)
    action = jnp.where(warm_up, random_action,
                       trainer.explore(state.params, state.normalizer, obs, k_explore))
    env_state, stats, tr, ended = common.auto_reset_step(env, state.env_state, action, pool,
                                                         state.stats)
    normalizer = common.update_normalizer(state.normalizer, tr.observation,
                                          cfg.normalize_observations, trainer.axis_name)
    env_steps = state.env_steps + cfg.num_envs * common.axis_size(trainer.axis_name)
    state = state._replace(normalizer=normalizer, buffer=replay_insert(state.buffer, tr),
                           env_state=env_state, stats=stats, env_steps=env_steps)
    return state, tr, ended


def train_step(trainer, state, key: jax.Array):
    """``grad_updates_per_step`` gradient steps on fresh batches, once the buffer holds
    ``min_replay_size`` transitions (a ``lax.cond``; a select under ``vmap``).

    Returns ``(state, metrics, trained)``: metrics are means over the gradient steps (zeros
    when not trained), ``trained`` is 1.0 or 0.0.
    """
    cfg = trainer.cfg

    def train(operand):
        params, opt_state = operand

        def one(carry, inp):
            params, opt_state = carry
            k, i = inp
            k_batch, k_step = jax.random.split(k)
            batch = replay_sample(state.buffer, k_batch, cfg.batch_size)
            params, opt_state, m = trainer.sgd_step(params, opt_state, state.normalizer, batch,
                                                    k_step, state.grad_steps + i)
            return (params, opt_state), m

        steps = cfg.grad_updates_per_step
        (params, opt_state), m = jax.lax.scan(
            one, (params, opt_state), (jax.random.split(key, steps), jnp.arange(steps)))
        return params, opt_state, jax.tree_util.tree_map(jnp.mean, m)

    def skip(operand):
        shapes = jax.eval_shape(train, operand)[2]
        zeros = jax.tree_util.tree_map(lambda s: jnp.zeros(s.shape, s.dtype), shapes)
        return (*operand, zeros)

    trained = state.buffer.size >= cfg.min_replay_size
    params, opt_state, metrics = jax.lax.cond(trained, train, skip,
                                              (state.params, state.opt_state))
    grad_steps = state.grad_steps + trained.astype(jnp.int32) * cfg.grad_updates_per_step
    state = state._replace(params=params, opt_state=opt_state, grad_steps=grad_steps)
    return state, metrics, trained.astype(jnp.float32)


def offpolicy_update(trainer, state):
    """``updates_per_call`` x (:func:`collect_step`, :func:`train_step`) in one ``lax.scan``.

    The reset pool is drawn once per call. Metrics: learner metrics averaged over the
    iterations that trained, episode statistics over all episodes that ended during the call,
    the mean step reward, and the running ``env_steps``, ``grad_steps`` and ``buffer_size``
    (data-parallel: over all devices).
    """
    k_pool, key = jax.random.split(state.key)
    pool = common.reset_pool(trainer.env, k_pool, trainer.cfg.num_envs)
    state = state._replace(env_state=common.start_envs(state.env_state, pool,
                                                       state.env_steps > 0))

    def one(state, _):
        k_collect, k_train, key = jax.random.split(state.key, 3)
        state, tr, ended = collect_step(trainer, state._replace(key=key), pool, k_collect)
        state, metrics, trained = train_step(trainer, state, k_train)
        return state, (metrics, trained, ended, jnp.mean(tr.reward))

    state, (m, trained, ended, reward) = jax.lax.scan(
        one, state._replace(key=key), None, length=trainer.cfg.updates_per_call)
    denom = jnp.maximum(jnp.sum(trained), 1.0)
    metrics = {k: jnp.sum(v * trained) / denom for k, v in m.items()}
    axis = trainer.axis_name
    metrics.update(common.episode_metrics(ended, axis))
    metrics["step_reward"] = common.pmean(jnp.mean(reward), axis)
    metrics["env_steps"] = state.env_steps
    metrics["grad_steps"] = state.grad_steps
    metrics["buffer_size"] = common.psum(state.buffer.size, axis)
    return state, metrics
