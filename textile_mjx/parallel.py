"""Data-parallel training of one experiment over several devices, through jax sharding.

``run.devices = N`` (or ``"all"``) trains one experiment data-parallel, as Brax does: a 1-D
:class:`jax.sharding.Mesh` over N devices with the axis :data:`AXIS`, on which every device
runs the trainer of its share of the agent config (:func:`local_config`): ``num_envs / N``
envs, ``batch_size / N`` transitions of every minibatch (PPO) or gradient step (SAC, TD3,
DDPG), its own replay buffer of ``replay_size // N`` transitions. That trainer is built with
``axis_name=AXIS``, so its step functions average across the devices (``jax.lax.pmean``) what
must be global: the gradients, the observation-normaliser updates, the K-FAC curvature factors,
PPO's advantage statistics and the logged metrics. Parameters, optimizer states and normaliser
therefore stay identical on every device.

The data-parallel training state is the trainer state with a leading device axis before the
seeds axis, ``(N, seeds, ...)``, sharded over the mesh: every device holds a copy of the
parameters and its own envs, buffer and key stream. :func:`make` compiles ``init(keys)`` and
``update(state)``, each a ``jax.shard_map`` over the devices (:func:`over_devices`) of a
``jax.vmap`` over the seeds; :func:`first` reads one copy (the policy to evaluate and save,
the metrics).

Devices are those of ``jax.devices()``. On a CPU, JAX shows one unless told otherwise before it
starts: ``XLA_FLAGS=--xla_force_host_platform_device_count=N``. Several hosts: after
``jax.distributed.initialize()`` in every process ``jax.devices()`` lists the devices of all of
them (docs/training.md, "Several devices").
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from typing import Any, NamedTuple

import jax
import numpy as np
from jax.sharding import Mesh, PartitionSpec

from textile_mjx import agents
from textile_mjx.agents import common

__all__ = ["AXIS", "DataParallel", "DevicesError", "check_devices", "first", "local_config",
           "make", "make_mesh", "over_devices", "replicate"]

#: Name of the device axis of the mesh (the trainers' ``axis_name``).
AXIS = "data"


class DevicesError(ValueError):
    """``run.devices`` asks for more devices than there are, or the agent config does not split
    evenly over them (raised before anything compiles)."""


# ----------------------------------------------------------------------------- validation
def local_config(cfg: Any, n: int) -> Any:
    """The agent config of one of ``n`` devices: ``num_envs / n`` envs, ``batch_size / n``
    transitions per minibatch or gradient step, ``replay_size // n`` buffer slots and
    ``ceil(min_replay_size / n)`` warm-up transitions (off-policy); ``cfg`` itself for one.

    Raises :class:`DevicesError` where ``num_envs`` or ``batch_size`` is not a multiple of
    ``n``, or the share is not a valid config (PPO: whole env sequences per minibatch).
    """
    if n == 1:
        return cfg
    changes = {}
    for name in ("num_envs", "batch_size"):
        value = getattr(cfg, name)
        if value % n:
            raise DevicesError(f"agent.{name} = {value} does not split evenly over "
                               f"run.devices = {n} devices")
        changes[name] = value // n
    if hasattr(cfg, "replay_size"):
        changes["replay_size"] = cfg.replay_size // n
        changes["min_replay_size"] = -(-cfg.min_replay_size // n)
    try:
        return dataclasses.replace(cfg, **changes)
    except common.AgentConfigError as err:
        raise DevicesError(f"the share of one of run.devices = {n} devices, {changes}, is "
                           f"not a valid agent config: {err}") from err


def check_devices(cfg: Any, devices: int | str) -> int:
    """The number of devices ``run.devices`` asks for (``"all"``: every device of
    ``jax.devices()``), checked against agent config ``cfg`` (:func:`local_config`) and the
    devices there are; :class:`DevicesError` otherwise. Queries JAX's devices only when
    ``devices != 1``."""
    n = devices if isinstance(devices, int) else jax.device_count()
    local_config(cfg, n)
    if n > 1 and n > jax.device_count():
        raise DevicesError(
            f"run.devices = {n}, but JAX has {jax.device_count()} device(s) "
            f"({jax.default_backend()}); on a CPU, set "
            f"XLA_FLAGS=--xla_force_host_platform_device_count={n} before JAX starts")
    return n


# ----------------------------------------------------------------------------- sharding
def make_mesh(n: int) -> Mesh:
    """The 1-D mesh over the first ``n`` devices of ``jax.devices()``, axis :data:`AXIS`."""
    return Mesh(np.asarray(jax.devices()[:n]), (AXIS,))


def over_devices(fn: Callable, mesh: Mesh) -> Callable:
    """``fn`` of one device's share as a function of pytrees whose leaves carry a leading
    device axis sharded over ``mesh`` (``jax.shard_map``), arguments and results alike.

    Every value is the device's own, as under ``pmap``: what is averaged, ``fn`` averages
    itself (``jax.lax.pmean``). So the shard_map does not type values as device-varying or
    invariant (``check_vma=False``), a check that the env's loops would fail: they start their
    carries from constants (invariant) and carry device-varying values.
    """
    def per_device(*args):
        out = fn(*jax.tree_util.tree_map(lambda x: x[0], args))
        return jax.tree_util.tree_map(lambda x: x[None], out)

    spec = PartitionSpec(AXIS)
    return jax.shard_map(per_device, mesh=mesh, in_specs=spec, out_specs=spec, check_vma=False)


def replicate(tree: Any, n: int) -> Any:
    """``tree`` with a leading device axis of ``n`` equal copies."""
    return jax.tree_util.tree_map(lambda x: np.broadcast_to(x, (n, *np.shape(x))), tree)


def first(tree: Any) -> Any:
    """One copy of a data-parallel pytree, the leading device axis dropped: the copy on this
    process's first device (device 0 on one host). Read it for what is the same on every
    device (parameters, normaliser, metrics): it is then a copy that this process holds, on
    one host or several."""
    def one(x):
        shards = getattr(x, "addressable_shards", None)
        return shards[0].data[0] if shards else x[0]

    return jax.tree_util.tree_map(one, tree)


# ----------------------------------------------------------------------------- programs
class DataParallel(NamedTuple):
    """The compiled data-parallel programs of one experiment (see the module docstring)."""

    mesh: Mesh
    trainer: agents.Trainer  # one device's trainer (its share of the config, axis AXIS)
    init: Callable  # keys (N, seeds) -> state (N, seeds, ...)
    update: Callable  # state -> (state, metrics), both (N, seeds, ...); donates the state


def make(algorithm: str, env, cfg: Any, n: int) -> DataParallel:
    """The data-parallel ``init`` and ``update`` of ``algorithm`` with agent config ``cfg``
    over the first ``n`` devices; ``init`` takes the seeds' keys with a device axis
    (:func:`replicate`)."""
    mesh = make_mesh(n)
    trainer = agents.make_trainer(algorithm, env, local_config(cfg, n), axis_name=AXIS)
    init = jax.jit(over_devices(jax.vmap(trainer.init), mesh))
    update = jax.jit(over_devices(jax.vmap(trainer.update), mesh), donate_argnums=0)
    return DataParallel(mesh, trainer, init, update)
