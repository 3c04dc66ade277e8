"""PPO's optimizer wiring: one transformation per network when they differ, and the step each
network then takes (K-FAC for the policy, Adam for the value network)."""

from __future__ import annotations

import jax
import numpy as np
import optax
import pytest
from test_agents_offpolicy import PointEnv  # noqa: E402  (the tiny env of the agent tests)

from textile_mjx.agents import AgentConfigError, common, ppo
from textile_mjx.optim import ScaleByKFACState

TINY = {"num_envs": 4, "unroll_length": 4, "batch_size": 8, "policy_hidden_sizes": (8,),
        "value_hidden_sizes": (8,), "max_grad_norm": None}


def _first_step(cfg: ppo.PPOConfig):
    trainer = ppo.PPO(PointEnv(), cfg)
    state = trainer.init(jax.random.PRNGKey(1))
    pool = common.reset_pool(trainer.env, jax.random.PRNGKey(2), cfg.num_envs)
    batch = ppo.collect(trainer, state, pool, jax.random.PRNGKey(3))[2]
    normalizer = common.update_normalizer(state.normalizer, batch.observation)
    params, opt_state, metrics = jax.jit(lambda *a: ppo.sgd_step(trainer, *a))(
        state.params, state.opt_state, normalizer, batch, jax.random.PRNGKey(4))
    return state.params, params, opt_state, metrics


def _leaves(tree):
    return [np.asarray(x) for x in jax.tree_util.tree_leaves(tree)]


def test_kfac_policy_with_adam_value_network():
    lr_v = 1e-3
    start, params, opt_state, metrics = _first_step(ppo.PPOConfig(
        **TINY, optimizer="kfac", learning_rate=0.25, value_optimizer="adam",
        value_learning_rate=lr_v, kfac={"kl_clip": 1e-3, "damping": 1e-2}))
    assert all(np.isfinite(v) for v in jax.device_get(metrics).values())
    policy_state, value_state = opt_state
    assert any(isinstance(s, ScaleByKFACState) for s in jax.tree_util.tree_leaves(
        policy_state, is_leaf=lambda s: isinstance(s, ScaleByKFACState)))
    assert isinstance(value_state[0], optax.ScaleByAdamState)
    # Adam's first step moves every parameter with a nonzero gradient by lr (|g| >> eps)
    steps = np.concatenate([np.abs(a - b).ravel() for a, b in zip(
        _leaves(params.value), _leaves(start.value), strict=True)])
    moved = steps[steps > 0]
    assert moved.size > 0.9 * steps.size
    np.testing.assert_allclose(np.median(moved), lr_v, rtol=1e-3)
    # the policy's K-FAC step is bounded by its KL clip, not Adam's lr per parameter
    policy_steps = np.concatenate([np.abs(a - b).ravel() for a, b in zip(
        _leaves(params.policy), _leaves(start.policy), strict=True)])
    assert policy_steps.max() > 0 and not np.allclose(policy_steps[policy_steps > 0], 0.25)


def _adam_states(state):
    return [s for s in jax.tree_util.tree_leaves(
        state, is_leaf=lambda s: isinstance(s, optax.ScaleByAdamState))
        if isinstance(s, optax.ScaleByAdamState)]


def test_one_adam_for_both_unless_they_differ():
    same = ppo.PPO(PointEnv(), ppo.PPOConfig(**TINY))
    params = same.init(jax.random.PRNGKey(0)).params
    (adam,) = _adam_states(same.optimizer.init(params))
    assert isinstance(adam.mu, type(params))  # one Adam over (policy, value)
    split = ppo.PPO(PointEnv(), ppo.PPOConfig(**TINY, value_learning_rate=1e-3))
    policy, value = (_adam_states(s) for s in split.optimizer.init(params))
    assert jax.tree_util.tree_structure(policy[0].mu) == \
        jax.tree_util.tree_structure(params.policy)
    assert jax.tree_util.tree_structure(value[0].mu) == jax.tree_util.tree_structure(params.value)
    assert not same.uses_kfac and not split.uses_kfac


@pytest.mark.parametrize("bad, match", [({"value_optimizer": "sgd"}, "value_optimizer"),
                                        ({"value_learning_rate": 0.0}, "value_learning_rate")])
def test_bad_value_optimizer_options_are_named(bad, match):
    with pytest.raises(AgentConfigError, match=match):
        ppo.PPOConfig(**TINY, **bad)


def test_free_std_policy_keeps_a_state_independent_scale():
    """policy_std='free': the scale is exp(log_std) for every observation; K-FAC gets the mean
    MLP's factors and the log-std vector's exact diagonal Fisher (2 per dimension)."""
    cfg = ppo.PPOConfig(**TINY, policy_std="free", init_std=0.5, optimizer="kfac",
                        learning_rate=0.25, kfac={"kl_clip": 1e-3, "damping": 1e-2})
    start, params, _, metrics = _first_step(cfg)
    assert all(np.isfinite(v) for v in jax.device_get(metrics).values())
    p0 = start.policy["params"]
    np.testing.assert_allclose(p0["log_std"], np.log(0.5) * np.ones(2), rtol=1e-6)
    trainer = ppo.PPO(PointEnv(), cfg)
    obs = jax.random.normal(jax.random.PRNGKey(0), (5, 3))
    dist = trainer.networks.parametric_action_distribution.create_dist(
        trainer.networks.policy_network.apply(common.init_normalizer(3), start.policy, obs))
    np.testing.assert_allclose(dist.scale, 0.5 * np.ones((5, 2)), rtol=1e-6)
    factors = ppo._policy_factors(cfg, start.policy, obs, trainer.activation,
                                  jax.random.PRNGKey(1))
    assert set(factors["params"]) == {"MLP_0", "log_std"}
    np.testing.assert_array_equal(factors["params"]["log_std"]["diag"], [2.0, 2.0])
    assert factors["params"]["MLP_0"]["hidden_1"]["G"].shape == (2, 2)
    assert not np.allclose(params.policy["params"]["log_std"], p0["log_std"])


@pytest.mark.parametrize("bad, match", [({"policy_std": "state_dependent"}, "policy_std"),
                                        ({"init_std": 0.0}, "init_std")])
def test_bad_policy_std_options_are_named(bad, match):
    with pytest.raises(AgentConfigError, match=match):
        ppo.PPOConfig(**TINY, **bad)


def test_kfac_options_under_adam_are_not_dropped_silently():
    with pytest.warns(UserWarning, match=r"K-FAC options \['kl_clip'\] are not used"):
        ppo.PPO(PointEnv(), ppo.PPOConfig(**TINY, kfac={"kl_clip": 1e-3}))
    with pytest.warns(UserWarning, match=r"\['damping'\]"):
        ppo.PPO(PointEnv(), ppo.PPOConfig(**TINY, optimizer="kfac", value_optimizer="adam",
                                          value_kfac={"damping": 0.1}))
