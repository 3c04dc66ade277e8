"""SAC (Haarnoja et al. 2018) on the batched reach env, Brax-style, with any optax optimizer.

Soft actor-critic with twin critics and the automatic entropy temperature of Haarnoja et al.,
"Soft Actor-Critic Algorithms and Applications" (2018): a tanh-squashed Gaussian policy, two Q
networks and their Polyak-averaged targets, the soft Bellman target with the minimum of the two
target critics, and ``alpha`` learned so that the policy's entropy tracks ``target_entropy``
(``-action_size`` by default). Table 3's SAC row: learning rate 3e-4, batches of 256, gamma
0.99, tau 0.005.

The networks and the running observation statistics are brax.training's
(:func:`brax.training.agents.sac.networks.make_sac_networks`); the losses are ours, and the
replay buffer, the target :func:`.offpolicy.td_target` (a time-limit end bootstraps) and the
loop are :mod:`.offpolicy`'s, shared with :mod:`.td3`. One :meth:`SAC.update` =
``updates_per_call`` iterations of: each of the ``num_envs`` envs takes one step, the
transitions go to the buffer, then ``grad_updates_per_step`` gradient steps on batches of
``batch_size`` (none before ``min_replay_size`` transitions). The state holds the buffer
(128 MB per seed at the default 1e6 transitions): jit ``update`` with ``donate_argnums=0``.

``optimizer="kfac"`` (:func:`textile_mjx.optim.kfac`, options in ``cfg.kfac``) preconditions
the actor (the true Fisher of its tanh-normal head, :func:`actor_kfac_factors`) and the critics
(a unit-variance Gaussian regression, :func:`q_kfac_factors`, as in ACKTR); the temperature
keeps Adam. With ``axis_name`` set (:mod:`textile_mjx.parallel`) :func:`sgd_step` averages
gradients, factors and metrics across the devices. The step functions are module-level so
tests call them. Why brax's ``sac.train``, ``sac.losses`` and ``UniformSamplingQueue`` are not
used, and the details: ``docs/notes/offpolicy.md``.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
import optax
from brax.training import types
from brax.training.agents.sac import networks as sac_networks

from textile_mjx.agents import common
from textile_mjx.agents.offpolicy import (
    ReplayState,
    check_offpolicy_config,
    critic_regression_loss,
    dummy_transition,
    observation_preprocessor,
    offpolicy_update,
    polyak,
    replay_init,
    td_target,
)

__all__ = [
    "SAC",
    "SACConfig",
    "SACOptState",
    "SACParams",
    "SACState",
    "actor_kfac_factors",
    "actor_loss",
    "alpha_loss",
    "critic_kfac_factors",
    "critic_loss",
    "q_kfac_factors",
    "sgd_step",
    "soft_target",
]


# ----------------------------------------------------------------------------- config
@dataclass(frozen=True)
class SACConfig:
    """SAC hyperparameters (defaults: Table 3 where it gives them, else Haarnoja et al. 2018)."""

    num_envs: int = 16  # parallel envs, one step each per iteration
    batch_size: int = 256  # transitions per gradient step (Table 3)
    learning_rate: float = 3e-4  # actor and critics (Table 3)
    alpha_learning_rate: float | None = None  # the temperature's Adam; None: learning_rate
    gamma: float = 0.99
    tau: float = 0.005  # Polyak rate of the target critics (Table 3)
    grad_updates_per_step: int = 16  # gradient steps per iteration (UTD = this / num_envs)
    replay_size: int = 1_000_000
    min_replay_size: int = 1_000  # warm-up transitions with uniform random actions
    init_alpha: float = 1.0  # initial entropy temperature
    target_entropy: float | None = None  # None: -action_size; the EM experiments raise it
    reward_scaling: float = 1.0
    max_grad_norm: float | None = None
    normalize_observations: bool = True
    hidden_sizes: tuple[int, ...] = (256, 256)  # policy and each critic
    optimizer: str = "adam"  # adam | kfac (textile_mjx.optim); the temperature uses Adam
    kfac: dict = dataclasses.field(default_factory=dict)  # options of optim.kfac
    updates_per_call: int = 1

    def __post_init__(self):
        check_offpolicy_config(self)
        if self.alpha_learning_rate is not None and not self.alpha_learning_rate > 0:
            raise common.AgentConfigError(
                f"alpha_learning_rate must be > 0 or None, got {self.alpha_learning_rate!r}")
        if not self.init_alpha > 0:
            raise common.AgentConfigError(f"init_alpha must be > 0, got {self.init_alpha!r}")
        if self.target_entropy is not None and not np.isfinite(self.target_entropy):
            raise common.AgentConfigError(
                f"target_entropy must be finite or None, got {self.target_entropy!r}")


class SACParams(NamedTuple):
    """Network parameters and the log temperature."""

    policy: Any
    q: Any  # twin critics: {'params': {'MLP_0': ..., 'MLP_1': ...}}
    target_q: Any
    log_alpha: jax.Array  # ()


class SACOptState(NamedTuple):
    """Optimizer states of the actor, the critics and the temperature."""

    policy: Any
    q: Any
    alpha: Any


class SACState(NamedTuple):
    """Everything one SAC run carries from update to update (a pytree; vmap over seeds)."""

    params: SACParams
    opt_state: SACOptState
    normalizer: Any
    buffer: ReplayState
    env_state: Any
    stats: common.EpisodeStats
    key: jax.Array
    env_steps: jax.Array  # env transitions collected so far (all envs)
    grad_steps: jax.Array  # gradient steps taken so far


# ----------------------------------------------------------------------------- trainer
class SAC:
    """SAC trainer following :class:`textile_mjx.agents.common.Trainer`."""

    def __init__(self, env, cfg: SACConfig | None = None, axis_name: str | None = None):
        cfg = cfg or SACConfig()
        self.env, self.cfg, self.axis_name = env, cfg, axis_name
        # the observation preprocessing and the hidden activation the networks are built with,
        # kept so that the K-FAC factors see exactly the networks' inputs (relu: brax's SAC
        # default, stated so that it cannot drift)
        self.preprocess = observation_preprocessor(cfg.normalize_observations)
        self.activation = jax.nn.relu
        self.networks = sac_networks.make_sac_networks(
            env.observation_size, env.action_size, preprocess_observations_fn=self.preprocess,
            hidden_layer_sizes=cfg.hidden_sizes, activation=self.activation)
        self.policy_optimizer = common.make_optimizer(cfg.optimizer, cfg.learning_rate,
                                                      cfg.max_grad_norm, **cfg.kfac)
        self.q_optimizer = common.make_optimizer(cfg.optimizer, cfg.learning_rate,
                                                 cfg.max_grad_norm, **cfg.kfac)
        self.alpha_optimizer = optax.adam(cfg.learning_rate if cfg.alpha_learning_rate is None
                                          else cfg.alpha_learning_rate)
        self.target_entropy = float(-env.action_size if cfg.target_entropy is None
                                    else cfg.target_entropy)
        self.env_steps_per_update = cfg.updates_per_call * cfg.num_envs
        self._inference = sac_networks.make_inference_fn(self.networks)

    # -------------------------------------------------------------------- Trainer protocol
    def init(self, key: jax.Array) -> SACState:
        cfg = self.cfg
        k_pol, k_q, key = common.init_keys(key, self.axis_name)
        policy = self.networks.policy_network.init(k_pol)
        q = self.networks.q_network.init(k_q)
        log_alpha = jnp.asarray(np.log(cfg.init_alpha), jnp.float32)
        params = SACParams(policy, q, q, log_alpha)
        opt_state = SACOptState(self.policy_optimizer.init(policy), self.q_optimizer.init(q),
                                self.alpha_optimizer.init(log_alpha))
        return SACState(params, opt_state, common.init_normalizer(self.env.observation_size),
                        replay_init(dummy_transition(self.env), cfg.replay_size),
                        common.unstarted_envs(self.env, cfg.num_envs),
                        common.EpisodeStats.zeros(cfg.num_envs), key,
                        jnp.zeros((), jnp.int32), jnp.zeros((), jnp.int32))

    def update(self, state: SACState) -> tuple[SACState, dict[str, jax.Array]]:
        return offpolicy_update(self, state)

    def policy_params(self, state: SACState):
        return (state.normalizer, state.params.policy)

    def make_policy(self, params, deterministic: bool = True):
        """``fn(obs, key) -> action``: ``tanh`` of the Gaussian mean if ``deterministic``."""
        policy = self._inference(params, deterministic=deterministic)
        return lambda obs, key: policy(obs, key)[0]

    # -------------------------------------------------------------------- loop hooks
    def explore(self, params: SACParams, normalizer, obs: jax.Array, key: jax.Array):
        """Collection action: a sample of the squashed Gaussian policy."""
        return self._inference((normalizer, params.policy), deterministic=False)(obs, key)[0]

    def sgd_step(self, params, opt_state, normalizer, batch, key, step):
        return sgd_step(self, params, opt_state, normalizer, batch, key, step)


# ------------------------------------------------------------------------- losses
def _sample(trainer: SAC, policy_params, normalizer, obs: jax.Array, key: jax.Array):
    """Reparameterised action sample and its log-probability (tanh Jacobian included)."""
    net = trainer.networks
    dist = net.parametric_action_distribution
    dist_params = net.policy_network.apply(normalizer, policy_params, obs)
    raw = dist.sample_no_postprocessing(dist_params, key)
    return dist.postprocess(raw), dist.log_prob(dist_params, raw)


def soft_target(trainer: SAC, policy_params, target_q_params, alpha, normalizer,
                batch: types.Transition, key: jax.Array) -> jax.Array:
    """Soft Bellman target ``r + gamma mask (min_i Q'_i(s', a') - alpha log pi(a'|s'))``,
    ``a' ~ pi(.|s')`` (Haarnoja et al. 2018, Eqs 3 and 5, with the clipped double-Q minimum)."""
    cfg = trainer.cfg
    next_action, next_log_prob = _sample(trainer, policy_params, normalizer,
                                         batch.next_observation, key)
    next_q = trainer.networks.q_network.apply(normalizer, target_q_params,
                                              batch.next_observation, next_action)
    next_value = jnp.min(next_q, axis=-1) - alpha * next_log_prob
    return jax.lax.stop_gradient(td_target(batch, next_value, cfg.gamma, cfg.reward_scaling))


def critic_loss(q_params, trainer: SAC, policy_params, target_q_params, alpha, normalizer,
                batch: types.Transition, key: jax.Array):
    """Soft Q regression (Eq 5) of both critics onto :func:`soft_target`; aux: mean Q(s, a)."""
    target = soft_target(trainer, policy_params, target_q_params, alpha, normalizer, batch, key)
    q = trainer.networks.q_network.apply(normalizer, q_params, batch.observation, batch.action)
    return critic_regression_loss(q, target), jnp.mean(q)


def actor_loss(policy_params, trainer: SAC, q_params, alpha, normalizer,
               batch: types.Transition, key: jax.Array):
    """``mean(alpha log pi(a|s) - min_i Q_i(s, a))``, ``a ~ pi`` reparameterised (Eq 7);
    aux: the log-probabilities (for the temperature loss)."""
    action, log_prob = _sample(trainer, policy_params, normalizer, batch.observation, key)
    q = trainer.networks.q_network.apply(normalizer, q_params, batch.observation, action)
    return jnp.mean(alpha * log_prob - jnp.min(q, axis=-1)), log_prob


def alpha_loss(log_alpha: jax.Array, log_prob: jax.Array, target_entropy: float) -> jax.Array:
    """Temperature loss ``-mean(log_alpha (log pi + target_entropy))`` (Eq 18, in log alpha):
    alpha falls while the entropy ``-log pi`` is above the target and rises below it."""
    return -jnp.mean(log_alpha * jax.lax.stop_gradient(log_prob + target_entropy))


# ------------------------------------------------------------------------- step functions
def q_kfac_factors(trainer, q_params, normalizer, obs: jax.Array, action: jax.Array,
                   key: jax.Array):
    """K-FAC factors of a brax Q network (``{'params': {'MLP_0': ..., ...}}``, any number of
    critics) at ``(obs, action)``, for SAC's and TD3's critics.

    The input is the network's own, ``concat(preprocess(obs), action)``
    (:func:`brax.training.networks.make_q_network`); each critic is a unit-variance Gaussian
    regression (ACKTR), the curvature of :func:`critic_regression_loss`.
    """
    from textile_mjx import optim

    x = jnp.concatenate([trainer.preprocess(obs, normalizer), action], axis=-1)
    return optim.mlp_kfac_factors(q_params, x, trainer.activation,
                                  optim.gaussian_regression_sample_loss(), key)


def critic_kfac_factors(trainer, q_params, normalizer, batch, key) -> dict:
    """Curvature statistics of the critics for K-FAC (``{}`` for other optimizers):
    :func:`q_kfac_factors` at the batch's observations and actions."""
    if trainer.cfg.optimizer != "kfac":
        return {}
    return {"kfac_factors": q_kfac_factors(trainer, q_params, normalizer, batch.observation,
                                           batch.action, key)}


def actor_kfac_factors(trainer: SAC, policy_params, normalizer, batch, key) -> dict:
    """Curvature statistics of the policy for K-FAC (``{}`` for other optimizers).

    The true Fisher of the tanh-normal head at the batch's observations: pre-tanh targets drawn
    from the policy itself, with the head's own ``min_std`` and ``var_scale`` (those of
    ``NormalTanhDistribution``).
    """
    if trainer.cfg.optimizer != "kfac":
        return {}
    from textile_mjx import optim

    dist = trainer.networks.parametric_action_distribution
    sample_loss = optim.tanh_normal_sample_loss(dist._min_std, dist._var_scale)
    x = trainer.preprocess(batch.observation, normalizer)
    return {"kfac_factors": optim.mlp_kfac_factors(policy_params, x, trainer.activation,
                                                   sample_loss, key)}


def sgd_step(trainer: SAC, params: SACParams, opt_state: SACOptState, normalizer,
             batch: types.Transition, key: jax.Array, step=None):
    """One SAC gradient step on ``batch``: critics, then actor, then temperature (all from the
    temperature before the step), then the Polyak update of the target critics.

    ``step`` (the gradient-step count) is unused; TD3 needs it. Returns
    ``(params, opt_state, metrics)``. Data-parallel, ``batch`` is this device's share; the
    gradients, factors and metrics are the means over the devices.
    """
    del step
    cfg, axis = trainer.cfg, trainer.axis_name
    k_critic, k_actor, k_fc, k_fa = jax.random.split(key, 4)
    alpha = jnp.exp(params.log_alpha)

    (c_loss, q_mean), q_grads = jax.value_and_grad(critic_loss, has_aux=True)(
        params.q, trainer, params.policy, params.target_q, alpha, normalizer, batch, k_critic)
    extra = critic_kfac_factors(trainer, params.q, normalizer, batch, k_fc)
    q_grads, extra = common.pmean((q_grads, extra), axis)
    updates, q_opt = trainer.q_optimizer.update(q_grads, opt_state.q, params.q, **extra)
    q = optax.apply_updates(params.q, updates)

    (a_loss, log_prob), p_grads = jax.value_and_grad(actor_loss, has_aux=True)(
        params.policy, trainer, q, alpha, normalizer, batch, k_actor)
    extra = actor_kfac_factors(trainer, params.policy, normalizer, batch, k_fa)
    p_grads, extra = common.pmean((p_grads, extra), axis)
    updates, p_opt = trainer.policy_optimizer.update(p_grads, opt_state.policy, params.policy,
                                                     **extra)
    policy = optax.apply_updates(params.policy, updates)

    t_loss, t_grad = jax.value_and_grad(alpha_loss)(params.log_alpha, log_prob,
                                                   trainer.target_entropy)
    t_grad = common.pmean(t_grad, axis)
    updates, al_opt = trainer.alpha_optimizer.update(t_grad, opt_state.alpha, params.log_alpha)
    log_alpha = optax.apply_updates(params.log_alpha, updates)

    params = SACParams(policy, q, polyak(params.target_q, q, cfg.tau), log_alpha)
    metrics = common.pmean({"critic_loss": c_loss, "actor_loss": a_loss, "alpha_loss": t_loss,
                            "alpha": alpha, "q_mean": q_mean, "entropy": -jnp.mean(log_prob)},
                           axis)
    return params, SACOptState(p_opt, q_opt, al_opt), metrics
