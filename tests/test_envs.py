"""The reach environment: jit, random policies, native-MuJoCo agreement, routes, Gymnasium."""

import functools

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest

from textile_mjx import envs
from textile_mjx.envs import gym_adapter, reach

BATCH, ROLLOUT = 128, 800  # 128 x 800 = 102 400 random-policy steps per variant


@functools.cache
def _env(name, **overrides):
    return envs.make(name, **dict(overrides))


def _rollout(env, key, batch, length, bias=0.0):
    """Random policy (uniform actions, optionally biased toward B) with auto-reset, scanned."""

    def policy(state, k):
        a = jax.random.uniform(k, (3,), minval=-1.0, maxval=1.0)
        toward = state.info["target"] - state.info["tcp"]
        return a + bias * toward / (jnp.linalg.norm(toward) + 1e-6)

    def one(key):
        k0, k1 = jax.random.split(key)
        s0 = env.reset(k0)

        def body(carry, k):
            s = carry
            ka, kr = jax.random.split(k)
            s = env.step(s, policy(s, ka))
            out = (s.info["qpos"], s.info["spool_pos"], s.metrics["d_min"],
                   s.metrics["collision"], s.reward, s.obs)
            s_new = env.reset(kr)
            s = jax.tree.map(lambda a, b: jnp.where(s.done > 0, a, b), s_new, s)
            return s, out

        return jax.lax.scan(body, s0, jax.random.split(k1, length))[1]

    return jax.jit(jax.vmap(one))(jax.random.split(key, batch))


@pytest.fixture(scope="module")
def em_rollout():
    env = _env("reach_em")
    return env, _rollout(env, jax.random.PRNGKey(1), BATCH, ROLLOUT, bias=0.7)


def test_registry_and_named_errors():
    assert envs.names() == ("reach", "reach_ea", "reach_em")
    with pytest.raises(envs.UnknownEnvError, match="reach_ea"):
        envs.make("reach_xx")
    with pytest.raises(envs.UnknownConfigKeyError, match="max_step"):
        envs.make("reach", max_stp=0.01)
    with pytest.raises(envs.InvalidConfigError):
        envs.make("reach", max_step=-0.01)


@pytest.mark.parametrize("name,obs_size", [("reach", 7), ("reach_ea", 13), ("reach_em", 13)])
def test_every_variant_jits_reset_and_step(name, obs_size):
    env = _env(name)
    state = env.jit_reset(jax.random.PRNGKey(0))
    assert state.obs.shape == (obs_size,) and env.observation_size == obs_size
    np.testing.assert_allclose(state.obs[:3], state.info["tcp"])
    state = env.jit_step(state, jnp.array([-1.0, 0.0, 0.0]))
    assert np.isfinite(float(state.reward)) and float(state.done) == 0.0


def test_goal_direction_extension_appends_the_scaled_delta():
    env = _env("reach_em", goal_direction_scale=0.02)
    assert env.observation_size == 16
    state = env.jit_step(env.jit_reset(jax.random.PRNGKey(0)), jnp.array([-1.0, 0.0, 0.0]))
    obs, delta = np.asarray(state.obs), np.asarray(state.info["target"] - state.info["tcp"])
    np.testing.assert_allclose(obs[9:12], delta, rtol=1e-6)  # Eq 9 is unchanged
    np.testing.assert_allclose(obs[13:], delta / (np.linalg.norm(delta) + 0.02), rtol=1e-5)
    # the feature resolves the last centimetres: 1 cm from B it is a third of the way to 1
    g = reach.observation("em", jnp.zeros(3), jnp.zeros(6), jnp.array([0.0, 0.0, -0.01]), 0.0,
                          0.02)
    np.testing.assert_allclose(g[13:], [0.0, 0.0, -1 / 3], rtol=1e-6)
    lo, hi = gym_adapter.observation_bounds(env)
    assert lo.shape == hi.shape == (16,) and np.all(lo[13:] == -1) and np.all(hi[13:] == 1)


def test_exploring_starts_start_above_b_in_training_resets_only():
    env = _env("reach_em", explore_start_prob=0.5)
    keys = jax.random.split(jax.random.PRNGKey(3), 64)
    states = jax.jit(jax.vmap(env.reset))(keys)
    rel = np.asarray(states.info["tcp"] - states.info["target"])
    above = np.linalg.norm(rel, axis=1) < 0.5  # the A starts are > 1 m from Region 1
    assert 0.25 < above.mean() < 0.75
    # the state says which start it is (training logs the episodes from A apart)
    np.testing.assert_array_equal(np.asarray(states.info["explore_start"]), above.astype(float))
    lo_h, hi_h = env.cfg.explore_start_height
    assert np.all(rel[above, 2] >= lo_h - 1e-3) and np.all(rel[above, 2] <= hi_h + 1e-3)
    assert np.all(np.abs(rel[above, :2]) <= env.cfg.explore_start_xy + 1e-3)
    assert np.all(np.asarray(states.metrics["d_min"]) > 0)
    assert np.all(np.rad2deg(np.asarray(states.metrics["tilt"])) < 0.5)
    np.testing.assert_allclose(np.asarray(states.obs[:, 9:12]), -rel, atol=1e-6)
    # the A starts are the plain env's (to float32 rounding: there both starts' IK run as one
    # batched solve), and the held-out reset (reset_at) always starts at A
    plain = jax.jit(jax.vmap(_env("reach_em").reset))(keys)
    np.testing.assert_allclose(np.asarray(states.obs)[~above], np.asarray(plain.obs)[~above],
                               rtol=0, atol=1e-6)
    np.testing.assert_allclose(np.asarray(states.info["qpos"])[~above],
                               np.asarray(plain.info["qpos"])[~above], rtol=0, atol=1e-6)
    at = jax.jit(env.reset_at)(keys[0], states.info["target"][0])
    assert float(jnp.linalg.norm(at.info["tcp"] - jnp.asarray(env.cell.task.A))) < 0.02
    assert float(at.info["explore_start"]) == 0.0
    with pytest.raises(envs.InvalidConfigError, match="explore_start_prob"):
        envs.make("reach", explore_start_prob=1.5)
    with pytest.raises(envs.InvalidConfigError, match="explore_start_height"):
        envs.make("reach", explore_start_height=(0.005, 0.3))


def test_action_is_scaled_by_norm():
    a = jnp.array([1.0, 1.0, 1.0])
    np.testing.assert_allclose(jnp.linalg.norm(reach.scale_action(a, 0.03)), 0.03, rtol=1e-6)
    np.testing.assert_allclose(reach.scale_action(jnp.array([0.5, 0, 0]), 0.03), [0.015, 0, 0])


def test_random_policy_has_no_nan_and_respects_limits(cell, em_rollout):
    _, (q, _, d_min, _, r, obs) = em_rollout
    assert q.shape[0] * q.shape[1] >= 100_000
    for x in (q, d_min, r, obs):
        assert np.all(np.isfinite(np.asarray(x)))
    assert np.all(q >= cell.task.joint_lower - 1e-5) and np.all(q <= cell.task.joint_upper + 1e-5)


def test_collision_flag_and_clearance_agree_with_native_mujoco(cell, em_rollout):
    _, (q, spool, d_min, collision, _, _) = em_rollout
    q, spool = np.asarray(q).reshape(-1, 6), np.asarray(spool).reshape(-1, 3)
    d_min, collision = np.asarray(d_min).ravel(), np.asarray(collision).ravel()
    pick = np.random.default_rng(0).choice(len(q), size=10_000, replace=False)
    model, data = cell.model, mujoco.MjData(cell.model)
    agree, errors, n_collide = 0, [], 0
    fromto = np.zeros(6)
    for i in pick:
        data.qpos[cell.ids.arm_qpos] = q[i]
        data.mocap_pos[cell.ids.spool_mocap] = spool[i]
        mujoco.mj_forward(model, data)
        hit = any(c.dist < 0 for c in data.contact[: data.ncon])
        n_collide += hit
        agree += hit == bool(collision[i] > 0)
        if not hit:
            ref = min(mujoco.mj_geomDistance(model, data, g, e, 10.0, fromto)
                      for g in cell.ids.arm_collision_geoms for e in cell.ids.env_geoms)
            errors.append(abs(ref - d_min[i]))
    assert agree / len(pick) >= 0.999, (agree, n_collide)
    assert n_collide > 0  # the biased random policy does reach the obstacles
    assert max(errors) <= 5e-3


def _drive(env, waypoints, key, max_steps=200):
    """Feed actions that move the TCP along ``waypoints`` (k, 3); returns the final state."""
    step = env.jit_step
    state = env.jit_reset(key)
    i = 0
    for _ in range(max_steps):
        tcp = np.asarray(state.info["tcp"])
        while i < len(waypoints) - 1 and np.linalg.norm(waypoints[i] - tcp) < 2e-3:
            i += 1
        delta = (waypoints[i] - tcp) / env.cfg.max_step
        state = step(state, jnp.asarray(delta, jnp.float32))
        if float(state.done):
            break
    return state


def test_paper_route_as_actions_succeeds(cell):
    env = _env("reach")
    state = env.jit_reset(jax.random.PRNGKey(3))
    b = np.asarray(state.info["target"])
    a = cell.task.A
    route = np.array([a, [1.10, a[1], a[2]], [1.10, b[1], a[2]], [b[0], b[1], a[2]], b])
    final = _drive(env, route, jax.random.PRNGKey(3))
    assert float(final.metrics["success"]) == 1.0 and float(final.metrics["collision"]) == 0.0


def test_straight_line_policy_collides(cell):
    env = _env("reach")
    state = env.jit_reset(jax.random.PRNGKey(3))
    line = np.array([cell.task.A, np.asarray(state.info["target"])])
    final = _drive(env, line, jax.random.PRNGKey(3))
    assert float(final.metrics["collision"]) == 1.0


def test_non_finite_action_is_flagged_not_propagated():
    env = _env("reach_ea")
    state = env.jit_reset(jax.random.PRNGKey(0))
    state = env.jit_step(state, jnp.array([jnp.nan, 0.0, 0.0]))
    assert float(state.metrics["bad_action"]) == 1.0
    assert np.all(np.isfinite(np.asarray(state.obs)))
    with pytest.raises(ValueError, match="shape"):
        env.step(state, jnp.zeros(4))


def test_standing_still_or_nan_policy_gives_finite_rewards():
    """A NaN policy (actions zeroed by the env) or a zero action leaves the TCP where it is:
    path length 0 at speed 0 must add 0 to f1, not 0 / 0 = NaN to the reward."""
    env = _env("reach_em")
    step = jax.jit(jax.vmap(env.step))
    state = jax.vmap(env.reset)(jax.random.split(jax.random.PRNGKey(0), 4))
    for action in (jnp.nan, jnp.nan, 0.0):
        state = step(state, jnp.full((4, 3), action))
        assert np.all(np.isfinite(np.asarray(state.reward)))
        for name, value in state.metrics.items():
            assert np.all(np.isfinite(np.asarray(value))), name
        assert np.all(np.asarray(state.metrics["bad_action"]) == float(np.isnan(action)))
    assert np.any(np.asarray(state.metrics["f1"]) == 0.0)  # a step that did not move the TCP


def test_gymnasium_adapter_passes_env_checker():
    from gymnasium.utils.env_checker import check_env

    from textile_mjx.envs.gym_adapter import NonFiniteActionError, TextileReachGym

    g = TextileReachGym(env=_env("reach_ea"))
    check_env(g, skip_render_check=True)
    g.reset(seed=0)
    with pytest.raises(NonFiniteActionError):
        g.step(np.array([np.inf, 0, 0], np.float32))


def test_pipeline_state_is_the_mjx_arm(cell):
    env = _env("reach")
    state = env.jit_reset(jax.random.PRNGKey(5))
    d = reach.mjx_data(env, state.pipeline_state)
    np.testing.assert_allclose(d.site_xpos[cell.ids.tcp_site], state.info["tcp"], atol=1e-5)


def test_physics_mode_tracks_the_kinematic_target(cell):
    env = _env("reach", mode="physics", start_noise=0.0)
    state = env.jit_reset(jax.random.PRNGKey(0))
    assert type(state.pipeline_state).__name__ == "Data"
    for action in [[-1.0, 0.0, 0.0]] * 3 + [[0.0, 0.0, 0.0]] * 3:
        state = env.jit_step(state, jnp.asarray(action))
    # the servos lag the set point within a step and settle once the actions stop
    assert float(state.metrics["tracking_error"]) < 2e-3
    np.testing.assert_allclose(state.info["tcp"], cell.task.A + [-0.09, 0, 0], atol=0.01)
    assert float(state.metrics["d_min"]) > 0 and float(state.done) == 0.0


def test_arm_body_poses_equal_mujoco(cell):
    arm = _env("reach").arm
    poses = jax.jit(jax.vmap(arm.body_poses))
    rng = np.random.default_rng(4)
    qs = rng.uniform(cell.task.joint_lower, cell.task.joint_upper, size=(64, 6))
    xpos, xmat, tcp, tcp_rot = poses(jnp.asarray(qs, jnp.float32))
    data = mujoco.MjData(cell.model)
    for i, q in enumerate(qs):
        data.qpos[cell.ids.arm_qpos] = q
        mujoco.mj_kinematics(cell.model, data)
        np.testing.assert_allclose(xpos[i], data.xpos[cell.ids.arm_bodies], atol=1e-5)
        np.testing.assert_allclose(xmat[i].reshape(7, 9), data.xmat[cell.ids.arm_bodies], atol=1e-5)
        np.testing.assert_allclose(tcp[i], data.site_xpos[cell.ids.tcp_site], atol=1e-5)
        np.testing.assert_allclose(tcp_rot[i].ravel(), data.site_xmat[cell.ids.tcp_site], atol=1e-5)
