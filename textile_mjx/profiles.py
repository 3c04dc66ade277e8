"""Profiles: per-experiment overrides of the experiment files, for a device (``gpu``, ``cpu``)
or a protocol (``paper``: the paper's Table 3 and stable-baselines3's defaults, no training
aids, the last policy judged; docs/protocols.md).

A profile is ``experiments/profiles/<name>.toml`` (``gpu``, ``cpu``, ``paper``): one table per
experiment holding the sections of ``--set`` (``agent``, ``env``, ``run``); an experiment
without a table trains as its file says, and each table's comment says why it departs from the
file. :func:`load_profile` validates a profile whole (every table an experiment, every key one
that :func:`textile_mjx.experiments.load` accepts); :func:`load` applies a profile under the
caller's own overrides, which win. ``none`` is no profile; ``auto`` (or None) is the profile of
the device JAX runs on (:func:`pick`): ``cpu`` on a CPU, ``gpu`` on an accelerator.

Example:
    >>> from textile_mjx import profiles
    >>> profiles.pick(None, backend="cpu"), profiles.pick("gpu", backend="cpu")
    ('cpu', 'gpu')
    >>> exp = profiles.load("ppo", "gpu", {"run.total_steps": 4096})
    >>> exp.agent.num_envs, exp.agent.batch_size, exp.run.total_steps
    (256, 256, 4096)
"""

from __future__ import annotations

import functools
import tomllib
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from textile_mjx import experiments

__all__ = ["CHOICES", "PROFILES", "PROFILES_DIR", "Profile", "UnknownProfileError", "describe",
           "load", "load_profile", "pick"]

PROFILES_DIR = experiments.EXPERIMENTS_DIR / "profiles"
#: the profiles there are (one file each)
PROFILES = ("gpu", "cpu", "paper")
#: what a caller may ask for: a profile, ``none`` (the files) or ``auto`` (the device's)
CHOICES = (*PROFILES, "none", "auto")


class UnknownProfileError(experiments.ExperimentError):
    """The profile name is not one of :data:`CHOICES`; the message lists them."""


@dataclass(frozen=True)
class Profile:
    """A validated profile: ``overrides[experiment]`` is ``{"section.key": value}``."""

    name: str
    overrides: dict[str, dict[str, Any]]

    def of(self, experiment: str) -> dict[str, Any]:
        """The overrides for ``experiment`` (empty when the profile leaves it as its file)."""
        return dict(self.overrides.get(experiment, {}))


def _flatten(table: dict, where: str) -> dict[str, Any]:
    out = {}
    for section, values in table.items():
        if section not in ("agent", "env", "run") or not isinstance(values, dict):
            raise experiments.ExperimentError(
                f"{where}: {section!r} is not a section (agent, env or run)")
        out.update({f"{section}.{key}": value for key, value in values.items()})
    return out


@functools.lru_cache(maxsize=8)
def load_profile(name: str, directory: Path | str | None = None) -> Profile:
    """The profile ``name`` (one of :data:`PROFILES`, or ``none``), validated against the
    experiments.

    Raises:
        UnknownProfileError: ``name`` is not a profile.
        ExperimentError (and the configs' own errors): a table names no experiment, or a key
            or value the experiment rejects (the message names the file and the table).
    """
    if name == "none":
        return Profile("none", {})
    if name not in PROFILES:
        raise UnknownProfileError(f"unknown profile {name!r}; valid: {', '.join(CHOICES)}")
    path = Path(directory or PROFILES_DIR) / f"{name}.toml"
    with open(path, "rb") as fh:
        spec = tomllib.load(fh)
    overrides = {}
    for exp_name, table in spec.items():
        where = f"{path} [{exp_name}]"
        if not isinstance(table, dict):
            raise experiments.ExperimentError(f"{path}: {exp_name!r} must be a table")
        overrides[exp_name] = _flatten(table, where)
        try:
            experiments.load(exp_name, overrides[exp_name])
        except experiments.UnknownExperimentError as err:
            raise experiments.ExperimentError(f"{where}: {err.args[0]}") from err
        except ValueError as err:
            raise type(err)(f"{where}: {err}") from err
    return Profile(name, overrides)


def pick(requested: str | None, backend: str | None = None) -> str:
    """The profile to use: ``requested`` unless it is None or ``auto``, else the device's
    (``cpu`` when ``backend`` -- default ``jax.default_backend()`` -- is ``cpu``, else ``gpu``).

    Raises:
        UnknownProfileError: ``requested`` is not one of :data:`CHOICES`.
    """
    if requested is not None and requested not in CHOICES:
        raise UnknownProfileError(f"unknown profile {requested!r}; valid: {', '.join(CHOICES)}")
    if requested not in (None, "auto"):
        return requested
    if backend is None:
        import jax

        backend = jax.default_backend()
    return "cpu" if backend == "cpu" else "gpu"


def load(experiment: str, profile: str, overrides: dict[str, Any] | None = None
         ) -> experiments.Experiment:
    """Experiment ``experiment`` with profile ``profile``'s overrides, then ``overrides``
    (which win), validated by :func:`textile_mjx.experiments.load`."""
    merged = {**load_profile(profile).of(experiment), **(overrides or {})}
    return experiments.load(experiment, merged)


def describe(experiment: str, profile: str, requested: str | None) -> str:
    """One line saying which profile ``experiment`` trains under, why, and what it changes:
    ``profile: gpu (this device's): agent.batch_size, ... from the profile, ...``."""
    how = "this device's" if requested in (None, "auto") else "asked for"
    changed = sorted(load_profile(profile).of(experiment))
    return (f"profile: {profile} ({how}): "
            + (", ".join(changed) + " from the profile, explicit options winning" if changed
               else "the experiment file as it is"))
