"""Trainers: PPO, SAC, DDPG and TD3 on the batched reach env, with any optax optimizer.

Each algorithm module has a frozen config dataclass and a trainer class following
:class:`textile_mjx.agents.common.Trainer`; :func:`make_trainer` builds one by name. The runner
(:mod:`textile_mjx.train`) jit-compiles ``update``, ``vmap``s it over seeds, evaluates on
held-out spool positions, writes metrics and checkpoints.
"""

from __future__ import annotations

import importlib

from textile_mjx.agents.common import AgentConfigError, Trainer

__all__ = ["ALGORITHMS", "AgentConfigError", "Trainer", "UnknownAlgorithmError", "config_class",
           "make_trainer"]

#: algorithm -> (module, trainer class, config class)
ALGORITHMS = {
    "ppo": ("ppo", "PPO", "PPOConfig"),
    "sac": ("sac", "SAC", "SACConfig"),
    "ddpg": ("td3", "DDPG", "DDPGConfig"),
    "td3": ("td3", "TD3", "TD3Config"),
}


class UnknownAlgorithmError(KeyError):
    """The algorithm name is not one of :data:`ALGORITHMS`."""


def _lookup(name: str):
    if name not in ALGORITHMS:
        raise UnknownAlgorithmError(
            f"unknown algorithm {name!r}; valid: {', '.join(ALGORITHMS)}")
    module, trainer, config = ALGORITHMS[name]
    mod = importlib.import_module(f"textile_mjx.agents.{module}")
    return getattr(mod, trainer), getattr(mod, config)


def config_class(name: str):
    """The config dataclass of algorithm ``name``."""
    return _lookup(name)[1]


def make_trainer(name: str, env, cfg=None, axis_name: str | None = None) -> Trainer:
    """Trainer of algorithm ``name`` on ``env`` with config ``cfg`` (its defaults if None);
    ``axis_name``: the device axis it averages over when data-parallel
    (:mod:`textile_mjx.parallel`)."""
    trainer, config = _lookup(name)
    return trainer(env, cfg if cfg is not None else config(), axis_name=axis_name)
