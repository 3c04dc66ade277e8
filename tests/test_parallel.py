"""Data-parallel training over several devices (``run.devices``, :mod:`textile_mjx.parallel`).

JAX fixes its device count when it starts, so the checks on two devices run in a subprocess:
this file run as a script with ``XLA_FLAGS=--xla_force_host_platform_device_count=2``, which
writes what it measured to a JSON file (:func:`_worker`). One subprocess serves all the gradient
step tests, one all the training-update tests; the training run through the CLI has its own
(slow set). The validation tests run here, on this process's device(s).

What must hold on two devices: a data-parallel gradient step on a batch split in two takes the
step of one device on the whole batch (the gradients are averaged, PPO's advantages normalised
over the whole minibatch, the observation statistics merged); after data-parallel updates the
parameters, optimizer states and normalisers of both devices are bit-identical, while their
envs differ; and ``train`` with ``--devices 2`` writes metrics, checkpoints that resume, and a
policy that ``load_policy`` loads.
"""

from __future__ import annotations

import dataclasses
import json
import os
import subprocess
import sys
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import optax
import pytest
from brax.training import distribution, types

from textile_mjx import cli, experiments, parallel, train
from textile_mjx.agents import common, config_class, make_trainer, ppo

sys.path.insert(0, str(Path(__file__).resolve().parent))
from test_agents_offpolicy import PointEnv  # noqa: E402  (the tiny env of the agent tests)

DEVICES = 2
ALGOS = ("ppo", "sac", "td3", "ddpg")
OFF_POLICY = dict(num_envs=4, batch_size=16, hidden_sizes=(16, 16), replay_size=64,
                  min_replay_size=8, grad_updates_per_step=2, updates_per_call=2)
TINY = {"ppo": dict(num_envs=4, unroll_length=4, batch_size=8, num_epochs=2,
                    policy_hidden_sizes=(16, 16), value_hidden_sizes=(16, 16)),
        "sac": OFF_POLICY, "td3": OFF_POLICY, "ddpg": OFF_POLICY}
#: (algorithm, optimizer) pairs trained data-parallel by the "identical" check
IDENTICAL = (("ppo", "kfac"), ("sac", "kfac"), ("td3", "kfac"))
#: the reach-env PPO run of the "train" check (16 env steps per update)
TRAIN_SET = {"agent.num_envs": 4, "agent.unroll_length": 4, "agent.batch_size": 8,
             "agent.num_epochs": 1, "agent.policy_hidden_sizes": (16,),
             "agent.value_hidden_sizes": (16,), "env.episode_length": 12,
             "run.eval_episodes": 2, "run.eval_every": 1, "run.checkpoint_every": 1}


# ----------------------------------------------------------------------------- subprocess
def _two_devices(out_dir: Path, *checks: str) -> dict:
    """Run :func:`_worker` on two CPU devices in a subprocess; its JSON results."""
    out = out_dir / "results.json"
    env = {**os.environ, "JAX_PLATFORMS": "cpu",
           "XLA_FLAGS": (os.environ.get("XLA_FLAGS", "")
                         + f" --xla_force_host_platform_device_count={DEVICES}").strip()}
    proc = subprocess.run([sys.executable, __file__, str(out), *checks], env=env,
                          capture_output=True, text=True, timeout=1800)
    if proc.returncode != 0:
        pytest.fail(f"the two-device worker failed ({proc.returncode}):\n{proc.stderr[-6000:]}")
    return json.loads(out.read_text())


@pytest.fixture(scope="module")
def gradients(tmp_path_factory) -> dict:
    """The gradient-step checks on two devices (:func:`_check_gradients`)."""
    results = _two_devices(tmp_path_factory.mktemp("gradients"), "gradients")
    assert results["devices"] == DEVICES
    return results["gradients"]


@pytest.fixture(scope="module")
def identical(tmp_path_factory) -> dict:
    """The training-update checks on two devices (:func:`_check_identical`)."""
    results = _two_devices(tmp_path_factory.mktemp("identical"), "identical")
    assert results["devices"] == DEVICES
    return results["identical"]


# ----------------------------------------------------------------------------- two devices
@pytest.mark.parametrize("algo", ALGOS)
def test_split_batch_step_equals_the_whole_batch_step(gradients, algo):
    r = gradients[algo]
    # SGD steps (rate 1): the parameter change is minus the gradient, of every network
    assert r["step_scale"] > 1e-3
    assert r["error"] <= 2e-6 * max(r["step_scale"], 1.0), r
    assert r["metrics_error"] <= 2e-5, r
    assert r["copies_identical"]
    # without the averaging a device's step is its half's: far from the whole batch's
    assert r["unaveraged_error"] > 1e-3 * r["step_scale"], r


def test_normaliser_of_split_batch_equals_the_whole_batch(gradients):
    r = gradients["normalizer"]
    assert r["error"] < 1e-6 and r["count"] == r["whole_count"], r


@pytest.mark.parametrize("pair", IDENTICAL, ids=lambda p: "-".join(p))
def test_parameters_stay_identical_on_every_device(identical, pair):
    r = identical["-".join(pair)]
    assert r["differing"] == [], r  # params, optimizer states (K-FAC factors), normaliser
    assert r["finite"] and r["moved"], r
    assert r["envs_differ"], r  # each device steps its own envs: the identity is not trivial
    assert r["env_steps"] == r["expected_env_steps"], r
    assert r["metrics_identical"], r


@pytest.mark.slow
def test_train_on_two_devices_writes_metrics_resumes_and_saves_a_loadable_policy(tmp_path):
    r = _two_devices(tmp_path, "train")["train"]
    assert r["rc"] == 0
    assert r["updates"] == [1, 2, 3] and r["env_steps"] == [16, 32, 48], r
    assert r["losses_finite"] and r["has_eval"], r
    assert r["action_shape"] == [3] and r["action_in_bounds"], r
    assert r["copies_identical"], r
    assert r["resumed_from"] == 2


# ----------------------------------------------------------------------------- validation
def test_devices_option_is_validated():
    for bad in (0, -2, "two", True, 1.5):
        with pytest.raises(experiments.ExperimentError, match="run.devices"):
            experiments.RunConfig(devices=bad)
    assert experiments.RunConfig(devices="all").devices == "all"
    assert experiments.load("sac", {"run.devices": "all"}).run.devices == "all"


def test_config_that_does_not_split_raises_named_error():
    with pytest.raises(parallel.DevicesError, match="num_envs = 4 does not split"):
        experiments.load("ppo", {"agent.num_envs": 4, "agent.unroll_length": 4,
                                 "agent.batch_size": 8, "run.devices": 3})
    with pytest.raises(parallel.DevicesError, match="batch_size = 100 does not split"):
        experiments.load("td3", {"agent.num_envs": 8, "run.devices": 8})
    # 4 minibatches of whole env sequences need 4 envs on each device, not 2
    with pytest.raises(parallel.DevicesError, match="not a valid agent config"):
        experiments.load("ppo", {"agent.num_envs": 4, "agent.unroll_length": 4,
                                 "agent.batch_size": 4, "run.devices": 2})


def test_more_devices_than_there_are_raises_named_error_before_compiling(tmp_path):
    n = 2 * jax.device_count()
    fits = {"agent.num_envs": 4 * n, "agent.batch_size": 8 * n}
    with pytest.raises(parallel.DevicesError, match="xla_force_host_platform_device_count"):
        experiments.load("sac", {**fits, "run.devices": n})
    exp = experiments.load("sac", fits)
    exp = dataclasses.replace(exp, run=dataclasses.replace(exp.run, devices=n))
    with pytest.raises(parallel.DevicesError, match=f"run.devices = {n}"):
        train.run(exp, runs_dir=tmp_path, progress=False, log=lambda *_: None)
    assert not any(tmp_path.iterdir())  # no run directory: it stopped first


def test_cli_devices_flag_errors_name_the_option(capsys):
    assert cli.main(["train", "ppo", "--devices", "0"]) == cli.BAD_INPUT
    assert "run.devices must be an integer >= 1 or 'all'" in capsys.readouterr().err
    assert cli.main(["train", "ppo", "--devices", "3"]) == cli.BAD_INPUT
    assert "does not split evenly over run.devices = 3" in capsys.readouterr().err


def test_local_config_is_one_device_share():
    cfg = config_class("sac")(num_envs=8, batch_size=32, replay_size=1001, min_replay_size=9)
    share = parallel.local_config(cfg, 2)
    assert (share.num_envs, share.batch_size, share.replay_size, share.min_replay_size) == \
        (4, 16, 500, 5)
    assert share.learning_rate == cfg.learning_rate
    assert parallel.local_config(cfg, 1) is cfg
    p = parallel.local_config(config_class("ppo")(num_envs=8, unroll_length=4, batch_size=8), 2)
    assert (p.num_envs, p.batch_size, p.num_minibatches) == (4, 4, 4)


# ----------------------------------------------------------------------------- the worker
class _MeanAction(distribution.NormalTanhDistribution):
    """SAC's action distribution with every sample at its mean, so that a batch and its halves
    see the same actions (the draws of a key depend on the batch's shape)."""

    def sample_no_postprocessing(self, parameters, seed):
        return self.create_dist(parameters).loc


def _sgd_trainer(algo: str, env, cfg, axis_name=None):
    """A trainer whose every optimizer is plain SGD (rate 1): its step is minus the gradient."""
    trainer = make_trainer(algo, env, cfg, axis_name=axis_name)
    for name in ("optimizer", "policy_optimizer", "q_optimizer", "alpha_optimizer"):
        if hasattr(trainer, name):
            setattr(trainer, name, optax.with_extra_args_support(optax.sgd(1.0)))
    if algo == "sac":
        dist = trainer.networks.parametric_action_distribution
        trainer.networks = dataclasses.replace(
            trainer.networks, parametric_action_distribution=_MeanAction(
                env.action_size, dist._min_std, dist._var_scale))
    return trainer


def _random_batch(env, n: int, key) -> types.Transition:
    ks = jax.random.split(key, 6)
    return types.Transition(
        observation=jax.random.normal(ks[0], (n, env.observation_size)),
        action=jax.random.uniform(ks[1], (n, env.action_size), minval=-1.0, maxval=1.0),
        reward=jax.random.normal(ks[2], (n,)),
        discount=jax.random.bernoulli(ks[3], 0.8, (n,)).astype(jnp.float32),
        next_observation=jax.random.normal(ks[4], (n, env.observation_size)),
        extras={"state_extras": {
            "truncation": jax.random.bernoulli(ks[5], 0.3, (n,)).astype(jnp.float32)}})


def _step_fn(algo: str, trainer):
    """``step(params, opt_state, normalizer, batch) -> (params, metrics)``, one gradient step
    (TD3/DDPG: one that moves the actor too)."""
    key = jax.random.PRNGKey(7)
    if algo == "ppo":
        def step(params, opt_state, normalizer, batch):
            params, _, m = ppo.sgd_step(trainer, params, opt_state, normalizer, batch, key)
            return params, m
    else:
        def step(params, opt_state, normalizer, batch):
            params, _, m = trainer.sgd_step(params, opt_state, normalizer, batch, key, 1)
            return params, m
    return step


def _max_abs(a, b) -> float:
    return max(float(np.max(np.abs(np.asarray(x) - np.asarray(y))))
               for x, y in zip(jax.tree_util.tree_leaves(a), jax.tree_util.tree_leaves(b),
                               strict=True))


def _copies_identical(tree) -> bool:
    return all(np.array_equal(np.asarray(x)[0], np.asarray(x)[i])
               for x in jax.tree_util.tree_leaves(tree) for i in range(1, np.shape(x)[0]))


def _split(tree):
    """A batch pytree split into one equal share per device (a leading device axis)."""
    return jax.tree_util.tree_map(lambda x: x.reshape(DEVICES, -1, *x.shape[1:]), tree)


def _one_algorithm_step(algo: str, env, mesh) -> dict:
    cfg = config_class(algo)(**TINY[algo], **{"ppo": {"entropy_cost": 0.0},
                                               "td3": {"target_noise": 0.0}}.get(algo, {}))
    whole = _sgd_trainer(algo, env, cfg)
    share = parallel.local_config(cfg, DEVICES)
    state = whole.init(jax.random.PRNGKey(1))
    if algo == "ppo":  # a real rollout, with its policy extras: [envs, time]
        pool = common.reset_pool(env, jax.random.PRNGKey(2), cfg.num_envs)
        batch = ppo.collect(whole, state, pool, jax.random.PRNGKey(3))[2]
    else:
        batch = _random_batch(env, cfg.batch_size, jax.random.PRNGKey(3))
    normalizer = common.update_normalizer(state.normalizer, batch.observation)
    args = (state.params, state.opt_state, normalizer)
    ref_params, ref_metrics = jax.jit(_step_fn(algo, whole))(*args, batch)
    split_args = (*parallel.replicate(args, DEVICES), _split(batch))
    out = {}
    for name, axis in (("averaged", parallel.AXIS), ("unaveraged", None)):
        step = _step_fn(algo, _sgd_trainer(algo, env, share, axis_name=axis))
        out[name] = jax.jit(parallel.over_devices(step, mesh))(*split_args)
    params, metrics = out["averaged"]
    return {"step_scale": _max_abs(ref_params, state.params),
            "error": _max_abs(parallel.first(params), ref_params),
            # (brax's PPO loss logs more than the data-parallel one: the keys of the latter)
            "metrics_error": _max_abs(parallel.first(metrics),
                                      {k: ref_metrics[k] for k in metrics}),
            "copies_identical": _copies_identical(params),
            "unaveraged_error": _max_abs(parallel.first(out["unaveraged"][0]), ref_params)}


def _normalizer_check(env, mesh) -> dict:
    obs = jax.random.normal(jax.random.PRNGKey(4), (16, env.observation_size)) * 3.0 + 1.0
    start = common.update_normalizer(common.init_normalizer(env.observation_size),
                                     jax.random.normal(jax.random.PRNGKey(5), (8, 3)))
    whole = common.update_normalizer(start, obs)

    def update(norm, x):
        return common.update_normalizer(norm, x, axis_name=parallel.AXIS)

    split = parallel.first(jax.jit(parallel.over_devices(update, mesh))(
        parallel.replicate(start, DEVICES), _split(obs)))
    return {"error": max(_max_abs(split.mean, whole.mean), _max_abs(split.std, whole.std)),
            "count": int(split.count), "whole_count": int(whole.count)}


def _check_gradients() -> dict:
    env, mesh = PointEnv(), parallel.make_mesh(DEVICES)
    out = {algo: _one_algorithm_step(algo, env, mesh) for algo in ALGOS}
    out["normalizer"] = _normalizer_check(env, mesh)
    return out


def _check_identical() -> dict:
    env, out = PointEnv(), {}
    for algo, optimizer in IDENTICAL:
        cfg = config_class(algo)(**TINY[algo], optimizer=optimizer)
        dp = parallel.make(algo, env, cfg, DEVICES)
        state = dp.init(parallel.replicate(jax.random.split(jax.random.PRNGKey(0), 2), DEVICES))
        start = jax.device_get(state.params)
        updates = 3
        for _ in range(updates):
            state, metrics = dp.update(state)
        kept = (state.params, state.opt_state, state.normalizer)
        differing = [jax.tree_util.keystr(path) for path, x in
                     jax.tree_util.tree_flatten_with_path(kept)[0]
                     if not _copies_identical(x)]
        whole = make_trainer(algo, env, cfg)
        out[f"{algo}-{optimizer}"] = {
            "differing": differing,
            "finite": all(bool(np.all(np.isfinite(x))) for x in jax.tree_util.tree_leaves(kept)),
            "moved": _max_abs(start, state.params) > 0,
            "envs_differ": not np.array_equal(np.asarray(state.env_state.obs)[0],
                                              np.asarray(state.env_state.obs)[1]),
            "env_steps": np.asarray(state.env_steps).tolist(),
            "expected_env_steps": [[updates * whole.env_steps_per_update] * 2] * DEVICES,
            "metrics_identical": _copies_identical(metrics)}
    return out


def _check_train(out_dir: Path) -> dict:
    from textile_mjx import load_policy

    sets = [arg for k, v in TRAIN_SET.items() for arg in ("--set", f"{k}={v}")]
    common_args = ["ppo", "--devices", str(DEVICES), "--seeds", "2", "--runs-dir", str(out_dir),
                   "--run-id", "dp", "--no-progress", *sets]
    rc = cli.main(["train", *common_args, "--steps", "32"])
    exp = experiments.load("ppo", {**{k: v for k, v in TRAIN_SET.items()},
                                   "run.devices": DEVICES, "run.seeds": 2,
                                   "run.total_steps": 48})
    resumed = []
    result = train.run(exp, runs_dir=out_dir, resume=True, run_id="dp", progress=False,
                       log=resumed.append)
    rows = [json.loads(line) for line in (result.run_dir / "metrics.jsonl").read_text()
            .splitlines()]
    policy = load_policy(result.run_dir, seed_index=1)
    action = np.asarray(policy(policy.env.jit_reset(jax.random.PRNGKey(0)).obs))
    return {"rc": rc, "updates": [r["update"] for r in rows],
            "env_steps": [r["env_steps"] for r in rows],
            "losses_finite": all(np.isfinite(r["loss"]) for r in rows),
            "has_eval": all("eval/success" in r for r in rows),
            "action_shape": list(action.shape),
            "action_in_bounds": bool(np.all(np.abs(action) <= 1.0)),
            "copies_identical": _copies_identical(result.state.params),
            "resumed_from": int(next(m for m in resumed if "resuming" in m).split()[-1])}


def _worker(out: str, checks: list[str]) -> None:
    """Run ``checks`` (gradients, identical, train) on this process's devices; write JSON."""
    results = {"devices": jax.device_count()}
    for check in checks:
        if check == "train":
            results[check] = _check_train(Path(out).parent / "runs")
        else:
            results[check] = {"gradients": _check_gradients,
                              "identical": _check_identical}[check]()
    Path(out).write_text(json.dumps(results, indent=1))


if __name__ == "__main__":
    _worker(sys.argv[1], sys.argv[2:])
