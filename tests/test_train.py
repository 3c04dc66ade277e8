"""The runner and the twelve experiments: smoke runs, checkpoints, resume after kill -9.

Sizes are tiny (a few envs, one hidden layer of 16) so each experiment compiles quickly; the
compiled programs are cached on disk for the session (``conftest``) and ``train.run`` reuses a
program it built earlier in the process, so the runs that rebuild the same program (resume,
the uninterrupted reference, the killed subprocess) skip tracing or XLA's compile.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import jax
import numpy as np
import pytest

from textile_mjx import experiments, programs, train

_OFF_POLICY = {"agent.num_envs": 4, "agent.batch_size": 8, "agent.grad_updates_per_step": 2,
               "agent.replay_size": 256, "agent.min_replay_size": 8,
               "agent.hidden_sizes": (16,), "agent.updates_per_call": 2}
TINY = {
    "ppo": {"agent.num_envs": 4, "agent.unroll_length": 4, "agent.batch_size": 8,
            "agent.num_epochs": 1, "agent.policy_hidden_sizes": (16,),
            "agent.value_hidden_sizes": (16,)},
    "sac": _OFF_POLICY, "ddpg": _OFF_POLICY, "td3": _OFF_POLICY,
}


def _tiny(name: str, updates: int, **run) -> experiments.Experiment:
    algo = name.split("_")[-1]
    probe = experiments.load(name, TINY[algo])
    from textile_mjx import agents

    per_update = agents.make_trainer(algo, probe.make_env(), probe.agent).env_steps_per_update
    overrides = {**TINY[algo], "run.total_steps": updates * per_update, "run.eval_episodes": 0,
                 "run.checkpoint_every": 1, "env.episode_length": 12, "run.seeds": 2}
    overrides.update({f"run.{k}": v for k, v in run.items()})
    return experiments.load(name, overrides)


def _rows(run_dir: Path) -> list[dict]:
    return [json.loads(line) for line in (run_dir / "metrics.jsonl").read_text().splitlines()]


def _leaves_equal(a, b) -> bool:
    return all(np.array_equal(np.asarray(x), np.asarray(y))
               for x, y in zip(jax.tree_util.tree_leaves(a), jax.tree_util.tree_leaves(b),
                               strict=True))


def test_every_experiment_file_loads_with_its_table3_values():
    table3 = {"ppo": (3e-4, 64), "sac": (3e-4, 256), "ddpg": (1e-3, 100), "td3": (1e-3, 100)}
    for name in experiments.EXPERIMENTS:
        exp = experiments.load(name)
        algo = name.split("_")[-1]
        assert exp.algorithm == algo
        assert exp.env == {"": "reach", "ea": "reach_ea", "em": "reach_em"}[
            name[:-len(algo)].rstrip("_")]
        lr, batch = table3[algo]
        # em_ppo's K-FAC takes minibatches of 4096 (named in its file, measured in BENCHMARKS)
        assert exp.agent.batch_size == (4096 if name == "em_ppo" else batch)
        assert exp.agent.gamma == 0.99
        if exp.agent.optimizer == "kfac":  # Table 3's rate is Adam's; K-FAC's step is KL-bound
            assert name.startswith("em_") and exp.agent.kfac.get("kl_clip", 0) > 0
        else:
            assert exp.agent.optimizer == "adam" and exp.agent.learning_rate == lr
    # every EM experiment takes Eq 27's natural gradient; em_sac is the make train default
    assert all(experiments.load(f"em_{a}").agent.optimizer == "kfac" for a in table3)
    assert experiments.load("ppo").agent.num_envs * experiments.load("ppo").agent.unroll_length \
        == 2048


def test_bad_values_are_rejected_before_compiling():
    from textile_mjx.agents import AgentConfigError

    with pytest.raises(AgentConfigError, match="learning_rate"):
        experiments.load("sac", {"agent.learning_rate": -3e-4})
    with pytest.raises(AgentConfigError, match="num_envs"):
        experiments.load("td3", {"agent.num_envs": 0})
    with pytest.raises(experiments.ExperimentError, match="valid"):
        experiments.load("ppo", {"agent.learnin_rate": 1e-3})
    with pytest.raises(experiments.UnknownExperimentError, match="em_sac"):
        experiments.load("em_sacc")


def test_resume_continues_to_the_same_parameters_as_an_uninterrupted_run(tmp_path):
    full = train.run(_tiny("ppo", updates=4), runs_dir=tmp_path / "a", progress=False,
                     log=lambda *_: None)
    part = train.run(_tiny("ppo", updates=2), runs_dir=tmp_path / "b", progress=False,
                     log=lambda *_: None)
    resumed = train.run(_tiny("ppo", updates=4), runs_dir=tmp_path / "b", resume=True,
                        progress=False, log=lambda *_: None)
    assert resumed.run_dir == part.run_dir
    assert [r["update"] for r in _rows(resumed.run_dir)] == [1, 2, 3, 4]
    assert _leaves_equal(resumed.state, full.state)
    # the restored state has the types of a fresh one: the update program did not compile again
    assert programs.built(_tiny("ppo", updates=4), 1).update._cache_size() == 1


def test_policy_is_saved_and_loads(tmp_path):
    result = train.run(_tiny("ppo", updates=1, eval_episodes=2), runs_dir=tmp_path,
                       progress=False, log=lambda *_: None)
    assert set(result.final_eval) >= {"success", "collision", "path_length_success"}
    from textile_mjx import load_policy

    policy = load_policy(result.run_dir, seed_index=1)
    state = policy.env.jit_reset(jax.random.PRNGKey(0))
    action = np.asarray(policy(state.obs))
    assert action.shape == (3,) and np.all(np.abs(action) <= 1.0)
    batch = np.asarray(policy(np.stack([state.obs, state.obs])))
    np.testing.assert_allclose(batch[0], action, atol=1e-6)
    with pytest.raises(FileNotFoundError):
        load_policy(tmp_path)
    for bad in (2, -1):
        with pytest.raises(IndexError, match=f"seed_index {bad} out of range: the run has 2"):
            load_policy(result.run_dir, seed_index=bad)

    # a policy saved on a GPU records cuda:0 as its arrays' device: it loads here all the same
    sharding = result.run_dir / "policy" / "params" / "_sharding"
    text = sharding.read_text()
    assert '\\"device_str\\": \\"cpu:0\\"' in text
    sharding.write_text(text.replace("cpu:0", "cuda:0"))
    moved = load_policy(result.run_dir, seed_index=1)
    assert _leaves_equal(moved.params, policy.params)
    assert _leaves_equal(jax.tree_util.tree_map(lambda x: x[1], moved.all_seeds), policy.params)


def test_keep_best_saves_the_policy_the_validation_spools_rated_best(tmp_path):
    """``run.keep_best``: the kept update per seed is the best (success, then return, the
    earliest of equals) of the metrics rows; the saved policy rolls out on the validation spools
    exactly as that row says, and ``final_eval`` is its roll-out on the held-out spools."""
    from textile_mjx import load_policy
    from textile_mjx.agents import evaluation

    exp = _tiny("ppo", updates=4, eval_episodes=3, eval_every=1, keep_best=True)
    result = train.run(exp, runs_dir=tmp_path, progress=False, log=lambda *_: None)
    rows = [r for r in _rows(result.run_dir) if "eval/success_per_seed" in r]
    assert [r["update"] for r in rows] == [1, 2, 3, 4]
    selection = json.loads((result.run_dir / "selection.json").read_text())
    kept = []
    for seed in range(2):
        score = [(r["eval/success_per_seed"][seed], r["eval/return_per_seed"][seed],
                  -r["update"]) for r in rows]
        kept.append(-max(score)[2])
        assert selection["validation_return_per_seed"][seed] == pytest.approx(max(score)[1])
    assert selection["update_per_seed"] == kept

    built = programs.built(exp, 1)
    # one compiled evaluator served the validation spools and the final held-out ones
    assert built.evaluator(exp)._cache_size() == 1
    keys = jax.random.split(jax.random.PRNGKey(exp.run.seed + 1), 2)
    validation = evaluation.validation_targets(built.env, 3)
    held_out = evaluation.held_out_targets(built.env, 3)
    assert not np.allclose(validation, held_out)
    params = load_policy(result.run_dir).all_seeds
    ev = jax.device_get(built.evaluator(exp)(params, keys, validation))
    by_update = {r["update"]: r for r in rows}
    for seed in range(2):
        row = by_update[kept[seed]]
        assert float(ev["return"][seed]) == pytest.approx(row["eval/return_per_seed"][seed],
                                                          rel=1e-6)
    ev = jax.device_get(built.evaluator(exp)(params, keys, held_out))
    np.testing.assert_allclose(result.final_eval["return"], ev["return"], rtol=1e-6)
    assert selection["held_out"]["return"] == pytest.approx(result.final_eval["return"])

    # resumed from update 2, the run keeps the same policies as the uninterrupted one
    train.run(_tiny("ppo", updates=2, eval_episodes=3, eval_every=1, keep_best=True),
              runs_dir=tmp_path / "b", progress=False, log=lambda *_: None)
    resumed = train.run(exp, runs_dir=tmp_path / "b", resume=True, progress=False,
                        log=lambda *_: None)
    again = json.loads((resumed.run_dir / "selection.json").read_text())
    assert again["update_per_seed"] == kept
    assert _leaves_equal(load_policy(resumed.run_dir).all_seeds, params)


def test_keep_best_without_evaluations_saves_the_last_policy_and_says_so(tmp_path):
    exp = _tiny("ppo", updates=1)  # run.eval_episodes = 0; the file's run.keep_best = true
    assert exp.run.keep_best and exp.run.eval_episodes == 0
    lines = []
    result = train.run(exp, runs_dir=tmp_path, progress=False, log=lines.append)
    assert any("no evaluations to choose by, the last policy is saved" in ln for ln in lines)
    assert not (result.run_dir / "selection.json").exists()
    from textile_mjx import load_policy

    last = programs.built(exp, 1).trainer.policy_params(result.state)
    assert _leaves_equal(load_policy(result.run_dir).all_seeds, last)


def test_keep_best_takes_a_boolean():
    with pytest.raises(experiments.ExperimentError, match="true or false, got 'yes'"):
        experiments.load("td3", {"run.keep_best": "yes"})
    assert experiments.parse_overrides(["run.keep_best=true", "run.keep_best2=false"]) == {
        "run.keep_best": True, "run.keep_best2": False}


def test_kill_9_then_resume_leaves_no_gap_or_duplicate(tmp_path):
    """A real SIGKILL mid-run; ``--resume`` finishes; metrics hold each update exactly once.

    The run is the resume test's tiny PPO program (the subprocess loads it from the session's
    compile cache, the resume in this process reuses it), made long enough that the first
    committed checkpoint comes well before the end."""
    overrides = [f"{k}={v}" for k, v in TINY["ppo"].items()] + [
        "run.seeds=2", "run.checkpoint_every=5", "run.eval_episodes=0", "env.episode_length=12"]
    updates, per_update = 300, TINY["ppo"]["agent.num_envs"] * TINY["ppo"]["agent.unroll_length"]
    args = [sys.executable, "-m", "textile_mjx", "train", "ppo",
            "--steps", str(updates * per_update),
            "--runs-dir", str(tmp_path), "--run-id", "r", "--no-progress"]
    for item in overrides:
        args += ["--set", item]
    run_dir = tmp_path / "ppo" / "r"
    proc = subprocess.Popen(args, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                            env={**os.environ})
    deadline = time.time() + 600
    while time.time() < deadline and proc.poll() is None:
        committed = [p for p in (run_dir / "checkpoints").glob("*")
                     if p.name.isdigit() and (p / "commit_success.txt").exists()]
        if committed:  # a checkpoint orbax has finished writing (not a tmp directory)
            break
        time.sleep(0.01)
    assert proc.poll() is None, "the run ended before it could be killed"
    os.kill(proc.pid, signal.SIGKILL)
    proc.wait()
    seen = [r["update"] for r in _rows(run_dir)] if (run_dir / "metrics.jsonl").exists() else []
    assert seen and seen[-1] < updates
    exp = experiments.load("ppo", {**experiments.parse_overrides(overrides),
                                      "run.total_steps": updates * per_update})
    resumed = train.run(exp, runs_dir=tmp_path, resume=True, run_id="r", progress=False,
                        log=lambda *_: None)
    assert [r["update"] for r in _rows(run_dir)] == list(range(1, updates + 1))
    assert resumed.updates == updates


# The default suite runs six of the twelve: every algorithm on the EM task with its file's
# optimizer (K-FAC), and PPO and SAC on the base task with Adam; the other six (the
# same trainers with Adam on the base or EA task, whose env variants tests/test_envs.py covers)
# run under `make test-slow`. The tests above build the tiny PPO program first (each run keeps
# the last four programs it built), so the PPO smoke run reuses it.
_SMOKE_DEFAULT = ("em_ppo", "em_sac", "em_ddpg", "em_td3", "ppo", "sac")


@pytest.mark.parametrize("name", [
    name if name in _SMOKE_DEFAULT else pytest.param(name, marks=pytest.mark.slow)
    for name in experiments.EXPERIMENTS])
def test_experiment_smoke_run_checkpoints_and_restores_bit_identically(name, tmp_path):
    exp = _tiny(name, updates=2)
    result = train.run(exp, runs_dir=tmp_path, progress=False, log=lambda *_: None)
    rows = _rows(result.run_dir)
    assert [r["update"] for r in rows] == [1, 2]
    losses = [k for k in rows[-1] if k.endswith("loss")]
    assert losses and all(np.isfinite(rows[-1][k]) for k in losses)
    manager = train._checkpointer(result.run_dir)
    assert manager.latest_step() == 2
    restored = train._restore(manager, 2, result.state)
    assert _leaves_equal(restored, result.state)
    # two seeds train different parameters
    from textile_mjx import agents

    trainer = agents.make_trainer(exp.algorithm, exp.make_env(), exp.agent)
    params = jax.tree_util.tree_leaves(trainer.policy_params(result.state)[1])
    assert any(not np.array_equal(np.asarray(p)[0], np.asarray(p)[1]) for p in params)


def test_metric_rows_keep_every_metric_per_seed():
    """Several seeds: every metric as its mean and as ``<key>_per_seed``; one seed: only the
    mean (plus ``success_per_seed``)."""
    from textile_mjx.train import _means

    two = _means({"success": np.array([1.0, 0.0]), "episode_return": np.array([1.0, 3.0]),
                  "env_steps": np.array([64, 64])}, "eval/")
    assert two == {"eval/success": 0.5, "eval/success_per_seed": [1.0, 0.0],
                   "eval/episode_return": 2.0, "eval/episode_return_per_seed": [1.0, 3.0]}
    one = _means({"success": np.array([1.0]), "episode_return": np.array([2.0])}, "")
    assert one == {"success": 1.0, "success_per_seed": [1.0], "episode_return": 2.0}


def test_only_process_0_writes_the_run_files_of_a_multi_process_run(tmp_path, monkeypatch):
    exp = experiments.load("sac")
    monkeypatch.setattr(jax, "process_count", lambda: 2)
    with pytest.raises(ValueError, match="run_id"):  # the hosts must agree on the folder
        train._run_dir(exp, tmp_path, resume=False, run_id=None)
    row = {"update": 1, "env_steps": 32, "wall_s": 0.1, "reward": 1.0}
    for index in (1, 0):  # process 1 may come first: it must not claim the folder
        monkeypatch.setattr(jax, "process_index", lambda index=index: index)
        run_dir = train._run_dir(exp, tmp_path, resume=False, run_id="shared")
        metrics = train._Metrics(run_dir, keep_through=None)
        metrics.write({**row, "process": index})
        metrics.close()
        written = sorted(p.name for p in run_dir.iterdir())
        if index == 1:
            assert written == []
    assert "experiment.json" in written and "metrics.jsonl" in written
    rows = [json.loads(ln) for ln in (run_dir / "metrics.jsonl").read_text().splitlines()]
    assert [r["process"] for r in rows] == [0]
    with pytest.raises(FileExistsError, match="holds a run"):  # never over an earlier run
        train._run_dir(exp, tmp_path, resume=False, run_id="shared")


def test_summary_shows_no_path_length_for_a_seed_without_success():
    exp = experiments.load("sac")
    ev = {"success": [0.5, 0.0], "collision": [0.1, 0.3], "path_length_success": [1.234, 0.0]}
    text = train.summary(exp, train.RunResult(Path("runs/sac/x"), 3, 96, ev, 1.0))
    assert "1.234, - (no success)" in text and "0.000" not in text


def test_runs_of_one_program_share_its_build():
    """Budget, seeds and periods leave the program alone; the agent config does not."""
    a = experiments.load("sac", {"run.seeds": 2, "run.total_steps": 64})
    b = experiments.load("sac", {"run.seeds": 3, "run.eval_episodes": 5, "run.time_limit_s": 9})
    c = experiments.load("sac", {"agent.learning_rate": 1e-3})
    built = programs.built(a, 1)
    assert programs.built(b, 1) is built and programs.built(c, 1) is not built
    assert built.evaluator(a) is built.evaluator(a) and built.evaluator(b) is not built.evaluator(a)
    for lr in (1e-4, 2e-4, 4e-4, 5e-4):  # four more programs: the least recently used goes
        programs.built(experiments.load("sac", {"agent.learning_rate": lr}), 1)
    assert programs.built(a, 1) is not built
