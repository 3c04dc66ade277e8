"""The paper's twelve experiments, one TOML file each in ``experiments/``.

An experiment names an algorithm (``ppo``, ``sac``, ``ddpg``, ``td3``), an environment
(``reach``, ``reach_ea``, ``reach_em``), and overrides of three configs: ``[agent]`` (the
algorithm's config dataclass, :mod:`textile_mjx.agents`), ``[env_config]`` (the env's
``default_config``, :mod:`textile_mjx.envs`) and ``[run]`` (:class:`RunConfig`: budget, seeds,
devices, evaluation and checkpoint periods). :func:`load` validates all three before anything
compiles, and accepts further ``section.key=value`` overrides (the command line's ``--set``).

Example:
    >>> from textile_mjx import experiments
    >>> exp = experiments.load("ea_ppo", {"run.total_steps": 4096, "agent.num_epochs": 2})
    >>> exp.algorithm, exp.env, exp.run.total_steps, exp.agent.num_epochs
    ('ppo', 'reach_ea', 4096, 2)
    >>> experiments.load("em_sac", {"agent.learning_rate": -1.0})
    Traceback (most recent call last):
    ...
    textile_mjx.agents.common.AgentConfigError: learning_rate must be > 0, got -1.0
"""

from __future__ import annotations

import ast
import dataclasses
import tomllib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from textile_mjx import agents, envs, parallel

__all__ = [
    "EXPERIMENTS",
    "EXPERIMENTS_DIR",
    "Experiment",
    "ExperimentError",
    "RunConfig",
    "UnknownExperimentError",
    "load",
    "parse_overrides",
]

EXPERIMENTS_DIR = Path(__file__).resolve().parent.parent / "experiments"

#: The paper's twelve experiments (Section 6.3): base, EA and EM variants of four algorithms.
EXPERIMENTS = tuple(
    f"{variant}{algo}" for variant in ("", "ea_", "em_") for algo in ("ppo", "sac", "ddpg", "td3")
)


class ExperimentError(ValueError):
    """An experiment file or override is malformed or out of range."""


class UnknownExperimentError(KeyError):
    """The experiment name is not one of :data:`EXPERIMENTS`; the message lists them."""


@dataclass(frozen=True)
class RunConfig:
    """How long and how a run goes (per seed; all seeds train together through ``vmap``)."""

    total_steps: int = 200_000  # env steps per seed (rounded up to whole updates)
    seeds: int = 1
    seed: int = 0  # first seed; seed i of the run uses PRNGKey(seed) split ``seeds`` ways
    eval_every: int = 20  # updates between deterministic evaluations (see keep_best)
    eval_episodes: int = 64  # held-out spool positions (fixed, see agents.common); 0: none
    # True: the evaluations during training roll out on validation spools instead, the saved
    # policy of each seed is the one they rated best, and the held-out spools judge it at the
    # end (textile_mjx.train, "Keeping the best policy"); with eval_episodes = 0 there is
    # nothing to choose by, and the last policy is saved (the run's log says so)
    keep_best: bool = False
    # True with keep_best false: the evaluations during training roll out on the validation
    # spools and each seed's best policy is tracked as with keep_best, but the saved policy is
    # the last one (the one judged); the kept one's held-out evaluation goes to selection.json
    # beside it (textile_mjx.selection)
    track_best: bool = False
    checkpoint_every: int = 50  # updates between orbax checkpoints
    log_every: int = 1  # updates between metrics lines
    time_limit_s: int = 0  # stop (evaluate, checkpoint, save) after this wall time; 0: none
    # devices each seed trains on, data-parallel (textile_mjx.parallel); "all": every device
    devices: int | str = 1

    def __post_init__(self):
        if self.devices != "all" and not (isinstance(self.devices, int)
                                          and not isinstance(self.devices, bool)
                                          and self.devices >= 1):
            raise ExperimentError(f"run.devices must be an integer >= 1 or 'all', "
                                  f"got {self.devices!r}")
        for flag in ("keep_best", "track_best"):
            if not isinstance(getattr(self, flag), bool):
                raise ExperimentError(f"run.{flag} must be true or false, "
                                      f"got {getattr(self, flag)!r}")
        for f in dataclasses.fields(self):
            if f.name in ("devices", "keep_best", "track_best"):
                continue
            value = getattr(self, f.name)
            minimum = 0 if f.name in ("seed", "eval_episodes", "time_limit_s") else 1
            if not (isinstance(value, int) and not isinstance(value, bool) and value >= minimum):
                raise ExperimentError(f"run.{f.name} must be an integer >= {minimum}, "
                                      f"got {value!r}")


@dataclass(frozen=True)
class Experiment:
    """A validated experiment: what to train, on what, for how long."""

    name: str
    description: str
    algorithm: str
    env: str
    env_overrides: dict = field(default_factory=dict)
    agent: Any = None
    run: RunConfig = field(default_factory=RunConfig)

    def make_env(self):
        return envs.make(self.env, **self.env_overrides)

    def to_dict(self) -> dict:
        """JSON-able description (saved next to checkpoints and policies)."""
        return {"name": self.name, "description": self.description,
                "algorithm": self.algorithm, "env": self.env,
                "env_overrides": dict(self.env_overrides),
                "agent": dataclasses.asdict(self.agent), "run": dataclasses.asdict(self.run)}


def parse_overrides(items: list[str]) -> dict[str, Any]:
    """``["agent.learning_rate=1e-3", "run.seeds=2"]`` -> ``{"agent.learning_rate": 0.001, ...}``.

    Values are Python literals where they parse (numbers, booleans, tuples), TOML's ``true``
    and ``false`` booleans, else strings.
    """
    out = {}
    for item in items:
        key, sep, text = item.partition("=")
        if not sep or "." not in key:
            raise ExperimentError(f"override {item!r} must look like section.key=value "
                                  "(section: agent, env or run)")
        try:
            value = ast.literal_eval(text)
        except (ValueError, SyntaxError):
            value = {"true": True, "false": False}.get(text.strip(), text)
        out[key.strip()] = value
    return out


def _coerce(cfg_cls, values: dict, section: str) -> dict:
    """Match TOML/CLI values to the dataclass field types (lists -> tuples, ints -> floats)."""
    fields = {f.name: f for f in dataclasses.fields(cfg_cls)}
    unknown = sorted(set(values) - set(fields))
    if unknown:
        raise ExperimentError(f"unknown {section} option(s) {unknown}; valid: {sorted(fields)}")
    out = {}
    for name, value in values.items():
        default = getattr(cfg_cls(), name) if section != "env" else None
        if isinstance(value, list):
            value = tuple(value)
        if isinstance(default, float) and isinstance(value, int) and not isinstance(value, bool):
            value = float(value)
        out[name] = value
    return out


def load(name: str, overrides: dict[str, Any] | None = None,
         directory: Path | str | None = None) -> Experiment:
    """The experiment ``name`` from ``experiments/<name>.toml`` with ``overrides`` applied.

    Raises :class:`UnknownExperimentError` (lists the valid names), :class:`ExperimentError`,
    :class:`textile_mjx.agents.AgentConfigError`, :class:`textile_mjx.parallel.DevicesError`
    (``run.devices`` more than there are, or not dividing the agent's envs and batches) or the
    env's config errors, all before any compilation.
    """
    directory = Path(directory) if directory is not None else EXPERIMENTS_DIR
    path = directory / f"{name}.toml"
    if name not in EXPERIMENTS and not path.exists():
        raise UnknownExperimentError(
            f"unknown experiment {name!r}; valid: {', '.join(EXPERIMENTS)}")
    if not path.exists():
        raise ExperimentError(f"experiment file {path} is missing")
    with open(path, "rb") as fh:
        spec = tomllib.load(fh)
    for key in spec:
        if key not in ("description", "algorithm", "env", "agent", "run", "env_config"):
            raise ExperimentError(f"{path}: unknown top-level key {key!r}")
    sections = {"agent": dict(spec.get("agent", {})), "env": dict(spec.get("env_config", {})),
                "run": dict(spec.get("run", {}))}
    for key, value in (overrides or {}).items():
        section, _, option = key.partition(".")
        if section not in sections or not option:
            raise ExperimentError(f"override {key!r}: section must be agent, env or run")
        sections[section][option] = value
    algorithm = spec.get("algorithm")
    if algorithm not in agents.ALGORITHMS:
        raise ExperimentError(f"{path}: algorithm {algorithm!r} is not one of "
                              f"{tuple(agents.ALGORITHMS)}")
    env_name = spec.get("env")
    envs.default_config(env_name, **sections["env"])  # named errors for bad env options
    cfg_cls = agents.config_class(algorithm)
    agent_cfg = cfg_cls(**_coerce(cfg_cls, sections["agent"], "agent"))
    run = RunConfig(**_coerce(RunConfig, sections["run"], "run"))
    parallel.check_devices(agent_cfg, run.devices)
    return Experiment(name, spec.get("description", ""), algorithm, env_name,
                      sections["env"], agent_cfg, run)

