"""The native (mink IK + MuJoCo geometry) Gymnasium adapter against the JAX one, step by step."""

import functools

import numpy as np
import pytest

from textile_mjx import envs
from textile_mjx.envs.gym_adapter import TextileReachGym
from textile_mjx.envs.native_gym import NativeReachGym


@functools.cache
def _pair(name="reach_em"):
    """The JAX and the native adapter of one env object (one compile of reset/step)."""
    env = envs.make(name)
    return TextileReachGym(env=env), NativeReachGym(env=env)


def _follow(gym_env, waypoints, seed, target):
    """Drive ``gym_env`` along ``waypoints`` (k, 3) from its obs; every step's record."""
    obs, _ = gym_env.reset(seed=seed, options={"target": target})
    tcp0 = obs[:3]
    waypoints = np.vstack([tcp0, waypoints])
    records, i = [], 0
    for _ in range(gym_env.env.cfg.episode_length):
        tcp = obs[:3]
        while i < len(waypoints) - 1 and np.linalg.norm(waypoints[i] - tcp) < 2e-3:
            i += 1
        action = np.clip((waypoints[i] - tcp) / gym_env.env.cfg.max_step, -1, 1)
        obs, r, terminated, truncated, info = gym_env.step(action.astype(np.float32))
        st = gym_env._state
        records.append({"q": np.asarray(st.info["qpos"]), "tcp": obs[:3], "reward": r,
                        "terminated": terminated, "truncated": truncated, **info})
        if terminated or truncated:
            break
    return records


def _b(cell):
    return np.asarray(cell.task.region_1.lo) * 0.5 + np.asarray(cell.task.region_1.hi) * 0.5


@pytest.mark.parametrize("route", ["paper", "straight"])
def test_native_steps_follow_the_jax_steps(route):
    """The same actions from the same start: mink's IK lands within 1e-4 rad of the JAX QP IK
    at every step, and reward, flags and clearance agree (the spool ring vs annulus: 5 mm)."""
    jax_gym, nat_gym = _pair()
    cell = jax_gym.env.cell
    b, a = _b(cell), np.asarray(cell.task.A)
    if route == "paper":  # issue 2's hand-made route: out, across, over B, down
        waypoints = np.array([[1.10, a[1], a[2]], [1.10, b[1], a[2]], [b[0], b[1], a[2]], b])
    else:
        waypoints = b[None]
    ref = _follow(jax_gym, waypoints, 7, b)
    got = _follow(nat_gym, waypoints, 7, b)
    assert len(got) == len(ref)
    for r, g in zip(ref, got, strict=True):
        np.testing.assert_allclose(g["q"], r["q"], atol=1e-4)
        for flag in ("success", "collision", "at_limit", "terminated", "truncated"):
            assert g[flag] == r[flag], flag
        assert abs(g["d_min"] - r["d_min"]) <= 5e-3
        assert abs(g["reward"] - r["reward"]) <= 1e-3 * max(1.0, abs(r["reward"]))
    end = ref[-1]
    if route == "paper":
        assert end["success"] == 1.0 and end["collision"] == 0.0
    else:
        assert end["collision"] == 1.0


def test_native_adapter_passes_env_checker_and_rejects_bad_input():
    from gymnasium.utils.env_checker import check_env

    from textile_mjx.envs.gym_adapter import NonFiniteActionError

    _, g = _pair()
    check_env(g, skip_render_check=True)
    g.reset(seed=0)
    with pytest.raises(NonFiniteActionError):
        g.step(np.array([np.nan, 0, 0], np.float32))
    with pytest.raises(ValueError, match="shape"):
        g.step(np.zeros(4, np.float32))
    with pytest.raises(ValueError, match="unknown reset options"):
        g.reset(options={"spool": [1.0, 0.0, 0.5]})
    with pytest.raises(ValueError, match="finite"):
        g.reset(options={"target": [np.nan, 0.0, 0.5]})
    b = _b(g.env.cell)
    obs, _ = g.reset(seed=1, options={"target": b})
    np.testing.assert_allclose(np.asarray(g._state.info["target"]), b, atol=1e-6)


def test_step_from_checks_its_geometry():
    env = _pair()[0].env
    state = env.jit_reset(np.zeros(2, np.uint32))
    with pytest.raises(ValueError, match="per_obstacle"):
        env.step_from(state, np.zeros(6), np.zeros(3), np.eye(3), np.zeros(2))


class _Scripted:
    """A stand-in for an SB3 model: ``predict(obs)`` -> (action, None)."""

    def __init__(self, fn):
        self.fn = fn

    def predict(self, obs, deterministic=True):
        return self.fn(obs).astype(np.float32), None


def test_peer_evaluation_scores_scripted_policies():
    """bench.peer's held-out evaluation: straight at B collides, standing still times out."""
    from textile_mjx.agents import evaluation
    from textile_mjx.bench import peer

    _, g = _pair()
    targets = np.asarray(evaluation.held_out_targets(g.env, 2))
    delta = slice(9, 12)  # EM obs: TCP, theta, delta, Done, goal direction
    straight = peer.evaluate_policy(_Scripted(lambda o: o[delta] / g.env.cfg.max_step), g, targets)
    assert straight["collision"] == 1.0 and straight["success"] == 0.0
    still = peer.evaluate_policy(_Scripted(lambda o: np.zeros(3)), g, targets)
    assert still == {"success": 0.0, "collision": 0.0, "length": g.env.cfg.episode_length}
    rec = {"exp": "em_sac", "backend": "native", "threshold": 0.9, "episodes": 2, "seed": 0,
           "torch_threads": 2, "steps_per_s": 51.2, "reached": None,
           "history": [{"env_steps": 5000, "wall_s": 97.6, **still}]}
    row = peer.peer_row(rec)
    assert row[1] == "51" and row[2] == "- (not by 5,000)" and row[4] == "0.00 (5k)"


def test_peer_trains_each_seed_in_turn_a_row_each(tmp_path, monkeypatch):
    """``bench.peer --seed 3 4``: each seed trained with its own log file, a row per seed in
    the BENCHMARKS block; a repeated seed is refused before anything trains."""
    from textile_mjx.bench import peer

    calls = []

    def fake(exp, backend, threshold, steps, eval_every, episodes, time_limit, seed, log,
             profile):
        calls.append((seed, log, profile))
        hist = [{"env_steps": 5000 * (seed + 1), "wall_s": 10.0, "success": 0.95,
                 "collision": 0.0, "length": 30}]
        return {"exp": exp, "backend": backend, "threshold": threshold, "episodes": episodes,
                "seed": seed, "torch_threads": 2, "steps_per_s": 500.0 * (seed + 1),
                "reached": hist[-1], "history": hist, "profile": profile}

    monkeypatch.setattr(peer, "train_peer", fake)
    out = tmp_path / "B.md"
    assert peer.main(["--seed", "3", "4", "--log", str(tmp_path / "p.jsonl"),
                      "--out", str(out)]) == 0
    assert calls == [(3, tmp_path / "p.seed3.jsonl", "none"),
                     (4, tmp_path / "p.seed4.jsonl", "none")]
    rows = [line for line in out.read_text().splitlines() if line.startswith("| SB3 SAC")]
    assert len(rows) == 2 and "seed 3;" in rows[0] and "| 20,000 |" in rows[0]
    assert "seed 4;" in rows[1] and "| 25,000 |" in rows[1] and "| 2,500 |" in rows[1]
    with pytest.raises(SystemExit):
        peer.main(["--seed", "1", "1", "--out", ""])
    for bad in (["--profile", "sb3"], ["--exp", "td3"]):  # refused before anything trains
        with pytest.raises(SystemExit):
            peer.main([*bad, "--out", ""])
    assert len(calls) == 2
    # under the paper protocol: its own block, the profile named in the row
    assert peer.main(["--profile", "paper", "--seed", "0", "--out", str(out)]) == 0
    assert calls[-1] == (0, None, "paper")
    row = next(x for x in out.read_text().splitlines() if "(profile paper)" in x)
    assert row.startswith("| SB3 SAC on `sac` (profile paper), native env |")
    assert "peer-sac-native-paper" in out.read_text()


def test_the_peer_under_the_paper_protocol_has_no_aids_and_sb3_networks():
    """``bench.peer --profile paper``: the env and networks of the paper protocol; ``none``:
    the experiment file's."""
    from textile_mjx.bench import peer

    paper, ours = peer.peer_experiment("sac", "paper"), peer.peer_experiment("sac")
    env = paper.make_env().cfg
    assert (env.explore_start_prob, env.goal_direction_scale) == (0.0, 0.0)
    assert tuple(paper.agent.hidden_sizes) == (256, 256)
    assert (paper.agent.learning_rate, paper.agent.batch_size, paper.agent.tau) == (
        3e-4, 256, 0.005)
    ours_env = ours.make_env().cfg
    assert ours_env.explore_start_prob > 0 and ours_env.goal_direction_scale > 0
