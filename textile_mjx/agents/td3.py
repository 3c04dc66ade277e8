"""TD3 (Fujimoto et al. 2018) and DDPG (Lillicrap et al. 2016) on the batched reach env.

TD3, "Addressing Function Approximation Error in Actor-Critic Methods": a deterministic actor
``mu(s) = tanh(MLP(s))``, twin critics with the clipped double-Q target
``y = r + gamma mask min_i Q'_i(s', a')``, target policy smoothing
``a' = clip(mu'(s') + clip(N(0, target_noise), -target_noise_clip, target_noise_clip), -1, 1)``,
and delayed updates: the actor and all target networks move once every ``policy_delay``
critic steps (Polyak rate ``tau``). Collection adds Gaussian exploration noise
``N(0, action_noise)`` to ``mu(s)``. Table 3's TD3 row: learning rate 1e-3, batches of 100,
gamma 0.99, tau 0.005, Gaussian action noise.

DDPG is the same code with one critic, ``policy_delay=1`` and no target smoothing
(:class:`DDPGConfig` has those defaults); Table 3's DDPG row equals the TD3 one. Its Gaussian
exploration noise replaces the Ornstein-Uhlenbeck process of Lillicrap et al., as Table 3 says.

The actor and critics are brax.training networks; the replay buffer, the Bellman target and
the loop are :mod:`.offpolicy`'s, shared with :mod:`.sac`. ``optimizer="kfac"`` preconditions
the critics as :mod:`.sac` does and the actor with the Gauss-Newton matrix of its action
(:func:`actor_sample_loss`); with ``axis_name`` set :func:`sgd_step` averages across devices.
The step functions (:func:`sgd_step`, the losses, :func:`target_action`,
:func:`critic_target`, the K-FAC factors) are module-level so tests call them. The pieces in
full: ``docs/notes/offpolicy.md``.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import optax
from brax.training import networks, types

from textile_mjx.agents import common, offpolicy, sac
from textile_mjx.batching import cond_any

__all__ = [
    "DDPG",
    "TD3",
    "DDPGConfig",
    "TD3Config",
    "TD3OptState",
    "TD3Params",
    "TD3State",
    "actor",
    "actor_kfac_factors",
    "actor_loss",
    "actor_sample_loss",
    "critic_kfac_factors",
    "critic_loss",
    "critic_target",
    "sgd_step",
    "target_action",
]


@dataclass(frozen=True)
class TD3Config:
    """TD3 hyperparameters (defaults: Table 3 where it gives them, else Fujimoto et al. 2018)."""

    num_envs: int = 16  # parallel envs, one step each per iteration
    batch_size: int = 100  # transitions per gradient step (Table 3)
    learning_rate: float = 1e-3  # actor and critics (Table 3)
    gamma: float = 0.99
    tau: float = 0.005  # Polyak rate of the target networks (Table 3)
    action_noise: float = 0.1  # std of the Gaussian exploration noise (action units)
    policy_delay: int = 2  # critic steps per actor + target update
    target_noise: float = 0.2  # std of the target policy smoothing noise
    target_noise_clip: float = 0.5  # ... clipped to +-this
    n_critics: int = 2  # clipped double Q over this many critics
    grad_updates_per_step: int = 16  # gradient steps per iteration (UTD = this / num_envs)
    replay_size: int = 1_000_000
    min_replay_size: int = 1_000  # warm-up transitions with uniform random actions
    reward_scaling: float = 1.0
    max_grad_norm: float | None = None
    # L2 penalty on the critics' parameters, c |theta|^2 / 2 added to their loss (its gradient
    # c theta to theirs, before the optimizer); Lillicrap et al. (2016) use 1e-2 for DDPG
    critic_weight_decay: float = 0.0
    normalize_observations: bool = True
    hidden_sizes: tuple[int, ...] = (256, 256)  # actor and each critic
    optimizer: str = "adam"  # adam | kfac (textile_mjx.optim)
    kfac: dict = dataclasses.field(default_factory=dict)  # options of optim.kfac
    updates_per_call: int = 1

    def __post_init__(self):
        offpolicy.check_offpolicy_config(self)  # policy_delay, n_critics: common.check_config
        for name in ("action_noise", "target_noise", "target_noise_clip", "critic_weight_decay"):
            if not getattr(self, name) >= 0:
                raise common.AgentConfigError(f"{name} must be >= 0, got "
                                              f"{getattr(self, name)!r}")


@dataclass(frozen=True)
class DDPGConfig(TD3Config):
    """DDPG: TD3's config with one critic, no policy delay and no target smoothing."""

    n_critics: int = 1
    policy_delay: int = 1
    target_noise: float = 0.0
    target_noise_clip: float = 0.0


class TD3Params(NamedTuple):
    """Actor and critic parameters and their targets."""

    policy: Any
    q: Any  # {'params': {'MLP_0': ..., ...}}, one MLP per critic
    target_policy: Any
    target_q: Any


class TD3OptState(NamedTuple):
    """Optimizer states of the actor and the critics."""

    policy: Any
    q: Any


class TD3State(NamedTuple):
    """Everything one TD3/DDPG run carries from update to update (a pytree; vmap over seeds)."""

    params: TD3Params
    opt_state: TD3OptState
    normalizer: Any
    buffer: offpolicy.ReplayState
    env_state: Any
    stats: common.EpisodeStats
    key: jax.Array
    env_steps: jax.Array  # env transitions collected so far (all envs)
    grad_steps: jax.Array  # critic gradient steps taken so far (the policy delay counts these)


class TD3:
    """TD3 trainer following :class:`textile_mjx.agents.common.Trainer` (DDPG by config)."""

    default_config = TD3Config

    def __init__(self, env, cfg: TD3Config | None = None, axis_name: str | None = None):
        cfg = cfg or self.default_config()
        self.env, self.cfg, self.axis_name = env, cfg, axis_name
        # kept so that the K-FAC factors see exactly the networks' inputs (relu: brax's
        # default for both networks, stated so that it cannot drift)
        self.preprocess = offpolicy.observation_preprocessor(cfg.normalize_observations)
        self.activation = jax.nn.relu
        self.policy_network = networks.make_policy_network(
            env.action_size, env.observation_size, preprocess_observations_fn=self.preprocess,
            hidden_layer_sizes=cfg.hidden_sizes, activation=self.activation)
        self.q_network = networks.make_q_network(
            env.observation_size, env.action_size, preprocess_observations_fn=self.preprocess,
            hidden_layer_sizes=cfg.hidden_sizes, activation=self.activation,
            n_critics=cfg.n_critics)
        self.policy_optimizer = common.make_optimizer(cfg.optimizer, cfg.learning_rate,
                                                      cfg.max_grad_norm, **cfg.kfac)
        self.q_optimizer = common.make_optimizer(cfg.optimizer, cfg.learning_rate,
                                                 cfg.max_grad_norm, **cfg.kfac)
        if cfg.critic_weight_decay:
            self.q_optimizer = optax.chain(
                optax.with_extra_args_support(optax.add_decayed_weights(cfg.critic_weight_decay)),
                self.q_optimizer)
        self.env_steps_per_update = cfg.updates_per_call * cfg.num_envs

    # -------------------------------------------------------------------- Trainer protocol
    def init(self, key: jax.Array) -> TD3State:
        cfg = self.cfg
        k_pol, k_q, key = common.init_keys(key, self.axis_name)
        policy = self.policy_network.init(k_pol)
        q = self.q_network.init(k_q)
        params = TD3Params(policy, q, policy, q)
        opt_state = TD3OptState(self.policy_optimizer.init(policy), self.q_optimizer.init(q))
        return TD3State(params, opt_state, common.init_normalizer(self.env.observation_size),
                        offpolicy.replay_init(offpolicy.dummy_transition(self.env),
                                              cfg.replay_size),
                        common.unstarted_envs(self.env, cfg.num_envs),
                        common.EpisodeStats.zeros(cfg.num_envs), key,
                        jnp.zeros((), jnp.int32), jnp.zeros((), jnp.int32))

    def update(self, state: TD3State) -> tuple[TD3State, dict[str, jax.Array]]:
        return offpolicy.offpolicy_update(self, state)

    def policy_params(self, state: TD3State):
        return (state.normalizer, state.params.policy)

    def make_policy(self, params, deterministic: bool = True):
        """``fn(obs, key) -> action``: ``mu(s)``, plus clipped exploration noise if not
        ``deterministic``."""
        normalizer, policy = params
        if deterministic:
            return lambda obs, key: actor(self, policy, normalizer, obs)
        return lambda obs, key: _noisy(self, policy, normalizer, obs, key)

    # -------------------------------------------------------------------- loop hooks
    def explore(self, params: TD3Params, normalizer, obs: jax.Array, key: jax.Array):
        """Collection action: ``clip(mu(s) + N(0, action_noise), -1, 1)``."""
        return _noisy(self, params.policy, normalizer, obs, key)

    def sgd_step(self, params, opt_state, normalizer, batch, key, step):
        return sgd_step(self, params, opt_state, normalizer, batch, key, step)


class DDPG(TD3):
    """DDPG trainer: :class:`TD3` with :class:`DDPGConfig` defaults."""

    default_config = DDPGConfig


# ------------------------------------------------------------------------- networks / losses
def actor(trainer: TD3, policy_params, normalizer, obs: jax.Array) -> jax.Array:
    """The deterministic action ``mu(s) = tanh(MLP(s))`` in ``[-1, 1]``."""
    return jnp.tanh(trainer.policy_network.apply(normalizer, policy_params, obs))


def _noisy(trainer: TD3, policy_params, normalizer, obs, key):
    mu = actor(trainer, policy_params, normalizer, obs)
    noise = trainer.cfg.action_noise * jax.random.normal(key, mu.shape, mu.dtype)
    return jnp.clip(mu + noise, -1.0, 1.0)


def target_action(trainer: TD3, target_policy_params, normalizer, next_obs: jax.Array,
                  key: jax.Array) -> jax.Array:
    """Target policy smoothing: ``clip(mu'(s') + clip(eps, -c, c), -1, 1)``,
    ``eps ~ N(0, target_noise)``, ``c = target_noise_clip`` (Fujimoto et al. 2018, Eq 15)."""
    cfg = trainer.cfg
    mu = actor(trainer, target_policy_params, normalizer, next_obs)
    noise = jnp.clip(cfg.target_noise * jax.random.normal(key, mu.shape, mu.dtype),
                     -cfg.target_noise_clip, cfg.target_noise_clip)
    return jnp.clip(mu + noise, -1.0, 1.0)


def critic_target(trainer: TD3, target_policy_params, target_q_params, normalizer,
                  batch: types.Transition, key: jax.Array) -> jax.Array:
    """Clipped double-Q target ``r + gamma mask min_i Q'_i(s', a')`` with the smoothed
    :func:`target_action` (one critic: the plain DDPG target)."""
    cfg = trainer.cfg
    next_action = target_action(trainer, target_policy_params, normalizer,
                                batch.next_observation, key)
    next_q = trainer.q_network.apply(normalizer, target_q_params, batch.next_observation,
                                     next_action)
    return jax.lax.stop_gradient(offpolicy.td_target(batch, jnp.min(next_q, axis=-1),
                                                     cfg.gamma, cfg.reward_scaling))


def critic_loss(q_params, trainer: TD3, target_policy_params, target_q_params, normalizer,
                batch: types.Transition, key: jax.Array):
    """Regression of every critic onto :func:`critic_target`; aux: mean Q(s, a)."""
    target = critic_target(trainer, target_policy_params, target_q_params, normalizer, batch,
                           key)
    q = trainer.q_network.apply(normalizer, q_params, batch.observation, batch.action)
    return offpolicy.critic_regression_loss(q, target), jnp.mean(q)


def actor_loss(policy_params, trainer: TD3, q_params, normalizer, batch: types.Transition):
    """Deterministic policy gradient objective ``-mean Q_1(s, mu(s))`` (the first critic)."""
    action = actor(trainer, policy_params, normalizer, batch.observation)
    q = trainer.q_network.apply(normalizer, q_params, batch.observation, action)
    return -jnp.mean(q[..., 0])


# ------------------------------------------------------------------------- step functions
def actor_sample_loss():
    """K-FAC sample loss of the deterministic actor: a unit-variance Gaussian on the action.

    A deterministic policy has no predictive distribution, so there is no Fisher; its
    Gauss-Newton stand-in is ``E[Jᵀ J]``, ``J`` the Jacobian of the output with respect to the
    parameters, which a unit-variance Gaussian regression on that output gives. The output taken
    is the action ``mu(s) = tanh(z)`` (post-tanh), not the MLP's ``z``: the action is what the
    critic (and so the actor loss) sees, and the ``KL`` bound of ``kfac(kl_clip=...)`` then
    bounds ``½ E||Δmu(s)||²``, a trust region in action units. Pre-tanh it would bound ``Δz``,
    and a saturated unit, where a large ``Δz`` barely moves the action, would count as much as
    an unsaturated one. In the output space the matrix is ``diag(1 - tanh²(z))²`` where
    pre-tanh it is the identity; ``damping`` keeps the saturated directions invertible.
    """
    from textile_mjx import optim

    regression = optim.gaussian_regression_sample_loss()
    return lambda z, key: regression(jnp.tanh(z), key)


def actor_kfac_factors(trainer: TD3, policy_params, normalizer, batch, key) -> dict:
    """Curvature statistics of the deterministic actor for K-FAC (``{}`` for other optimizers):
    the Gauss-Newton matrix of the action (:func:`actor_sample_loss`) at the batch's
    observations, the factor pytree mirroring the actor's params."""
    if trainer.cfg.optimizer != "kfac":
        return {}
    from textile_mjx import optim

    x = trainer.preprocess(batch.observation, normalizer)
    return {"kfac_factors": optim.mlp_kfac_factors(policy_params, x, trainer.activation,
                                                   actor_sample_loss(), key)}


def critic_kfac_factors(trainer: TD3, q_params, normalizer, batch, key) -> dict:
    """Curvature statistics of the critics for K-FAC (``{}`` for other optimizers): unit-variance
    Gaussian regressions on ``concat(normalised obs, action)`` (:func:`sac.q_kfac_factors`)."""
    return sac.critic_kfac_factors(trainer, q_params, normalizer, batch, key)


def sgd_step(trainer: TD3, params: TD3Params, opt_state: TD3OptState, normalizer,
             batch: types.Transition, key: jax.Array, step):
    """One critic step; on every ``policy_delay``-th one (``(step + 1) % policy_delay == 0``,
    ``step`` counting critic steps from 0) also one actor step and the Polyak update of both
    targets. On the other steps the actor, its optimizer state and the targets stay as they are.

    Returns ``(params, opt_state, metrics)``; ``actor_loss`` is at the pre-step actor on every
    step, ``actor_updated`` is 1.0 where the actor moved. Data-parallel, ``batch`` is this
    device's share; the gradients, factors and metrics are the means over the devices.
    """
    cfg, axis = trainer.cfg, trainer.axis_name
    k_target, k_fc, k_fa = jax.random.split(key, 3)
    (c_loss, q_mean), q_grads = jax.value_and_grad(critic_loss, has_aux=True)(
        params.q, trainer, params.target_policy, params.target_q, normalizer, batch, k_target)
    extra = critic_kfac_factors(trainer, params.q, normalizer, batch, k_fc)
    q_grads, extra = common.pmean((q_grads, extra), axis)
    updates, q_opt = trainer.q_optimizer.update(q_grads, opt_state.q, params.q, **extra)
    q = optax.apply_updates(params.q, updates)

    def delayed(policy, p_opt, target_policy, target_q, q, normalizer, batch, k_fa):
        p_grads = jax.grad(actor_loss)(policy, trainer, q, normalizer, batch)
        extra = actor_kfac_factors(trainer, policy, normalizer, batch, k_fa)
        p_grads, extra = common.pmean((p_grads, extra), axis)
        updates, p_opt = trainer.policy_optimizer.update(p_grads, p_opt, policy, **extra)
        policy = optax.apply_updates(policy, updates)
        return (policy, p_opt, offpolicy.polyak(target_policy, policy, cfg.tau),
                offpolicy.polyak(target_q, q, cfg.tau))

    # a cond that stays one under the trainers' vmap over seeds (a select would take the
    # actor step, K-FAC's refresh included, on every critic step)
    update_actor = (jnp.asarray(step) + 1) % cfg.policy_delay == 0
    held = (params.policy, opt_state.policy, params.target_policy, params.target_q)
    policy, p_opt, target_policy, target_q = cond_any(delayed)(
        update_actor, (*held, q, normalizer, batch, k_fa), held)
    a_loss = actor_loss(params.policy, trainer, q, normalizer, batch)
    metrics = common.pmean({"critic_loss": c_loss, "actor_loss": a_loss, "q_mean": q_mean,
                            "actor_updated": update_actor.astype(jnp.float32)}, axis)
    return TD3Params(policy, q, target_policy, target_q), TD3OptState(p_opt, q_opt), metrics
