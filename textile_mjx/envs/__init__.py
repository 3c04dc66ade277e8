"""Environments by name: ``make("reach_ea")``; each name has its ``default_config()``.

Registered names:
    reach      base state [TCP, delta, Done] and base reward (Eq. 7)
    reach_ea   EA state [TCP, theta, delta, Done] (Eq. 9) and reward base - alpha S (Eq. 13)
    reach_em   EA state; EA reward minus the per-step MIEGO increments (Eq. 25)

Example:
    >>> from textile_mjx import envs
    >>> envs.names()
    ('reach', 'reach_ea', 'reach_em')
    >>> envs.default_config("reach_em").variant
    'em'
"""

from __future__ import annotations

from textile_mjx.envs import config as _config
from textile_mjx.envs.config import (
    InvalidConfigError,
    ReachConfig,
    UnknownConfigKeyError,
)
from textile_mjx.envs.reach import ArmState, ReachEnv, mjx_data

__all__ = [
    "ArmState",
    "InvalidConfigError",
    "ReachConfig",
    "ReachEnv",
    "UnknownConfigKeyError",
    "UnknownEnvError",
    "default_config",
    "make",
    "mjx_data",
    "names",
]

_REGISTRY = {"reach": "base", "reach_ea": "ea", "reach_em": "em"}


class UnknownEnvError(KeyError):
    """The environment name is not registered; the message lists the valid names."""


def names() -> tuple[str, ...]:
    """The registered environment names."""
    return tuple(_REGISTRY)


def default_config(name: str, **overrides) -> ReachConfig:
    """The default config of environment ``name``, with ``overrides`` (named errors if invalid)."""
    if name not in _REGISTRY:
        raise UnknownEnvError(f"unknown environment {name!r}; valid: {', '.join(_REGISTRY)}")
    return _config.default_config(_REGISTRY[name], **overrides)


def make(name: str, cell=None, **overrides) -> ReachEnv:
    """Build environment ``name`` with its default config and ``overrides`` (config fields)."""
    return ReachEnv(default_config(name, **overrides), cell)
