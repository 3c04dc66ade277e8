"""The training runner: seeds in one program, evaluation, metrics, checkpoints, resume, policy.

``run(exp)`` trains ``exp.run.seeds`` seeds of one experiment at once (``jax.vmap`` of the
trainer's ``init`` and ``update``, compiled once), each data-parallel over ``exp.run.devices``
devices when more than one (:mod:`textile_mjx.parallel`), and writes under
``runs/<experiment>/<run-id>/``:

    experiment.json   the validated experiment (algorithm, env, all three configs)
    metrics.jsonl     one line per logged update: update, env_steps (per seed), wall time, the
                      training metrics (mean over seeds, and ``<key>_per_seed`` lists), and the
                      evaluation (``eval/...``) on evaluation updates
    events.*          the same scalars as TensorBoard events
    checkpoints/      orbax checkpoints of the whole training state every ``checkpoint_every``
                      updates (the last 3 kept) and at the end
    policy/           the final policy of every seed (normalizer + policy params) and what is
                      needed to rebuild it: :func:`load_policy`
    selection.json    with ``run.keep_best`` or ``run.track_best`` (:mod:`textile_mjx.selection`):
                      which update's policy each seed kept, its validation and held-out
                      evaluations, and which of the two ``policy/`` holds (``judged``)

With ``run.keep_best`` the evaluations during training are on validation spools and each seed
keeps the policy of its best one (:mod:`textile_mjx.selection`), which the held-out spools then
judge (the run's ``final_eval``). ``run.track_best`` (with ``keep_best`` off) tracks the same
but saves and judges the last policy, the kept one's held-out evaluation written beside it.

Resume (``resume=True``) continues the newest run of the experiment (or ``run_id``) from its
latest checkpoint; metrics lines written after that checkpoint are dropped first, so the file
has neither gaps nor duplicates after a ``kill -9``. Training is deterministic given the seed,
so a resumed run reproduces the uninterrupted one.

Runs in one process that train the same program (same algorithm, env, env and agent configs
and devices; the budget, seeds, periods, held-out set size and time limit may differ: a sweep
over seeds or budgets, a resume) reuse its traced and compiled ``init``, ``update`` and
evaluation instead of tracing them again (:mod:`textile_mjx.programs`, the last four kept).
"""

from __future__ import annotations

import json
import math
import os
import sys
import time
from pathlib import Path
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from textile_mjx import agents, compile_cache, experiments, parallel, selection
from textile_mjx.programs import built as _built

__all__ = ["LoadedPolicy", "RunResult", "load_policy", "run"]

RUNS_DIR = Path("runs")


class RunResult(NamedTuple):
    """What :func:`run` returns: where the files are and the final evaluation."""

    run_dir: Path
    updates: int
    env_steps: int  # per seed
    final_eval: dict  # eval metric -> list over seeds
    wall_s: float
    state: Any = None  # the final training state (all seeds; data-parallel: per device)
    cache: compile_cache.CacheStats | None = None  # this run's compilations and cache hits


def _new_run_id(exp_dir: Path) -> str:
    stamp = time.strftime("%Y%m%d-%H%M%S")
    run_id, i = stamp, 1
    while (exp_dir / run_id).exists():
        i += 1
        run_id = f"{stamp}-{i}"
    return run_id


def _latest_run(exp_dir: Path) -> Path | None:
    runs = sorted(p for p in exp_dir.glob("*") if (p / "checkpoints").exists())
    return runs[-1] if runs else None


def _means(metrics: dict, prefix: str) -> dict:
    """Metrics (arrays over seeds) as their means and, for several seeds, the per-seed
    values as ``<key>_per_seed`` lists (``success_per_seed`` always); keys prefixed."""
    out = {}
    for k, v in metrics.items():
        if k == "env_steps":
            continue
        v = np.asarray(v)
        out[f"{prefix}{k}"] = float(np.mean(v))
        if v.size > 1 or k == "success":
            out[f"{prefix}{k}_per_seed"] = np.atleast_1d(v).astype(float).tolist()
    return out


def _run_dir(exp: experiments.Experiment, runs_dir: Path, resume: bool,
             run_id: str | None) -> Path:
    """The run's directory: the newest (or ``run_id``) to resume, else a new one."""
    exp_dir = runs_dir / exp.name
    if resume:
        run_dir = exp_dir / run_id if run_id else _latest_run(exp_dir)
        if run_dir is None or not (run_dir / "checkpoints").exists():
            raise FileNotFoundError(f"nothing to resume under {exp_dir}"
                                    + (f" (run {run_id})" if run_id else ""))
        return run_dir
    if run_id is None and jax.process_count() > 1:
        raise ValueError("a run over several processes (jax.distributed) needs run_id=, the same "
                         "on every host, so that they write into one run folder")
    run_dir = exp_dir / (run_id or _new_run_id(exp_dir))
    run_dir.mkdir(parents=True, exist_ok=True)  # other hosts may have made it already
    if _primary():
        if (run_dir / "experiment.json").exists():
            raise FileExistsError(f"{run_dir} holds a run already (resume it, or pick a new "
                                  "run id)")
        (run_dir / "experiment.json").write_text(json.dumps(exp.to_dict(), indent=2) + "\n")
    return run_dir


def _primary() -> bool:
    """Whether this process writes the run's own files (``experiment.json``, metrics, events):
    the only process on one host, process 0 of a multi-host run (``jax.distributed``). The
    orbax checkpoints and the policy are written by all processes together, as orbax requires."""
    return jax.process_index() == 0


class _Metrics:
    """``metrics.jsonl`` + TensorBoard, truncated to a checkpoint on resume."""

    def __init__(self, run_dir: Path, keep_through: int | None):
        self.path = run_dir / "metrics.jsonl"
        self.fh = self.tb = None
        if not _primary():  # another process writes them
            return
        if keep_through is not None and self.path.exists():
            kept = []
            for line in self.path.read_text().splitlines():
                try:
                    row = json.loads(line)
                except json.JSONDecodeError:  # a line cut short by a kill
                    continue
                if row["update"] <= keep_through:
                    kept.append(line)
            self.path.write_text("".join(ln + "\n" for ln in kept))
        self.fh = open(self.path, "a")
        try:
            from tensorboardX import SummaryWriter

            self.tb = SummaryWriter(str(run_dir))
        except ImportError:  # pragma: no cover - tensorboardX ships with brax
            self.tb = None

    def write(self, row: dict):
        if self.fh is None:
            return
        self.fh.write(json.dumps(row) + "\n")
        if self.tb is not None:
            for key, value in row.items():
                if isinstance(value, (int, float)) and key not in ("update", "env_steps"):
                    self.tb.add_scalar(key, value, row["env_steps"])

    def flush(self):
        if self.fh is None:
            return
        self.fh.flush()
        os.fsync(self.fh.fileno())
        if self.tb is not None:
            self.tb.flush()

    def close(self):
        if self.fh is None:
            return
        self.flush()
        self.fh.close()
        if self.tb is not None:
            self.tb.close()


def _checkpointer(run_dir: Path):
    import orbax.checkpoint as ocp

    return ocp.CheckpointManager(
        (run_dir / "checkpoints").resolve(),
        options=ocp.CheckpointManagerOptions(max_to_keep=3, create=True))


def _save(manager, update: int, state) -> None:
    import orbax.checkpoint as ocp

    manager.save(update, args=ocp.args.StandardSave(state), force=True)
    manager.wait_until_finished()


def _restore(manager, update: int, like):
    import orbax.checkpoint as ocp

    abstract = jax.tree_util.tree_map(ocp.utils.to_shape_dtype_struct, like)
    return manager.restore(update, args=ocp.args.StandardRestore(abstract))


def run(exp: experiments.Experiment, runs_dir: Path | str = RUNS_DIR, resume: bool = False,
        run_id: str | None = None, progress: bool = True, log=print) -> RunResult:
    """Train experiment ``exp`` (see the module docstring); returns a :class:`RunResult`."""
    t0, cache_before = time.time(), _log_cache(exp, log)
    cfg = exp.run
    n_devices = parallel.check_devices(exp.agent, cfg.devices)
    built = _built(exp, n_devices)
    trainer, init, update, one_copy = built.trainer, built.init, built.update, built.one_copy
    steps_per_update = trainer.env_steps_per_update
    n_updates = max(1, math.ceil(cfg.total_steps / steps_per_update))

    run_dir = _run_dir(exp, Path(runs_dir), resume, run_id)
    keys = jax.random.split(jax.random.PRNGKey(cfg.seed), cfg.seeds)
    if n_devices > 1:
        log(f"{exp.name}: data-parallel over {n_devices} {jax.default_backend()} devices")
    evaluate, eval_keys = built.evaluator(exp), jax.random.split(
        jax.random.PRNGKey(cfg.seed + 1), cfg.seeds)
    held_out, during, keep_best = _spools(exp, built.env, log)

    state = init(keys)
    best = selection.Kept.start(jax.device_get(one_copy(trainer.policy_params(state)))) \
        if keep_best else None
    manager = _checkpointer(run_dir)
    start = _resume_from(manager, run_dir, log) if resume else 0
    if start:
        saved = _restore(manager, start, selection.checkpoint(state, best))
        state, best = selection.from_checkpoint(saved, best)
    metrics_log = _Metrics(run_dir, keep_through=start if resume else None)
    bar = _progress_bar(exp.name, n_updates, start) if progress else None
    last_eval: dict = {}
    u = start
    while u < n_updates:
        u += 1
        state, m = update(state)
        if cfg.time_limit_s and time.time() - t0 > cfg.time_limit_s:
            jax.block_until_ready(m)
            n_updates = u  # the last update: evaluate, checkpoint, save
        row = {}
        if u % cfg.log_every == 0 or u == n_updates:
            row.update(_means(jax.device_get(one_copy(m)), ""))
        if cfg.eval_episodes and (u % cfg.eval_every == 0 or u == n_updates):
            params = one_copy(trainer.policy_params(state))
            ev = jax.device_get(evaluate(params, eval_keys, during))
            last_eval = {k: np.asarray(v).tolist() for k, v in ev.items()}
            row.update(_means(ev, "eval/"))
            if best is not None:
                best = best.offer(u, jax.device_get(params), ev)
        if row:
            row = {"update": u, "env_steps": u * steps_per_update,
                   "wall_s": round(time.time() - t0, 3), **row}
            metrics_log.write(row)
            if bar is not None:
                _show(bar, row)
        if bar is not None:
            bar.update(1)
        if u % cfg.checkpoint_every == 0 or u == n_updates:
            metrics_log.flush()
            _save(manager, u, selection.checkpoint(state, best))
    if bar is not None:
        bar.close()
    metrics_log.close()
    last = one_copy(trainer.policy_params(state))

    def judge(params):
        return evaluate(params, eval_keys, held_out)

    if best is None:
        save_policy(run_dir / "policy", exp, last)
    elif cfg.keep_best:  # the kept policies, judged on the held-out spools
        last_eval = _kept_final(run_dir, exp, best, last, judge, steps_per_update)
    else:  # run.track_best: the last policies judged, the kept ones reported beside them
        last_eval = _last_final(run_dir, exp, best, last, judge, steps_per_update)
    result = RunResult(run_dir, u, u * steps_per_update, last_eval, time.time() - t0, state,
                       _cache_delta(cache_before, compile_cache.stats()))
    log(summary(exp, result))
    if best is not None:
        log(best.summary(u))
    return result


def _spools(exp: experiments.Experiment, env, log):
    """``(held-out, during, tracked)``: the held-out spools, those of the evaluations during
    training (the validation ones with ``run.keep_best`` or ``track_best``) and whether the run
    tracks its best policies (not without evaluations: then the log says so)."""
    cfg, episodes = exp.run, max(exp.run.eval_episodes, 1)
    held_out = agents.evaluation.held_out_targets(env, episodes)
    keep_best = (cfg.keep_best or cfg.track_best) and cfg.eval_episodes > 0
    if (cfg.keep_best or cfg.track_best) and not keep_best:
        log(f"{exp.name}: run.keep_best / track_best with run.eval_episodes = 0: no "
            "evaluations to choose by, the last policy is saved")
    during = agents.evaluation.validation_targets(env, episodes) if keep_best else held_out
    return held_out, during, keep_best


def _kept_final(run_dir: Path, exp: experiments.Experiment, best: selection.Kept, last,
                evaluate, steps_per_update: int) -> dict:
    """Save the kept policies, evaluate them (``evaluate(params)``, the held-out spools) and
    write ``selection.json``; their evaluation as lists over seeds."""
    final = jax.device_get(evaluate(best.on_device_of(last)))
    final = {k: np.asarray(v).tolist() for k, v in final.items()}
    save_policy(run_dir / "policy", exp, best.params)
    if _primary():
        best.write(run_dir, steps_per_update, final)
    return final


def _last_final(run_dir: Path, exp: experiments.Experiment, best: selection.Kept, last,
                evaluate, steps_per_update: int) -> dict:
    """Save the last policies (``run.track_best``), evaluate them and the kept ones on the
    held-out spools, and write ``selection.json`` (``judged: last``); the last policies'
    evaluation as lists over seeds."""
    final = {k: np.asarray(v).tolist() for k, v in jax.device_get(evaluate(last)).items()}
    kept = jax.device_get(evaluate(best.on_device_of(last)))
    save_policy(run_dir / "policy", exp, last)
    if _primary():
        best.write(run_dir, steps_per_update, {k: np.asarray(v).tolist() for k, v in kept.items()},
                   judged="last")
    return final


def _log_cache(exp: experiments.Experiment, log) -> compile_cache.CacheStats:
    """Log the compile cache's folder (the run's first line); its counts so far."""
    where = compile_cache.folder()
    log(f"{exp.name}: compile cache {where if where else 'off'}")
    return compile_cache.stats()


def _cache_delta(before: compile_cache.CacheStats,
                 after: compile_cache.CacheStats) -> compile_cache.CacheStats:
    return compile_cache.CacheStats(*(a - b for a, b in zip(after, before, strict=True)))


def _resume_from(manager, run_dir: Path, log) -> int:
    """The update of the latest checkpoint to resume from; a named error if there is none."""
    latest = manager.latest_step()
    if latest is None:
        raise FileNotFoundError(f"no checkpoint in {run_dir / 'checkpoints'}")
    log(f"resuming {run_dir} from update {latest}")
    return latest


def _progress_bar(name: str, total: int, start: int):
    from tqdm import tqdm

    return tqdm(total=total, initial=start, desc=name, unit="upd", file=sys.stderr,
                dynamic_ncols=True)


def _show(bar, row: dict) -> None:
    """Live reward, training success and the latest evaluation's success on the progress bar."""
    nan = float("nan")
    bar.set_postfix(reward=f"{row.get('step_reward', nan):.3f}",
                    success=f"{row.get('success_from_a', row.get('success', nan)):.2f}",
                    eval=f"{row['eval/success']:.2f}" if "eval/success" in row else "-")


def summary(exp: experiments.Experiment, result: RunResult) -> str:
    """A few lines: held-out success and path length per seed, and where the files are."""
    ev = result.final_eval
    lines = [f"{exp.name}: {result.updates} updates, {result.env_steps:,} env steps per seed, "
             f"{result.wall_s:.0f} s"]
    if ev:
        succ = ", ".join(f"{s:.2f}" for s in ev["success"])
        coll = ", ".join(f"{s:.2f}" for s in ev["collision"])
        path = ", ".join(f"{p:.3f}" if s > 0 else "- (no success)"
                         for p, s in zip(ev["path_length_success"], ev["success"], strict=True))
        lines.append(f"  held-out success per seed: {succ} (mean {np.mean(ev['success']):.2f}); "
                     f"collision: {coll}")
        lines.append(f"  path length of successful episodes [m]: {path}")
    c = result.cache
    if c is not None and c.requests:
        lines.append(f"  programs: {c.requests}, {c.hits} of them loaded from the compile "
                     f"cache, {c.requests - c.hits} compiled ({c.written} written to it)")
    lines.append(f"  files: {result.run_dir} (metrics.jsonl, TensorBoard events, checkpoints/, "
                 "policy/)")
    return "\n".join(lines)


# ----------------------------------------------------------------------------- policies
def save_policy(path: Path, exp: experiments.Experiment, params) -> Path:
    """Write the policy params of every seed and the experiment that defines the networks."""
    import orbax.checkpoint as ocp

    path = Path(path).resolve()
    path.mkdir(parents=True, exist_ok=True)
    if _primary():
        (path / "experiment.json").write_text(json.dumps(exp.to_dict(), indent=2) + "\n")
    with ocp.StandardCheckpointer() as ckpt:
        ckpt.save(path / "params", params, force=True)
    return path


class LoadedPolicy(NamedTuple):
    """A trained policy: ``act(obs) -> action`` (deterministic; batched obs fine)."""

    experiment: experiments.Experiment
    env: Any
    params: Any  # (normalizer, policy) params of the chosen seed
    act: Any
    all_seeds: Any  # the params of every seed of the run, stacked on axis 0

    def __call__(self, obs):
        return self.act(obs)


def load_policy(path: str | Path, seed_index: int = 0) -> LoadedPolicy:
    """Load ``runs/<exp>/<run-id>/policy`` (or the run directory itself).

    Example::

        policy = textile_mjx.load_policy("runs/em_sac/20261214-101500")
        env = policy.env
        state = env.jit_reset(jax.random.PRNGKey(0))
        action = policy(state.obs)
    """
    import orbax.checkpoint as ocp

    path = Path(path).resolve()
    if (path / "policy").is_dir():
        path = path / "policy"
    spec_file = path / "experiment.json"
    if not spec_file.exists():
        raise FileNotFoundError(f"{path} holds no saved policy (experiment.json missing)")
    spec = json.loads(spec_file.read_text())
    agent_cls = agents.config_class(spec["algorithm"])
    agent_cfg = agent_cls(**{k: tuple(v) if isinstance(v, list) else v
                             for k, v in spec["agent"].items()})
    run_cfg = experiments.RunConfig(**spec["run"])
    exp = experiments.Experiment(spec["name"], spec["description"], spec["algorithm"],
                                 spec["env"], spec["env_overrides"], agent_cfg, run_cfg)
    if not 0 <= seed_index < run_cfg.seeds:
        raise IndexError(f"seed_index {seed_index} out of range: the run has {run_cfg.seeds} seeds")
    env = exp.make_env()
    trainer = agents.make_trainer(exp.algorithm, env, agent_cfg)
    like = jax.eval_shape(jax.vmap(trainer.init),
                          jax.random.split(jax.random.PRNGKey(0), run_cfg.seeds))
    # onto the device here, not the checkpoint's own (a GPU run records cuda:0), so that a
    # policy trained on a GPU loads on a CPU-only machine
    here = jax.sharding.SingleDeviceSharding(jax.local_devices()[0])
    abstract = jax.tree_util.tree_map(
        lambda x: jax.ShapeDtypeStruct(x.shape, x.dtype, sharding=here),
        trainer.policy_params(like))
    with ocp.StandardCheckpointer() as ckpt:
        stacked = ckpt.restore(path / "params", abstract)
    params = jax.tree_util.tree_map(lambda x: x[seed_index], stacked)
    policy = trainer.make_policy(params, deterministic=True)
    key = jax.random.PRNGKey(0)

    @jax.jit
    def act(obs):
        obs = jnp.asarray(obs, jnp.float32)
        if obs.ndim == 1:
            return policy(obs, key)
        return jax.vmap(lambda o: policy(o, key))(obs)

    return LoadedPolicy(exp, env, params, act, stacked)

