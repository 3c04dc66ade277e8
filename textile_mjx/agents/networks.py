"""A PPO policy whose standard deviation does not depend on the state.

brax's default PPO policy (``make_ppo_networks``, ``distribution_type='tanh_normal'``) is one
MLP that outputs ``concat(loc, raw_scale)``: the action noise is a function of the observation.
The PPO of Schulman et al. 2017, stable-baselines3 (the paper's stack) and ACKTR's
continuous-control policies instead learn the mean with an MLP and the log standard deviation
as a free vector. :func:`make_free_std_ppo_networks` builds that policy in brax's
``PPONetworks`` container, with the same tanh squashing of the sampled action, so the PPO
loss, the inference function and the checkpoints work unchanged:

    params = {'params': {'MLP_0': {'hidden_0': ..., ...}, 'log_std': (action_size,)}}
    output = concat(loc, broadcast(log_std))          scale = exp(log_std)

K-FAC (:func:`textile_mjx.optim.kfac`) preconditions the mean MLP's dense layers at the
current scale. The Fisher of a normal with respect to ``log_std`` is ``2 I`` whatever the state
(and zero between ``log_std`` and the mean), so PPO passes it to K-FAC as the exact diagonal
factor of the vector (``{'diag': 2}``): its step is natural too and counts in the KL clip.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence

import jax
import jax.numpy as jnp
from brax.training import distribution, networks
from brax.training.agents.ppo import networks as ppo_networks
from flax import linen

__all__ = ["FreeStdPolicy", "LogStdTanhDistribution", "make_free_std_ppo_networks"]


class LogStdTanhDistribution(distribution.NormalTanhDistribution):
    """brax's tanh-squashed normal, parametrised by ``concat(loc, log_std)``."""

    def create_dist(self, parameters):
        log_std = jnp.split(parameters, 2, axis=-1)[1]
        dist = super().create_dist(parameters)  # brax's normal, with its softplus scale
        return type(dist)(loc=dist.loc, scale=jnp.exp(log_std))


class FreeStdPolicy(linen.Module):
    """``concat(MLP(obs), log_std)``: an MLP mean and a free, state-independent log std."""

    action_size: int
    hidden_layer_sizes: Sequence[int]
    activation: Callable[[jax.Array], jax.Array]
    init_std: float

    @linen.compact
    def __call__(self, obs: jax.Array) -> jax.Array:
        loc = networks.MLP(layer_sizes=[*self.hidden_layer_sizes, self.action_size],
                           activation=self.activation, name="MLP_0")(obs)
        log_std = self.param("log_std", linen.initializers.constant(math.log(self.init_std)),
                             (self.action_size,))
        return jnp.concatenate([loc, jnp.broadcast_to(log_std, loc.shape)], axis=-1)


def make_free_std_ppo_networks(observation_size: int, action_size: int, *,
                               preprocess_observations_fn, activation,
                               policy_hidden_layer_sizes: Sequence[int],
                               value_hidden_layer_sizes: Sequence[int],
                               init_std: float) -> ppo_networks.PPONetworks:
    """brax ``PPONetworks`` with a :class:`FreeStdPolicy` (value network as brax builds it)."""
    if not init_std > 0:
        raise ValueError(f"init_std must be > 0, got {init_std!r}")
    module = FreeStdPolicy(action_size, tuple(policy_hidden_layer_sizes), activation, init_std)
    dummy = jnp.zeros((1, observation_size))

    def apply(processor_params, policy_params, obs):
        return module.apply(policy_params, preprocess_observations_fn(obs, processor_params))

    policy = networks.FeedForwardNetwork(init=lambda key: module.init(key, dummy), apply=apply)
    value = networks.make_value_network(
        observation_size, preprocess_observations_fn=preprocess_observations_fn,
        hidden_layer_sizes=value_hidden_layer_sizes, activation=activation,
        kernel_init=jax.nn.initializers.lecun_uniform())  # make_ppo_networks' default
    return ppo_networks.PPONetworks(
        policy_network=policy, value_network=value,
        parametric_action_distribution=LogStdTanhDistribution(event_size=action_size))
