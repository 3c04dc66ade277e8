"""Off-policy trainers (SAC, DDPG, TD3): losses and targets by hand, the replay buffer, the
policy delay and target smoothing, the temperature, and whole updates on the reach env.

The loss-level tests and most loop tests use a tiny point env (compiles in seconds); the
reach env (``reach_ea``) is compiled for SAC's vmapped run (DDPG's and TD3's: slow set).
"""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp
import numpy as np
import optax
import pytest
from brax.envs.base import State
from brax.training import types

from textile_mjx import envs
from textile_mjx.agents import (
    AgentConfigError,
    common,
    config_class,
    make_trainer,
    offpolicy,
    sac,
    td3,
)

ALGOS = ("sac", "ddpg", "td3")
TINY = dict(num_envs=4, batch_size=16, hidden_sizes=(16, 16), replay_size=64, min_replay_size=8,
            grad_updates_per_step=2, updates_per_call=3)
LEARNER_KEYS = {"sac": ("critic_loss", "actor_loss", "alpha", "alpha_loss", "q_mean"),
                "ddpg": ("critic_loss", "actor_loss", "q_mean"),
                "td3": ("critic_loss", "actor_loss", "q_mean")}
COMMON_KEYS = ("success", "collision", "episode_return", "episode_length", "episodes",
               "success_from_a", "episode_return_from_a", "episodes_from_a",
               "step_reward", "env_steps")


# ----------------------------------------------------------------------------- a tiny env
class PointEnv:
    """A point in the plane moved by ``0.2 a``; success within 0.1 of the origin, collision
    beyond 1.5, time limit ``episode_length``. Reward ``-|x|`` (+5 on success)."""

    observation_size = 3
    action_size = 2

    def __init__(self, episode_length: int = 5):
        self.episode_length = episode_length

    def _obs(self, pos, t):
        return jnp.concatenate([pos, t[None] / self.episode_length])

    def reset(self, rng):
        pos = jax.random.uniform(rng, (2,), minval=-1.0, maxval=1.0)
        t = jnp.zeros(())
        zero = jnp.zeros(())
        return State(pipeline_state=None, obs=self._obs(pos, t), reward=zero, done=zero,
                     metrics={"success": zero, "collision": zero},
                     info={"pos": pos, "t": t, "truncation": zero})

    def step(self, state, action):
        pos = state.info["pos"] + 0.2 * action
        t = state.info["t"] + 1.0
        dist = jnp.linalg.norm(pos)
        success, collision = dist < 0.1, dist > 1.5
        terminal = success | collision
        timeout = t >= self.episode_length
        f = functools.partial(jnp.asarray, dtype=jnp.float32)
        return State(pipeline_state=None, obs=self._obs(pos, t), reward=-dist + 5.0 * success,
                     done=f(terminal | timeout),
                     metrics={"success": f(success), "collision": f(collision)},
                     info={"pos": pos, "t": t, "truncation": f(timeout & ~terminal)})


@pytest.fixture(scope="module")
def point_env():
    return PointEnv()


@pytest.fixture(scope="module")
def reach_env(cell):
    return envs.make("reach_ea", cell=cell)


def _trainer(name, env, **changes):
    return make_trainer(name, env, config_class(name)(**{**TINY, **changes}))


def _batch(env, n, key, discount=None, truncation=None, reward=None):
    """A random transition batch of ``n`` with optional fixed discount/truncation/reward."""
    ks = jax.random.split(key, 4)
    obs = jax.random.normal(ks[0], (n, env.observation_size))
    nxt = jax.random.normal(ks[1], (n, env.observation_size))
    act = jax.random.uniform(ks[2], (n, env.action_size), minval=-1.0, maxval=1.0)
    rew = jax.random.normal(ks[3], (n,)) if reward is None else jnp.asarray(reward, jnp.float32)
    disc = jnp.ones(n) if discount is None else jnp.asarray(discount, jnp.float32)
    trunc = jnp.zeros(n) if truncation is None else jnp.asarray(truncation, jnp.float32)
    return types.Transition(observation=obs, action=act, reward=rew, discount=disc,
                            next_observation=nxt,
                            extras={"state_extras": {"truncation": trunc}})


def _leaves_close(a, b, **kw):
    return all(np.allclose(x, y, **kw) for x, y in zip(jax.tree_util.tree_leaves(a),
                                                      jax.tree_util.tree_leaves(b),
                                                      strict=True))


def _init_norm(env):
    return common.init_normalizer(env.observation_size)


# ----------------------------------------------------------------------------- configs
def test_defaults_follow_table_3():
    s, d, t = sac.SACConfig(), td3.DDPGConfig(), td3.TD3Config()
    assert (s.learning_rate, s.batch_size, s.gamma, s.tau) == (3e-4, 256, 0.99, 0.005)
    for c in (d, t):
        assert (c.learning_rate, c.batch_size, c.gamma, c.tau) == (1e-3, 100, 0.99, 0.005)
        assert c.action_noise == 0.1
    assert (t.n_critics, t.policy_delay, t.target_noise, t.target_noise_clip) == (2, 2, 0.2, 0.5)
    assert (d.n_critics, d.policy_delay, d.target_noise) == (1, 1, 0.0)
    assert s.target_entropy is None


@pytest.mark.parametrize("name, changes", [
    ("sac", {"tau": 0.0}), ("sac", {"min_replay_size": 100, "replay_size": 50}),
    ("sac", {"replay_size": 2, "num_envs": 4}), ("sac", {"init_alpha": 0.0}),
    ("sac", {"alpha_learning_rate": 0.0}),
    ("sac", {"grad_updates_per_step": 0}), ("sac", {"target_entropy": float("nan")}),
    ("sac", {"optimizer": "sgd"}), ("td3", {"policy_delay": 0}), ("td3", {"n_critics": 0}),
    ("td3", {"target_noise": -0.1}), ("ddpg", {"action_noise": -1.0}),
    ("ddpg", {"batch_size": 0}), ("td3", {"hidden_sizes": ()}),
    ("ddpg", {"critic_weight_decay": -0.01}),
])
def test_bad_config_raises_named_error(name, changes):
    with pytest.raises(AgentConfigError):
        config_class(name)(**changes)


def test_registry_and_default_configs(point_env):
    assert isinstance(make_trainer("sac", point_env), sac.SAC)
    ddpg = make_trainer("ddpg", point_env)
    assert type(ddpg) is td3.DDPG and isinstance(ddpg.cfg, td3.DDPGConfig)
    t = make_trainer("td3", point_env)
    assert type(t) is td3.TD3 and type(t.cfg) is td3.TD3Config
    assert make_trainer("sac", point_env).target_entropy == -point_env.action_size
    assert _trainer("sac", point_env, target_entropy=1.5).target_entropy == 1.5


def test_network_layouts(point_env):
    s = _trainer("sac", point_env)
    q = s.networks.q_network.init(jax.random.PRNGKey(0))
    assert set(q["params"]) == {"MLP_0", "MLP_1"}  # twin critics
    pol = s.networks.policy_network.init(jax.random.PRNGKey(0))
    assert pol["params"]["hidden_2"]["kernel"].shape == (16, 2 * point_env.action_size)
    for name, n in (("ddpg", 1), ("td3", 2)):
        t = _trainer(name, point_env)
        q = t.q_network.init(jax.random.PRNGKey(0))
        assert set(q["params"]) == {f"MLP_{i}" for i in range(n)}
        out = t.q_network.apply(_init_norm(point_env), q, jnp.zeros((5, 3)), jnp.zeros((5, 2)))
        assert out.shape == (5, n)


# ----------------------------------------------------------------------------- replay buffer
def test_ring_buffer_wraps_and_samples_valid_slots():
    buf = offpolicy.replay_init({"x": jnp.zeros(()), "y": jnp.zeros(2)}, 5)
    buf = offpolicy.replay_insert(buf, {"x": jnp.arange(1.0, 4.0), "y": jnp.ones((3, 2))})
    assert int(buf.size) == 3 and int(buf.position) == 3
    # only the 3 valid slots are drawn
    got = offpolicy.replay_sample(buf, jax.random.PRNGKey(0), 200)["x"]
    assert set(np.unique(got).tolist()) == {1.0, 2.0, 3.0}
    buf = offpolicy.replay_insert(buf, {"x": jnp.arange(4.0, 8.0), "y": jnp.ones((4, 2))})
    # 7 inserted into 5 slots: 1 and 2 overwritten by 6 and 7
    np.testing.assert_array_equal(buf.data["x"], [6.0, 7.0, 3.0, 4.0, 5.0])
    assert int(buf.size) == 5 and int(buf.position) == 2
    got = offpolicy.replay_sample(buf, jax.random.PRNGKey(1), 500)["x"]
    assert set(np.unique(got).tolist()) == {3.0, 4.0, 5.0, 6.0, 7.0}


def test_ring_buffer_vmaps():
    bufs = jax.vmap(lambda _: offpolicy.replay_init(jnp.zeros(()), 4))(jnp.arange(2))
    batch = jnp.array([[1.0, 2.0, 3.0], [10.0, 20.0, 30.0]])
    bufs = jax.vmap(offpolicy.replay_insert)(bufs, batch)
    bufs = jax.vmap(offpolicy.replay_insert)(bufs, batch + 1.0)
    # second insert writes slots 3, 0, 1
    np.testing.assert_array_equal(bufs.data, [[3.0, 4.0, 3.0, 2.0], [21.0, 31.0, 30.0, 11.0]])
    np.testing.assert_array_equal(bufs.size, [4, 4])


# ----------------------------------------------------------------------------- Bellman targets
def test_episode_metrics_by_hand_and_apart_for_episodes_from_a():
    ended = common.EndedEpisodes(
        done=jnp.array([1.0, 1.0, 0.0, 1.0]), ret=jnp.array([2.0, 4.0, 9.0, 6.0]),
        length=jnp.array([3.0, 5.0, 7.0, 9.0]), success=jnp.array([1.0, 0.0, 0.0, 1.0]),
        collision=jnp.array([0.0, 1.0, 0.0, 0.0]), from_a=jnp.array([1.0, 0.0, 0.0, 1.0]))
    m = {k: float(v) for k, v in common.episode_metrics(ended).items()}
    assert m["episodes"] == 3 and m["episode_return"] == 4.0
    np.testing.assert_allclose([m["episode_length"], m["success"], m["collision"]],
                               [17 / 3, 2 / 3, 1 / 3], rtol=1e-6)
    assert m["episodes_from_a"] == 2 and m["episode_return_from_a"] == 4.0
    assert (m["episode_length_from_a"], m["success_from_a"], m["collision_from_a"]) == (6, 1, 0)
    none = common.episode_metrics(ended._replace(done=jnp.zeros(4), from_a=jnp.zeros(4)))
    assert all(np.isfinite(float(v)) for v in none.values()) and float(none["episodes"]) == 0


def test_auto_reset_step_counts_exploring_starts_apart():
    """An env whose state flags ``info["explore_start"]``: its ended episodes are not from A."""

    class Flagged(PointEnv):
        def reset(self, rng):
            s = super().reset(rng)
            return s.replace(info={**s.info, "explore_start": (s.info["pos"][0] > 0) * 1.0})

        def step(self, state, action):
            s = super().step(state, action)
            return s.replace(info={**s.info, "explore_start": state.info["explore_start"]})

    env = Flagged(episode_length=1)
    state = common.reset_pool(env, jax.random.PRNGKey(0), 64)
    stats = common.EpisodeStats(jnp.zeros(64), jnp.zeros(64))
    _, _, _, ended = common.auto_reset_step(env, state, jnp.zeros((64, 2)), state, stats)
    np.testing.assert_array_equal(ended.done, np.ones(64))
    np.testing.assert_array_equal(ended.from_a, np.asarray(state.info["pos"][:, 0] <= 0) * 1.0)
    # an env without the flag: every episode is from A
    plain_env = PointEnv(episode_length=1)
    pool = common.reset_pool(plain_env, jax.random.PRNGKey(0), 64)
    _, _, _, plain = common.auto_reset_step(plain_env, pool, jnp.zeros((64, 2)), pool, stats)
    np.testing.assert_array_equal(plain.from_a, plain.done)


def test_bootstrap_mask_and_td_target_by_hand(point_env):
    # rows: running, terminal (collision/success), time-limit truncation
    b = _batch(point_env, 3, jax.random.PRNGKey(0), discount=[1.0, 0.0, 0.0],
               truncation=[0.0, 0.0, 1.0], reward=[1.0, 2.0, 3.0])
    np.testing.assert_array_equal(offpolicy.bootstrap_mask(b), [1.0, 0.0, 1.0])
    v = jnp.array([10.0, 20.0, 30.0])
    got = offpolicy.td_target(b, v, gamma=0.9, reward_scaling=2.0)
    np.testing.assert_allclose(got, [2.0 + 0.9 * 10.0, 4.0, 6.0 + 0.9 * 30.0], rtol=1e-6)


def test_ddpg_critic_target_by_hand(point_env):
    t = _trainer("ddpg", point_env, gamma=0.9)
    pol = t.policy_network.init(jax.random.PRNGKey(1))
    q = t.q_network.init(jax.random.PRNGKey(2))
    norm = _init_norm(point_env)
    b = _batch(point_env, 3, jax.random.PRNGKey(3), discount=[1.0, 0.0, 0.0],
               truncation=[0.0, 0.0, 1.0], reward=[1.0, 2.0, 3.0])
    a_next = jnp.tanh(t.policy_network.apply(norm, pol, b.next_observation))
    q_next = np.asarray(t.q_network.apply(norm, q, b.next_observation, a_next))[:, 0]
    expect = [1.0 + 0.9 * q_next[0], 2.0, 3.0 + 0.9 * q_next[2]]
    got = td3.critic_target(t, pol, q, norm, b, jax.random.PRNGKey(4))
    np.testing.assert_allclose(got, expect, rtol=1e-5, atol=1e-6)


def test_td3_target_is_min_of_twin_critics(point_env):
    t = _trainer("td3", point_env, gamma=0.5, target_noise=0.0)
    pol = t.policy_network.init(jax.random.PRNGKey(1))
    q = t.q_network.init(jax.random.PRNGKey(2))
    norm = _init_norm(point_env)
    b = _batch(point_env, 8, jax.random.PRNGKey(3))
    a_next = jnp.tanh(t.policy_network.apply(norm, pol, b.next_observation))
    q_next = t.q_network.apply(norm, q, b.next_observation, a_next)
    assert not np.allclose(q_next[:, 0], q_next[:, 1])
    got = td3.critic_target(t, pol, q, norm, b, jax.random.PRNGKey(4))
    np.testing.assert_allclose(got, b.reward + 0.5 * jnp.min(q_next, axis=-1), rtol=1e-5)


def test_sac_target_uses_next_state_only_when_not_terminal(point_env):
    s = _trainer("sac", point_env, gamma=0.9, reward_scaling=3.0)
    pol = s.networks.policy_network.init(jax.random.PRNGKey(1))
    q = s.networks.q_network.init(jax.random.PRNGKey(2))
    norm, key = _init_norm(point_env), jax.random.PRNGKey(4)
    b = _batch(point_env, 3, jax.random.PRNGKey(3), discount=[1.0, 0.0, 0.0],
               truncation=[0.0, 0.0, 1.0], reward=[1.0, 2.0, 3.0])
    moved = b._replace(next_observation=b.next_observation + 5.0)
    y = sac.soft_target(s, pol, q, 0.5, norm, b, key)
    y_moved = sac.soft_target(s, pol, q, 0.5, norm, moved, key)
    assert float(y[1]) == pytest.approx(6.0)  # terminal: reward_scaling * r
    assert float(y_moved[1]) == pytest.approx(6.0)
    assert abs(float(y[0] - y_moved[0])) > 1e-4  # running: bootstraps from s'
    assert abs(float(y[2] - y_moved[2])) > 1e-4  # truncated: bootstraps from s' too
    # by hand: 3 r + 0.9 (min_i Q'_i(s', a') - alpha log pi(a'|s')), same sample as the module
    dist = s.networks.parametric_action_distribution
    dp = s.networks.policy_network.apply(norm, pol, b.next_observation)
    raw = dist.sample_no_postprocessing(dp, key)
    qn = s.networks.q_network.apply(norm, q, b.next_observation, jnp.tanh(raw))
    v = jnp.min(qn, axis=-1) - 0.5 * dist.log_prob(dp, raw)
    np.testing.assert_allclose(y, 3.0 * b.reward + 0.9 * jnp.array([1.0, 0.0, 1.0]) * v,
                               rtol=1e-5, atol=1e-6)


# ----------------------------------------------------------------------------- updates
def test_polyak_by_hand():
    target = {"a": jnp.array([0.0, 1.0]), "b": jnp.array(4.0)}
    online = {"a": jnp.array([10.0, -1.0]), "b": jnp.array(0.0)}
    got = offpolicy.polyak(target, online, 0.1)
    np.testing.assert_allclose(got["a"], [1.0, 0.8], rtol=1e-6)
    np.testing.assert_allclose(got["b"], 3.6, rtol=1e-6)


def _sac_setup(env, **changes):
    s = _trainer("sac", env, **changes)
    params = sac.SACParams(s.networks.policy_network.init(jax.random.PRNGKey(1)),
                           s.networks.q_network.init(jax.random.PRNGKey(2)),
                           s.networks.q_network.init(jax.random.PRNGKey(3)),
                           jnp.asarray(np.log(s.cfg.init_alpha), jnp.float32))
    opt = sac.SACOptState(s.policy_optimizer.init(params.policy), s.q_optimizer.init(params.q),
                          s.alpha_optimizer.init(params.log_alpha))
    return s, params, opt


def test_sac_sgd_step_polyak_and_metrics(point_env):
    s, params, opt = _sac_setup(point_env, tau=0.25)
    b = _batch(point_env, 16, jax.random.PRNGKey(5))
    step = jax.jit(functools.partial(sac.sgd_step, s))
    new, _, m = step(params, opt, _init_norm(point_env), b, jax.random.PRNGKey(6), 0)
    assert not _leaves_close(new.q, params.q) and not _leaves_close(new.policy, params.policy)
    expect = jax.tree_util.tree_map(lambda t, q: 0.75 * t + 0.25 * q, params.target_q, new.q)
    assert _leaves_close(new.target_q, expect, rtol=1e-5, atol=1e-7)
    for k in ("critic_loss", "actor_loss", "alpha_loss", "alpha", "q_mean", "entropy"):
        assert np.isfinite(m[k]) and np.shape(m[k]) == ()


@pytest.mark.parametrize("entropy_above_target", [True, False])
def test_alpha_loss_moves_alpha_toward_target_entropy(entropy_above_target):
    log_prob = jnp.full(32, -2.0)  # entropy 2
    target = 1.0 if entropy_above_target else 3.0
    grad = jax.grad(sac.alpha_loss)(jnp.asarray(0.0), log_prob, target)
    tx = optax.adam(0.1)
    upd, _ = tx.update(grad, tx.init(jnp.asarray(0.0)))
    if entropy_above_target:  # too random: lower the temperature
        assert grad > 0 and float(upd) < 0
    else:
        assert grad < 0 and float(upd) > 0


@pytest.mark.parametrize("target_entropy, direction", [(50.0, 1.0), (-50.0, -1.0)])
def test_sac_step_moves_alpha(point_env, target_entropy, direction):
    s, params, opt = _sac_setup(point_env, target_entropy=target_entropy, learning_rate=1e-2)
    b = _batch(point_env, 16, jax.random.PRNGKey(5))
    step = jax.jit(functools.partial(sac.sgd_step, s))
    norm = _init_norm(point_env)
    for i in range(3):
        params, opt, _ = step(params, opt, norm, b, jax.random.PRNGKey(i), i)
    assert direction * float(params.log_alpha) > 0.01


def test_sac_temperature_has_its_own_learning_rate(point_env):
    """Adam moves log alpha by about its learning rate per step while the gradient keeps its
    sign: 3 steps at alpha_learning_rate 1e-3 (the networks' 1e-2 left alone) ~ 3e-3."""
    s, params, opt = _sac_setup(point_env, target_entropy=50.0, learning_rate=1e-2,
                                alpha_learning_rate=1e-3)
    b = _batch(point_env, 16, jax.random.PRNGKey(5))
    step = jax.jit(functools.partial(sac.sgd_step, s))
    for i in range(3):
        params, opt, _ = step(params, opt, _init_norm(point_env), b, jax.random.PRNGKey(i), i)
    np.testing.assert_allclose(float(params.log_alpha), 3e-3, rtol=0.05)


def _td3_setup(env, name="td3", **changes):
    t = _trainer(name, env, **changes)
    pol = t.policy_network.init(jax.random.PRNGKey(1))
    q = t.q_network.init(jax.random.PRNGKey(2))
    params = td3.TD3Params(pol, q, t.policy_network.init(jax.random.PRNGKey(3)),
                           t.q_network.init(jax.random.PRNGKey(4)))
    return t, params, td3.TD3OptState(t.policy_optimizer.init(pol), t.q_optimizer.init(q))


def test_td3_policy_delay(point_env):
    t, params, opt = _td3_setup(point_env, tau=0.5)
    b = _batch(point_env, 16, jax.random.PRNGKey(5))
    step = jax.jit(functools.partial(td3.sgd_step, t))
    norm = _init_norm(point_env)
    # step 0: critic only
    p1, o1, m1 = step(params, opt, norm, b, jax.random.PRNGKey(6), 0)
    assert not _leaves_close(p1.q, params.q)
    assert _leaves_close(p1.policy, params.policy) and _leaves_close(o1.policy, opt.policy)
    assert _leaves_close(p1.target_policy, params.target_policy)
    assert _leaves_close(p1.target_q, params.target_q)
    assert float(m1["actor_updated"]) == 0.0 and np.isfinite(m1["actor_loss"])
    # step 1: actor and both targets (Polyak with tau = 0.5)
    p2, o2, m2 = step(p1, o1, norm, b, jax.random.PRNGKey(7), 1)
    assert float(m2["actor_updated"]) == 1.0
    assert not _leaves_close(p2.policy, p1.policy)
    half = lambda t_, o: 0.5 * t_ + 0.5 * o  # noqa: E731
    assert _leaves_close(p2.target_policy,
                         jax.tree_util.tree_map(half, p1.target_policy, p2.policy), atol=1e-6)
    assert _leaves_close(p2.target_q, jax.tree_util.tree_map(half, p1.target_q, p2.q),
                         atol=1e-6)


def test_td3_vmapped_over_seeds_takes_the_actor_step_only_when_a_seed_is_due(point_env,
                                                                              monkeypatch):
    """Under ``vmap`` the delayed actor step stays a ``cond`` (``batching.cond_any``): it is
    not computed when no seed is due (a select would compute it on every critic step), and
    with seeds at different steps each gets its own branch."""
    t, params, opt = _td3_setup(point_env, tau=0.5)
    norm = _init_norm(point_env)
    b = _batch(point_env, 16, jax.random.PRNGKey(5))
    calls = []
    factors = td3.actor_kfac_factors

    def counted(*args):
        jax.debug.callback(lambda: calls.append(1))
        return factors(*args)

    monkeypatch.setattr(td3, "actor_kfac_factors", counted)
    two = lambda tree: jax.tree_util.tree_map(lambda x: jnp.stack([x, x]), tree)  # noqa: E731
    keys = jax.random.split(jax.random.PRNGKey(6), 2)
    step = jax.jit(jax.vmap(functools.partial(td3.sgd_step, t), in_axes=(0, 0, None, None, 0, 0)))
    out = step(two(params), two(opt), norm, b, keys, jnp.array([0, 2]))
    jax.block_until_ready(out)
    assert calls == []  # neither seed due: the actor step is not computed
    assert _leaves_close(out[0].policy, two(params.policy))
    out = step(two(params), two(opt), norm, b, keys, jnp.array([0, 1]))
    jax.block_until_ready(out)
    assert calls  # seed 1 is due
    single = jax.jit(functools.partial(td3.sgd_step, t))
    for i, s_ in enumerate((0, 1)):
        p_i, _, m_i = single(params, opt, norm, b, keys[i], s_)
        member = jax.tree_util.tree_map(lambda x, i=i: x[i], out[0])
        assert _leaves_close(member.policy, p_i.policy, atol=1e-6)
        assert _leaves_close(member.target_q, p_i.target_q, atol=1e-6)
        assert float(out[2]["actor_updated"][i]) == float(m_i["actor_updated"]) == float(s_)
        np.testing.assert_allclose(out[2]["actor_loss"][i], m_i["actor_loss"], rtol=1e-5)


def test_ddpg_updates_actor_every_step(point_env):
    t, params, opt = _td3_setup(point_env, "ddpg")
    b = _batch(point_env, 16, jax.random.PRNGKey(5))
    step = jax.jit(functools.partial(td3.sgd_step, t))
    p1, _, m = step(params, opt, _init_norm(point_env), b, jax.random.PRNGKey(6), 0)
    assert float(m["actor_updated"]) == 1.0 and not _leaves_close(p1.policy, params.policy)
    assert not _leaves_close(p1.target_q, params.target_q)


@pytest.mark.parametrize("optimizer", ["adam", "kfac"])
def test_critic_weight_decay_adds_c_theta_to_the_critics_gradient(point_env, optimizer):
    """The critics' step with critic_weight_decay = c is the undecayed optimizer's step on the
    gradient + c theta (the L2 penalty c |theta|^2 / 2); the actor's optimizer is untouched."""
    opts = KFAC if optimizer == "kfac" else {}
    c = 0.3
    t, params, _ = _td3_setup(point_env, "ddpg", critic_weight_decay=c, **opts)
    plain, _, _ = _td3_setup(point_env, "ddpg", **opts)
    q = params.q
    grads = jax.tree_util.tree_map(lambda x: jnp.full_like(x, 0.01), q)
    extra = {}
    if optimizer == "kfac":
        b = _batch(point_env, 16, jax.random.PRNGKey(5))
        extra = td3.critic_kfac_factors(t, q, _trained_normalizer(point_env), b,
                                        jax.random.PRNGKey(6))
    decayed, _ = t.q_optimizer.update(grads, t.q_optimizer.init(q), q, **extra)
    by_hand, _ = plain.q_optimizer.update(
        jax.tree_util.tree_map(lambda g, x: g + c * x, grads, q), plain.q_optimizer.init(q), q,
        **extra)
    assert _leaves_close(decayed, by_hand, atol=1e-6)
    undecayed, _ = plain.q_optimizer.update(grads, plain.q_optimizer.init(q), q, **extra)
    assert not _leaves_close(decayed, undecayed)
    pol = params.policy
    g_pol = jax.tree_util.tree_map(lambda x: jnp.full_like(x, 0.01), pol)
    extra_pol = {}
    if optimizer == "kfac":
        extra_pol = td3.actor_kfac_factors(t, pol, _trained_normalizer(point_env), b,
                                           jax.random.PRNGKey(7))
    assert _leaves_close(t.policy_optimizer.update(g_pol, t.policy_optimizer.init(pol), pol,
                                                   **extra_pol)[0],
                         plain.policy_optimizer.update(g_pol, plain.policy_optimizer.init(pol),
                                                       pol, **extra_pol)[0], atol=1e-7)


def test_target_smoothing_noise_is_clipped(point_env):
    t, params, _ = _td3_setup(point_env, target_noise=10.0, target_noise_clip=0.3)
    norm = _init_norm(point_env)
    obs = 0.1 * jax.random.normal(jax.random.PRNGKey(0), (512, point_env.observation_size))
    mu = td3.actor(t, params.target_policy, norm, obs)
    a = td3.target_action(t, params.target_policy, norm, obs, jax.random.PRNGKey(1))
    dev = np.abs(np.asarray(a - mu))
    assert np.all(np.abs(a) <= 1.0)
    assert dev.max() <= 0.3 + 1e-6
    assert np.mean(np.isclose(dev, 0.3, atol=1e-6)) > 0.5  # std 10 noise: mostly at the clip
    t0, params0, _ = _td3_setup(point_env, target_noise=0.0)
    mu0 = td3.actor(t0, params0.target_policy, norm, obs)
    np.testing.assert_array_equal(
        td3.target_action(t0, params0.target_policy, norm, obs, jax.random.PRNGKey(1)), mu0)


# ----------------------------------------------------------------------------- policies
def test_sac_policy_deterministic_is_tanh_of_mean(point_env):
    s, params, _ = _sac_setup(point_env)
    norm = _init_norm(point_env)
    obs = 3.0 * jax.random.normal(jax.random.PRNGKey(0), (64, point_env.observation_size))
    loc = s.networks.policy_network.apply(norm, params.policy, obs)[:, :point_env.action_size]
    det = s.make_policy((norm, params.policy), deterministic=True)
    np.testing.assert_allclose(det(obs, jax.random.PRNGKey(1)), jnp.tanh(loc), rtol=1e-6)
    sto = s.make_policy((norm, params.policy), deterministic=False)
    a1, a2 = sto(obs, jax.random.PRNGKey(1)), sto(obs, jax.random.PRNGKey(2))
    assert np.all(np.abs(a1) <= 1.0) and not np.allclose(a1, a2)


def test_td3_policy_deterministic_is_actor_output(point_env):
    t, params, _ = _td3_setup(point_env, action_noise=0.3)
    norm = _init_norm(point_env)
    obs = 3.0 * jax.random.normal(jax.random.PRNGKey(0), (2000, point_env.observation_size))
    mu = jnp.tanh(t.policy_network.apply(norm, params.policy, obs))
    det = t.make_policy((norm, params.policy), deterministic=True)
    np.testing.assert_allclose(det(obs, jax.random.PRNGKey(1)), mu, rtol=1e-6)
    noisy = t.make_policy((norm, params.policy), deterministic=False)(obs, jax.random.PRNGKey(2))
    assert np.all(np.abs(noisy) <= 1.0)
    inner = np.abs(mu) < 0.2  # far from the bounds the noise is unclipped: std 0.3
    assert np.std(np.asarray(noisy - mu)[inner]) == pytest.approx(0.3, rel=0.15)


# ----------------------------------------------------------------------------- whole updates
@pytest.mark.parametrize("name", ALGOS)
def test_single_seed_updates_on_point_env(point_env, name):
    t = _trainer(name, point_env, replay_size=20)
    state = jax.jit(t.init)(jax.random.PRNGKey(0))
    update = jax.jit(t.update)
    # first call: 3 iterations x 4 envs; training from the second one (8 >= min_replay_size)
    s1, m1 = update(state)
    assert int(m1["env_steps"]) == 12 == t.env_steps_per_update
    assert int(s1.buffer.size) == 12 and int(m1["grad_steps"]) == 2 * 2
    for k in LEARNER_KEYS[name] + COMMON_KEYS:
        assert np.shape(m1[k]) == () and np.isfinite(m1[k]), k
    assert float(m1["critic_loss"]) > 0.0
    assert not _leaves_close(s1.params.q, state.params.q)
    s2, m2 = update(s1)
    s3, m3 = update(s2)
    # 36 transitions through a 20-slot ring
    assert int(m3["env_steps"]) == 36 and int(s3.buffer.size) == 20
    assert int(s3.buffer.position) == 36 % 20
    assert int(m3["grad_steps"]) == (9 - 1) * 2
    # episodes last at most 5 steps: each of the 4 envs ended at least once in 9 steps
    assert sum(float(m["episodes"]) for m in (m1, m2, m3)) >= 4
    assert all(1.0 <= float(m["episode_length"]) <= 5.0 for m in (m2, m3) if m["episodes"])
    assert np.any(np.asarray(s3.buffer.data.extras["state_extras"]["truncation"]) == 1.0)


def test_warm_up_collects_without_training(point_env):
    t = _trainer("sac", point_env, min_replay_size=20)
    state = jax.jit(t.init)(jax.random.PRNGKey(0))
    s1, m1 = jax.jit(t.update)(state)  # 12 < 20 transitions: no gradient step
    assert int(m1["grad_steps"]) == 0 and float(m1["critic_loss"]) == 0.0
    assert _leaves_close(s1.params, state.params) and _leaves_close(s1.opt_state, state.opt_state)
    # warm-up actions are uniform on [-1, 1]^2: spread well beyond the tanh-Gaussian's
    acts = np.asarray(s1.buffer.data.action[:12])
    assert np.all(np.abs(acts) <= 1.0) and acts.std() > 0.4


# the reach env compiles slowly on a CPU: DDPG and TD3 run there in the slow set only (same
# loop as SAC; the point env covers their vmapped update in the fast set)
@pytest.mark.parametrize("env_name, name", [
    ("reach", "sac"), ("point", "ddpg"), ("point", "td3"),
    pytest.param("reach", "ddpg", marks=pytest.mark.slow),
    pytest.param("reach", "td3", marks=pytest.mark.slow),
])
def test_vmapped_updates_over_seeds(request, env_name, name):
    env = request.getfixturevalue(f"{env_name}_env")
    t = _trainer(name, env)
    keys = jax.random.split(jax.random.PRNGKey(0), 2)
    state = jax.jit(jax.vmap(t.init))(keys)
    update = jax.jit(jax.vmap(t.update))
    s1, _ = update(state)
    s2, m = update(s1)
    for k in LEARNER_KEYS[name] + COMMON_KEYS:
        assert np.shape(m[k]) == (2,) and np.all(np.isfinite(m[k])), k
    np.testing.assert_array_equal(m["env_steps"], [24, 24])
    np.testing.assert_array_equal(s2.buffer.size, [24, 24])
    assert int(t.env_steps_per_update) == 12
    np.testing.assert_array_equal(m["grad_steps"], [(6 - 1) * 2] * 2)
    obs = np.asarray(s2.buffer.data.observation)
    assert np.all(np.abs(obs[:, :24]).sum(-1) > 0) and np.all(obs[:, 24:] == 0)
    assert np.all(np.abs(np.asarray(s2.buffer.data.action)) <= 1.0)
    # seeds differ, and training moved actor and critics away from their init
    for leaf in jax.tree_util.tree_leaves(s2.params.policy):
        assert not np.allclose(leaf[0], leaf[1])
    assert not _leaves_close(s2.params.q, state.params.q)
    assert not _leaves_close(s2.params.policy, state.params.policy)
    # the policy of a seed acts inside [-1, 1] on the env's observations
    policy = t.make_policy(jax.tree_util.tree_map(lambda x: x[0], t.policy_params(s2)))
    a = jax.vmap(policy)(s2.env_state.obs[0], jax.random.split(jax.random.PRNGKey(1), 4))
    assert a.shape == (4, env.action_size) and np.all(np.abs(a) <= 1.0)


# ----------------------------------------------------------------------------- K-FAC
KFAC = dict(optimizer="kfac", learning_rate=0.05, kfac={"kl_clip": 1e-3, "damping": 1e-2})


class _FactorSpy:
    """An optimizer wrapper that records the shapes of the ``kfac_factors`` it is passed."""

    def __init__(self, tx):
        self.tx, self.shapes = tx, []

    def init(self, params):
        return self.tx.init(params)

    def update(self, grads, state, params=None, **extra):
        self.shapes.append(jax.tree_util.tree_map(jnp.shape, extra["kfac_factors"]))
        return self.tx.update(grads, state, params, **extra)


def _layers(tree, path=()):
    """``{path: layer}`` of the dense layers (dicts with a ``kernel``) or factor dicts."""
    if "kernel" in tree or "A" in tree:
        return {path: tree}
    return {k: v for name, sub in tree.items() for k, v in _layers(sub, path + (name,)).items()}


def _check_factor_shapes(factor_shapes, params, first_in: int, hidden: int):
    """Every layer of ``params`` has factors, ``A`` (d_in+1)^2 and ``G`` d_out^2; the first
    layer of every MLP reads ``first_in`` inputs and writes ``hidden``."""
    layers, factors = _layers(params), _layers(factor_shapes)
    assert set(factors) == set(layers)
    for path, layer in layers.items():
        d_in, d_out = layer["kernel"].shape
        assert factors[path]["A"] == (d_in + 1, d_in + 1), path
        assert factors[path]["G"] == (d_out, d_out), path
        if path[-1] == "hidden_0":
            assert factors[path]["A"] == (first_in + 1, first_in + 1), path
            assert factors[path]["G"] == (hidden, hidden), path


def _trained_normalizer(env):
    obs = 2.0 + 3.0 * jax.random.normal(jax.random.PRNGKey(9), (64, env.observation_size))
    return common.update_normalizer(_init_norm(env), obs)


@pytest.mark.parametrize("name", ALGOS)
def test_kfac_inputs_and_activation_are_the_networks(point_env, name):
    # the functional forward pass on what the factors are computed from reproduces the networks
    from textile_mjx import optim

    t = _trainer(name, point_env)
    pol_net, q_net = ((t.networks.policy_network, t.networks.q_network) if name == "sac"
                      else (t.policy_network, t.q_network))
    norm = _trained_normalizer(point_env)
    b = _batch(point_env, 8, jax.random.PRNGKey(0))
    pol, q = pol_net.init(jax.random.PRNGKey(1)), q_net.init(jax.random.PRNGKey(2))
    x_pol = t.preprocess(b.observation, norm)
    x_q = jnp.concatenate([x_pol, b.action], axis=-1)
    np.testing.assert_allclose(optim.mlp_forward(pol, x_pol, t.activation),
                               pol_net.apply(norm, pol, b.observation), rtol=1e-5, atol=1e-6)
    np.testing.assert_allclose(optim.mlp_forward(q, x_q, t.activation),
                               q_net.apply(norm, q, b.observation, b.action), rtol=1e-5,
                               atol=1e-6)
    # and the first-layer A factor is the second moment of exactly these inputs
    mod = sac if name == "sac" else td3
    kf = _trainer(name, point_env, **KFAC)
    xa = jnp.concatenate([x_q, jnp.ones((8, 1))], axis=-1)
    fq = mod.critic_kfac_factors(kf, q, norm, b, jax.random.PRNGKey(3))["kfac_factors"]
    np.testing.assert_allclose(fq["params"]["MLP_0"]["hidden_0"]["A"], xa.T @ xa / 8,
                               rtol=1e-5, atol=1e-6)
    xp = jnp.concatenate([x_pol, jnp.ones((8, 1))], axis=-1)
    fp = mod.actor_kfac_factors(kf, pol, norm, b, jax.random.PRNGKey(4))["kfac_factors"]
    np.testing.assert_allclose(fp["params"]["hidden_0"]["A"], xp.T @ xp / 8, rtol=1e-5,
                               atol=1e-6)


def test_kfac_td3_actor_curvature_is_gauss_newton_of_the_tanh_action():
    # one dense layer z = x W + b, action tanh(z): the output factor G is E[diag(1 - tanh^2 z)^2]
    from textile_mjx import optim

    kx, kw, kn = jax.random.split(jax.random.PRNGKey(0), 3)
    params = {"params": {"hidden_0": {"kernel": jax.random.normal(kw, (3, 2)),
                                      "bias": jnp.array([0.5, -1.0])}}}
    x = jax.random.normal(kx, (20_000, 3))
    f = optim.mlp_kfac_factors(params, x, jax.nn.relu, td3.actor_sample_loss(), kn)
    z = x @ params["params"]["hidden_0"]["kernel"] + params["params"]["hidden_0"]["bias"]
    expect = jnp.diag(jnp.mean((1.0 - jnp.tanh(z) ** 2) ** 2, axis=0))
    np.testing.assert_allclose(f["params"]["hidden_0"]["G"], expect, atol=0.02)


@pytest.mark.parametrize("name", ALGOS)
def test_kfac_sgd_steps_pass_factors_of_the_networks(point_env, name):
    if name == "sac":
        t, params, opt = _sac_setup(point_env, **KFAC)
    else:
        t, params, opt = _td3_setup(point_env, name, **KFAC)
    t.q_optimizer, t.policy_optimizer = (_FactorSpy(t.q_optimizer),
                                         _FactorSpy(t.policy_optimizer))
    b = _batch(point_env, 16, jax.random.PRNGKey(5))
    step = jax.jit(functools.partial(sac.sgd_step if name == "sac" else td3.sgd_step, t))
    norm = _trained_normalizer(point_env)
    p = params
    for i in range(3):
        p, opt, m = step(p, opt, norm, b, jax.random.PRNGKey(10 + i), i)
        for k in LEARNER_KEYS[name]:
            assert np.isfinite(m[k]), (k, i)
    assert all(np.all(np.isfinite(x)) for x in jax.tree_util.tree_leaves((p, opt)))
    assert not _leaves_close(p.q, params.q) and not _leaves_close(p.policy, params.policy)
    # traced once: one call each for the critics and the actor
    assert len(t.q_optimizer.shapes) == 1 and len(t.policy_optimizer.shapes) == 1
    obs, act, hidden = point_env.observation_size, point_env.action_size, TINY["hidden_sizes"][0]
    _check_factor_shapes(t.q_optimizer.shapes[0], params.q, obs + act, hidden)
    _check_factor_shapes(t.policy_optimizer.shapes[0], params.policy, obs, hidden)
    if name == "sac":  # the temperature keeps Adam
        assert isinstance(opt.alpha[0], optax.ScaleByAdamState)


@pytest.mark.parametrize("name", ALGOS)
def test_kfac_vmapped_updates_over_seeds(point_env, name):
    t = _trainer(name, point_env, **KFAC)
    state = jax.jit(jax.vmap(t.init))(jax.random.split(jax.random.PRNGKey(0), 2))
    update = jax.jit(jax.vmap(t.update))
    s1, _ = update(state)
    s2, m = update(s1)
    for k in LEARNER_KEYS[name]:
        assert np.shape(m[k]) == (2,) and np.all(np.isfinite(m[k])), k
    np.testing.assert_array_equal(m["grad_steps"], [(6 - 1) * 2] * 2)
    assert all(np.all(np.isfinite(x)) for x in jax.tree_util.tree_leaves(s2.params))
    for tree in (s2.params.q, s2.params.policy):
        for leaf in jax.tree_util.tree_leaves(tree):
            assert not np.allclose(leaf[0], leaf[1])
    assert not _leaves_close(s2.params.q, state.params.q)
    assert not _leaves_close(s2.params.policy, state.params.policy)


# ----------------------------------------------------------------------------- learning
# K-FAC at learning rate 0.01 (KL clip 1e-3): at 0.05 the critic loss of some SAC seeds swings
# up (to ~60) and back for a few calls while the success rate stays at 1
@pytest.mark.slow
@pytest.mark.parametrize("optimizer", ["adam", "kfac"])
@pytest.mark.parametrize("name", ALGOS)
def test_learns_point_env(name, optimizer):
    env = PointEnv(episode_length=20)
    opt = {} if optimizer == "adam" else {**KFAC, "learning_rate": 0.01}
    cfg = config_class(name)(num_envs=8, batch_size=64, hidden_sizes=(32, 32),
                             replay_size=20_000, min_replay_size=256, grad_updates_per_step=8,
                             updates_per_call=250, **opt)
    t = make_trainer(name, env, cfg)
    state = jax.jit(t.init)(jax.random.PRNGKey(0))
    update = jax.jit(t.update)
    for _ in range(8):
        state, m = update(state)
    assert float(m["success"]) > 0.8, m
    if optimizer == "kfac":
        assert float(m["critic_loss"]) < 0.1, m
