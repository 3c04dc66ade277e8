"""The programs of a training run, built once per process for each program.

:func:`built` returns an experiment's env, trainer, jitted ``init`` / ``update`` (all seeds in
one program, ``vmap``; data-parallel through :mod:`textile_mjx.parallel` for several devices)
and its held-out evaluators, and keeps them (the last four programs) so that another run of the
same program in the process (a sweep over seeds or budgets, a resume) neither traces nor
compiles again. The key is everything the programs depend on: the algorithm, env, env
overrides, agent config and device count. With the compile cache on, the traced programs are
also kept on disk (:mod:`textile_mjx.saved_programs`), so another process skips tracing too.
"""

from __future__ import annotations

import dataclasses
import json
from typing import Any, NamedTuple

import jax

from textile_mjx import agents, experiments, parallel
from textile_mjx.agents import evaluation
from textile_mjx.saved_programs import SavedProgram


def programs(exp: experiments.Experiment, env, trainer: agents.Trainer, n_devices: int,
             key: str | None = None):
    """``init(keys)`` and ``update(state)``, all seeds in one program (``vmap``), saved and
    compiled once (:class:`~textile_mjx.saved_programs.SavedProgram`, ``key`` naming what they
    depend on; ``None``: not saved) and, for ``n_devices > 1``, data-parallel over the devices
    (:mod:`textile_mjx.parallel`, jitted); and ``one_copy(tree)``, the copy of a state's or
    metrics' pytree to read (:func:`textile_mjx.parallel.first`)."""
    if n_devices == 1:
        init = SavedProgram(jax.vmap(trainer.init), "init", key)
        device = jax.devices()[0]
        # committed to the device, as a state restored from a checkpoint is: one compiled
        # update program serves both (an uncommitted argument compiles another)
        return (lambda keys: jax.device_put(init(keys), device),
                SavedProgram(jax.vmap(trainer.update), "update", key,
                             donate_argnums=(0,)),  # the state (replay buffer)
                lambda tree: tree)
    dp = parallel.make(exp.algorithm, env, exp.agent, n_devices)
    return (lambda keys: dp.init(parallel.replicate(keys, n_devices)), dp.update,
            parallel.first)


class Built(NamedTuple):
    """An experiment's env, trainer and jitted programs (see :func:`built`)."""

    env: Any
    trainer: agents.Trainer
    init: Any
    update: Any
    one_copy: Any
    evaluators: dict  # episodes -> evaluate(params, keys, targets), built when first asked for
    key: str | None = None  # what the programs depend on (see :func:`built`)

    def evaluator(self, exp: experiments.Experiment):
        n = max(exp.run.eval_episodes, 1)
        if n not in self.evaluators:
            self.evaluators[n] = evaluator(self.env, self.trainer, n, self.key)
        return self.evaluators[n]


_CACHE: dict[str, Built] = {}
_CACHE_KEEP = 4  # programs kept per process (the least recently used goes first)


def built(exp: experiments.Experiment, n_devices: int) -> Built:
    """The env, trainer and programs of ``exp``: built once per process for each program.

    The key is everything the programs depend on: the algorithm, env, env overrides, agent
    config and device count; not the budget, seeds or periods (jit traces again by itself for
    another number of seeds)."""
    key = json.dumps({"algorithm": exp.algorithm, "env": exp.env,
                      "env_overrides": exp.env_overrides,
                      "agent": dataclasses.asdict(exp.agent), "devices": n_devices},
                     sort_keys=True, default=repr)
    if key in _CACHE:
        _CACHE[key] = _CACHE.pop(key)  # most recently used last
        return _CACHE[key]
    env = exp.make_env()
    trainer = agents.make_trainer(exp.algorithm, env, exp.agent)
    out = Built(env, trainer, *programs(exp, env, trainer, n_devices, key), {}, key)
    while len(_CACHE) >= _CACHE_KEEP:
        _CACHE.pop(next(iter(_CACHE)))
    _CACHE[key] = out
    return out


def evaluator(env, trainer, episodes: int, key: str | None = None):
    """``evaluate(params, keys, targets) -> metrics over seeds``: the deterministic policy of
    every seed on the same ``episodes`` spool positions ``targets`` ``(episodes, 3)`` (the
    held-out ones, ``evaluation.held_out_targets``, or the validation ones), compiled once for
    both (and saved when ``key``, the program key of :func:`built`, is given)."""

    def eval_one(params, key, targets):
        policy = trainer.make_policy(params, deterministic=True)
        return evaluation.evaluate(env, policy, targets, key)

    return SavedProgram(jax.vmap(eval_one, in_axes=(0, 0, None)), "eval_one",
                        None if key is None else f"{key}\nepisodes={episodes}")
