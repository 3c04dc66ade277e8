"""PPO (Schulman et al. 2017) on the batched reach env, Brax-style, with any optax optimizer.

Built from brax.training pieces: the networks and inference function
(:mod:`brax.training.agents.ppo.networks`), the clipped-surrogate loss with GAE
(:func:`brax.training.agents.ppo.losses.compute_ppo_loss`) and the running observation
statistics. The loop is ours: brax's ``ppo.train`` hard-codes Adam and calls
``optimizer.update`` without params.

One :meth:`PPO.update` = ``updates_per_call`` x (collect ``unroll_length`` steps from each of
``num_envs`` envs, then ``num_epochs`` passes of ``num_minibatches`` SGD steps over the rollout,
shuffled along the env axis so GAE sees whole sequences). Table 3's PPO row: learning rate
3e-4, a 2048-transition rollout (``num_envs x unroll_length``), minibatches of 64, gamma 0.99.

Data-parallel (``axis_name`` set, :mod:`textile_mjx.parallel`): each device collects from its
own envs and takes every minibatch step on its share of the minibatch; the gradients, the K-FAC
factors, the normaliser update and the metrics are averaged across the devices, and the
advantages are normalised by the statistics of the whole minibatch (:func:`sharded_loss`).

The step functions :func:`collect` and :func:`sgd_step` are module-level so tests call them.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import optax
from brax.training.acme import running_statistics
from brax.training.agents.ppo import losses as ppo_losses
from brax.training.agents.ppo import networks as ppo_networks

from textile_mjx.agents import common, networks

__all__ = ["PPO", "PPOConfig", "PPOState", "collect", "sgd_step", "sharded_loss"]


@dataclass(frozen=True)
class PPOConfig:
    """PPO hyperparameters (defaults: Table 3 where it gives them)."""

    num_envs: int = 64
    unroll_length: int = 32  # num_envs x unroll_length = 2048 (Table 3's n_steps)
    batch_size: int = 64  # transitions per minibatch (Table 3)
    num_epochs: int = 4
    learning_rate: float = 3e-4
    gamma: float = 0.99
    gae_lambda: float = 0.95
    clip_epsilon: float = 0.2
    entropy_cost: float = 1e-3  # the EM experiments raise this: f5, the entropy term (Eq 26)
    vf_coefficient: float = 0.5
    reward_scaling: float = 1.0
    max_grad_norm: float | None = 1.0
    normalize_observations: bool = True
    policy_hidden_sizes: tuple[int, ...] = (64, 64)
    value_hidden_sizes: tuple[int, ...] = (64, 64)
    # "state": brax's tanh-normal policy, one MLP outputs (loc, raw scale); "free": an MLP mean
    # and a state-independent log std (agents.networks), initialised to init_std
    policy_std: str = "state"
    init_std: float = 0.7
    optimizer: str = "adam"  # adam | kfac (textile_mjx.optim)
    kfac: dict = dataclasses.field(default_factory=dict)  # options of optim.kfac
    # K-FAC options of the value network that differ from ``kfac`` (its KL is the Gaussian
    # regression's 1/2 |dv|^2, in return units: a return scale of tens needs a wider clip)
    value_kfac: dict = dataclasses.field(default_factory=dict)
    # the value network's optimizer and learning rate, when they differ from the policy's
    # ("" / None: the same). Eq 27's natural gradient is the policy's: optimizer="kfac" with
    # value_optimizer="adam" preconditions the policy only.
    value_optimizer: str = ""
    value_learning_rate: float | None = None
    updates_per_call: int = 1

    def __post_init__(self):
        common.check_config(self)
        if self.value_optimizer not in ("", *common.OPTIMIZERS):
            raise common.AgentConfigError(
                f"value_optimizer {self.value_optimizer!r} is not one of {common.OPTIMIZERS} "
                "(or '' for the policy's)")
        if self.value_learning_rate is not None and not self.value_learning_rate > 0:
            raise common.AgentConfigError(
                f"value_learning_rate must be > 0, got {self.value_learning_rate!r}")
        if self.policy_std not in ("state", "free"):
            raise common.AgentConfigError(
                f"policy_std must be 'state' or 'free', got {self.policy_std!r}")
        if not self.init_std > 0:
            raise common.AgentConfigError(f"init_std must be > 0, got {self.init_std!r}")
        rollout = self.num_envs * self.unroll_length
        if rollout % self.batch_size or self.num_envs % (rollout // self.batch_size):
            raise common.AgentConfigError(
                f"num_envs x unroll_length = {rollout} must split into minibatches of "
                f"batch_size = {self.batch_size} whole env sequences (num_envs = {self.num_envs} "
                f"divisible by {rollout // max(self.batch_size, 1)})")
        if not 0.0 <= self.gae_lambda <= 1.0:
            raise common.AgentConfigError(f"gae_lambda must be in [0, 1], got {self.gae_lambda}")
        if not self.clip_epsilon > 0:
            raise common.AgentConfigError("clip_epsilon must be > 0")

    @property
    def num_minibatches(self) -> int:
        return self.num_envs * self.unroll_length // self.batch_size


class PPOState(NamedTuple):
    """Everything one PPO run carries from update to update (a pytree; vmap over seeds)."""

    params: ppo_losses.PPONetworkParams
    opt_state: Any
    normalizer: Any
    env_state: Any
    stats: common.EpisodeStats
    key: jax.Array
    env_steps: jax.Array


def _optimizer(cfg: PPOConfig) -> optax.GradientTransformationExtraArgs:
    """One optimizer for (policy, value) params; with K-FAC anywhere, or a value optimizer or
    learning rate of its own, the two networks get separate transformations (each K-FAC one
    its own trust region, as ACKTR's separate value network)."""
    value_name = cfg.value_optimizer or cfg.optimizer
    value_lr = cfg.learning_rate if cfg.value_learning_rate is None else cfg.value_learning_rate
    policy = common.make_optimizer(cfg.optimizer, cfg.learning_rate, cfg.max_grad_norm,
                                   **cfg.kfac)
    if value_name == cfg.optimizer == "adam" and value_lr == cfg.learning_rate:
        return policy
    from textile_mjx import optim

    value = common.make_optimizer(value_name, value_lr, cfg.max_grad_norm,
                                  **({**cfg.kfac, **cfg.value_kfac} if value_name == "kfac"
                                     else cfg.value_kfac))  # Adam warns about value_kfac
    return optim.per_child(policy, value)


class PPO:
    """PPO trainer following :class:`textile_mjx.agents.common.Trainer`."""

    def __init__(self, env, cfg: PPOConfig | None = None, axis_name: str | None = None):
        cfg = cfg or PPOConfig()
        self.env, self.cfg, self.axis_name = env, cfg, axis_name
        norm = running_statistics.normalize if cfg.normalize_observations else (
            lambda x, _: x)
        self.activation = jax.nn.swish  # brax's default, stated so K-FAC sees the same
        sizes = dict(preprocess_observations_fn=norm, activation=self.activation,
                     policy_hidden_layer_sizes=cfg.policy_hidden_sizes,
                     value_hidden_layer_sizes=cfg.value_hidden_sizes)
        if cfg.policy_std == "free":
            self.networks = networks.make_free_std_ppo_networks(
                env.observation_size, env.action_size, init_std=cfg.init_std, **sizes)
        else:
            self.networks = ppo_networks.make_ppo_networks(
                env.observation_size, env.action_size, **sizes)
        self.optimizer = _optimizer(cfg)
        self.env_steps_per_update = cfg.updates_per_call * cfg.num_envs * cfg.unroll_length
        self._inference = ppo_networks.make_inference_fn(self.networks)

    @property
    def uses_kfac(self) -> bool:
        """Whether the policy or the value network is preconditioned by K-FAC."""
        return "kfac" in (self.cfg.optimizer, self.cfg.value_optimizer)

    # -------------------------------------------------------------------- Trainer protocol
    def init(self, key: jax.Array) -> PPOState:
        k_pol, k_val, key = common.init_keys(key, self.axis_name)
        params = ppo_losses.PPONetworkParams(
            policy=self.networks.policy_network.init(k_pol),
            value=self.networks.value_network.init(k_val))
        env_state = common.unstarted_envs(self.env, self.cfg.num_envs)
        return PPOState(params, self.optimizer.init(params),
                        common.init_normalizer(self.env.observation_size), env_state,
                        common.EpisodeStats.zeros(self.cfg.num_envs), key,
                        jnp.zeros((), jnp.int32))

    def update(self, state: PPOState) -> tuple[PPOState, dict[str, jax.Array]]:
        def one(state, _):
            return _iteration(self, state)

        state, metrics = jax.lax.scan(one, state, None, length=self.cfg.updates_per_call)
        return state, jax.tree_util.tree_map(lambda x: x[-1], metrics)

    def policy_params(self, state: PPOState):
        return (state.normalizer, state.params.policy)

    def make_policy(self, params, deterministic: bool = True):
        policy = self._inference(params, deterministic=deterministic)
        return lambda obs, key: policy(obs, key)[0]


# ------------------------------------------------------------------------- step functions
def collect(trainer: PPO, state: PPOState, pool, key: jax.Array):
    """``unroll_length`` auto-reset steps of all envs with the stochastic policy.

    Returns ``(env_state, stats, data, ended)``; ``data`` is a Transition with leading axes
    ``[num_envs, unroll_length]`` and the policy extras the PPO loss needs.
    """
    policy = trainer._inference((state.normalizer, state.params.policy), deterministic=False)
    env = trainer.env

    def body(carry, k):
        env_state, stats = carry
        action, extras = policy(env_state.obs, k)
        env_state, stats, tr, ended = common.auto_reset_step(env, env_state, action, pool, stats)
        tr = tr._replace(extras={**tr.extras, "policy_extras": {
            "raw_action": extras["raw_action"], "log_prob": extras["log_prob"],
            "distribution_params": extras["distribution_params"]}})
        return (env_state, stats), (tr, ended)

    keys = jax.random.split(key, trainer.cfg.unroll_length)
    (env_state, stats), (data, ended) = jax.lax.scan(body, (state.env_state, state.stats), keys)
    data = jax.tree_util.tree_map(lambda x: jnp.swapaxes(x, 0, 1), data)  # [envs, time]
    return env_state, stats, data, ended


def loss_fn(trainer: PPO, params, normalizer, data, key):
    """brax's PPO loss on a minibatch ``[envs, time]`` (:func:`sharded_loss` when
    data-parallel)."""
    cfg = trainer.cfg
    if trainer.axis_name is not None:
        return sharded_loss(trainer, params, normalizer, data, key)
    return ppo_losses.compute_ppo_loss(
        params, normalizer, data, key, trainer.networks, entropy_cost=cfg.entropy_cost,
        discounting=cfg.gamma, reward_scaling=cfg.reward_scaling, gae_lambda=cfg.gae_lambda,
        clipping_epsilon=cfg.clip_epsilon, normalize_advantage=True,
        vf_coefficient=cfg.vf_coefficient)


def sgd_step(trainer: PPO, params, opt_state, normalizer, minibatch, key):
    """One optimizer step on one minibatch ``[envs, time]``; returns (params, opt_state, metrics).

    The optimizer receives params (and, for K-FAC, the curvature factors of this minibatch).
    Data-parallel, ``minibatch`` is this device's share; gradients, factors and metrics are the
    means over the devices, so every device takes the same step.
    """
    k_loss, k_fisher = jax.random.split(key)
    (loss, metrics), grads = jax.value_and_grad(loss_fn, argnums=1, has_aux=True)(
        trainer, params, normalizer, minibatch, k_loss)
    extra = kfac_factors(trainer, params, normalizer, minibatch, k_fisher)
    grads, extra, metrics = common.pmean((grads, extra, {"loss": loss, **metrics}),
                                         trainer.axis_name)
    updates, opt_state = trainer.optimizer.update(grads, opt_state, params, **extra)
    params = optax.apply_updates(params, updates)
    return params, opt_state, metrics


def sharded_loss(trainer: PPO, params, normalizer, data, key):
    """The loss of brax's ``compute_ppo_loss`` on this device's share ``[envs, time]`` of a
    minibatch, with the advantages normalised by the mean and standard deviation of the whole
    minibatch, all devices' shares along ``trainer.axis_name`` together (brax's normalises by
    the share's own), so that the mean over the devices of its gradient is the gradient of the
    whole minibatch's loss. Built from brax's GAE and action distribution; returns
    ``(loss, metrics)`` with the metrics :func:`_iteration` keeps.
    """
    cfg, net = trainer.cfg, trainer.networks
    dist = net.parametric_action_distribution
    data = jax.tree_util.tree_map(lambda x: jnp.swapaxes(x, 0, 1), data)  # [time, envs]
    logits = net.policy_network.apply(normalizer, params.policy, data.observation)
    values = net.value_network.apply(normalizer, params.value, data.observation)
    bootstrap = net.value_network.apply(normalizer, params.value, data.next_observation[-1])
    truncation = data.extras["state_extras"]["truncation"]
    vs, advantages = ppo_losses.compute_gae(
        truncation=truncation, termination=(1 - data.discount) * (1 - truncation),
        rewards=data.reward * cfg.reward_scaling, values=values, bootstrap_value=bootstrap,
        lambda_=cfg.gae_lambda, discount=cfg.gamma)
    advantages = _normalized(advantages, trainer.axis_name)
    policy_extras = data.extras["policy_extras"]
    ratio = jnp.exp(dist.log_prob(logits, policy_extras["raw_action"])
                    - policy_extras["log_prob"])
    clipped = jnp.clip(ratio, 1 - cfg.clip_epsilon, 1 + cfg.clip_epsilon)
    policy_loss = -jnp.mean(jnp.minimum(ratio * advantages, clipped * advantages))
    v_loss = 0.5 * cfg.vf_coefficient * jnp.mean(jnp.square(vs - values))
    entropy_loss = -cfg.entropy_cost * jnp.mean(dist.entropy(logits, key))
    total = policy_loss + v_loss + entropy_loss
    new, old = dist.create_dist(logits), dist.create_dist(policy_extras["distribution_params"])
    return total, {"total_loss": total, "policy_loss": policy_loss, "v_loss": v_loss,
                   "entropy_loss": entropy_loss, "kl_mean": jnp.mean(new.kl_divergence(old)),
                   "policy_dist_mean_std": jnp.mean(new.scale)}


def _normalized(advantages: jax.Array, axis_name: str | None) -> jax.Array:
    """``(A - mean) / (std + 1e-8)``, the moments over all devices' (equal) shares of ``A``."""
    mean = common.pmean(jnp.mean(advantages), axis_name)
    var = common.pmean(jnp.mean(jnp.square(advantages - mean)), axis_name)
    return (advantages - mean) / (jnp.sqrt(var) + 1e-8)


def kfac_factors(trainer: PPO, params, normalizer, minibatch, key) -> dict:
    """K-FAC curvature of this minibatch (``{}`` for other optimizers).

    Policy: the true Fisher of the tanh-normal head (targets sampled from the policy itself);
    value: a unit-variance Gaussian regression, as in ACKTR (Wu et al. 2017).
    """
    if not trainer.uses_kfac:
        return {}
    from textile_mjx import optim

    obs = minibatch.observation.reshape(-1, minibatch.observation.shape[-1])
    x = running_statistics.normalize(obs, normalizer) if trainer.cfg.normalize_observations \
        else obs
    k_pol, k_val = jax.random.split(key)
    act, cfg = trainer.activation, trainer.cfg
    # a network trained by Adam gets no factors (its transformation ignores them)
    policy = _policy_factors(cfg, params.policy, x, act, k_pol) if cfg.optimizer == "kfac" \
        else {}
    value = (optim.mlp_kfac_factors(params.value, x, act,
                                    optim.gaussian_regression_sample_loss(), k_val)
             if (cfg.value_optimizer or cfg.optimizer) == "kfac" else {})
    return {"kfac_factors": ppo_losses.PPONetworkParams(policy=policy, value=value)}


def _policy_factors(cfg: PPOConfig, policy_params, x, activation, key) -> dict:
    """The policy's factors: the tanh-normal head's Fisher; with ``policy_std='free'`` the mean
    MLP's layers at the current (state-independent) scale, and the exact diagonal Fisher of
    the log-std vector, so that the whole policy step is natural and inside the KL clip."""
    from textile_mjx import optim

    if cfg.policy_std == "state":
        return optim.mlp_kfac_factors(policy_params, x, activation,
                                      optim.tanh_normal_sample_loss(), key)
    p = policy_params["params"]
    loss = optim.fixed_scale_normal_sample_loss(jnp.exp(p["log_std"]))
    # a normal's Fisher in log std is 2 per dimension, and 0 between it and the mean
    return {"params": {"MLP_0": optim.mlp_kfac_factors(p["MLP_0"], x, activation, loss, key),
                       "log_std": {"diag": 2.0 * jnp.ones_like(p["log_std"])}}}


def _iteration(trainer: PPO, state: PPOState):
    cfg, env = trainer.cfg, trainer.env
    k_pool, k_collect, k_sgd, key = jax.random.split(state.key, 4)
    pool = common.reset_pool(env, k_pool, cfg.num_envs)
    state = state._replace(env_state=common.start_envs(state.env_state, pool,
                                                       state.env_steps > 0))
    env_state, stats, data, ended = collect(trainer, state, pool, k_collect)
    normalizer = common.update_normalizer(state.normalizer, data.observation,
                                          cfg.normalize_observations, trainer.axis_name)

    def epoch(carry, k):
        params, opt_state = carry
        k_perm, k_steps = jax.random.split(k)
        perm = jax.random.permutation(k_perm, cfg.num_envs)
        batches = jax.tree_util.tree_map(
            lambda x: x[perm].reshape((cfg.num_minibatches, -1) + x.shape[1:]), data)

        def mb(carry, inp):
            params, opt_state = carry
            batch, k = inp
            params, opt_state, m = sgd_step(trainer, params, opt_state, normalizer, batch, k)
            return (params, opt_state), m

        (params, opt_state), m = jax.lax.scan(
            mb, (params, opt_state), (batches, jax.random.split(k_steps, cfg.num_minibatches)))
        return (params, opt_state), m

    (params, opt_state), m = jax.lax.scan(
        epoch, (state.params, state.opt_state), jax.random.split(k_sgd, cfg.num_epochs))
    keep = ("loss", "policy_loss", "v_loss", "entropy_loss", "kl_mean", "policy_dist_mean_std")
    metrics = {k: jnp.mean(m[k]) for k in keep}
    metrics.update(common.episode_metrics(ended, trainer.axis_name))
    metrics["step_reward"] = common.pmean(jnp.mean(data.reward), trainer.axis_name)
    env_steps = (state.env_steps
                 + cfg.num_envs * cfg.unroll_length * common.axis_size(trainer.axis_name))
    metrics["env_steps"] = env_steps
    return PPOState(params, opt_state, normalizer, env_state, stats, key, env_steps), metrics
