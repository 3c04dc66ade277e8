"""What a reproduce will do, and what of it is done: its config, the plan, the runs' state.

:func:`plan` validates every experiment under the profile before anything trains;
:func:`run_state` reads a run's progress off its files (the resume rules of
:mod:`textile_mjx.reproduce`).
"""

from __future__ import annotations

import json
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, NamedTuple

from textile_mjx import experiments, profiles

#: the run folder of every experiment: ``OUT/runs/<experiment>/reproduce``
RUN_ID = "reproduce"


#: set (unless set) before JAX starts in a reproduce and its runs: XLA takes GPU memory as it
#: needs it instead of 75% of the card at start, so the runs side by side fit
SHARED_CARD = ("XLA_PYTHON_CLIENT_PREALLOCATE", "false")


#: :func:`default_jobs` on an accelerator: every experiment at once (the twelve share the card)
ALL_JOBS = len(experiments.EXPERIMENTS)


class ReproduceError(ValueError):
    """A reproduce setting is out of range, or ``OUT`` holds a run of another configuration."""


@dataclass(frozen=True)
class ReproduceConfig:
    """What :func:`reproduce` does: which experiments, how many seeds, where."""

    out: Path = Path("reproduce")
    seeds: int = 5
    profile: str = "auto"  # profiles.CHOICES: gpu, cpu, none, auto (the device's)
    experiments: tuple[str, ...] = experiments.EXPERIMENTS
    episodes: int = 100  # held-out spools per seed, and for the baselines
    native: bool = True  # replay every path in native MuJoCo
    baselines: bool = True  # plan the held-out queries with the baselines (and time the policies)
    overrides: dict[str, Any] = field(default_factory=dict)  # section.key -> value, win
    workers: int | None = None  # replay/RRT processes; None: workers.default_workers()
    jobs: int | None = None  # experiments at once, a process each; None: all on an accelerator
    progress: bool = True  # tqdm bars

    def __post_init__(self):
        object.__setattr__(self, "out", Path(self.out))
        object.__setattr__(self, "experiments", tuple(self.experiments))
        for name in ("seeds", "episodes"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int) or value < 1:
                raise ReproduceError(f"{name} must be an integer >= 1, got {value!r}")
        if not self.experiments or len(set(self.experiments)) != len(self.experiments):
            raise ReproduceError(f"experiments must be distinct and at least one, got "
                                 f"{list(self.experiments)}")
        if self.profile not in profiles.CHOICES:
            raise profiles.UnknownProfileError(
                f"unknown profile {self.profile!r}; valid: {', '.join(profiles.CHOICES)}")
        if self.jobs is not None and (isinstance(self.jobs, bool)
                                      or not isinstance(self.jobs, int) or self.jobs < 1):
            raise ReproduceError(f"jobs must be an integer >= 1 or None, got {self.jobs!r}")
        if "run.seeds" in self.overrides:
            raise ReproduceError("give the seeds as seeds=, not as run.seeds")


class Reproduced(NamedTuple):
    """What :func:`reproduce` did: the profile, each experiment's held-out success per seed."""

    out: Path
    profile: str
    success: dict[str, list[float]]
    report: Any  # textile_mjx.report.Report


def plan(cfg: ReproduceConfig, backend: str | None = None
         ) -> tuple[str, list[experiments.Experiment]]:
    """The profile and every experiment as it will train, all validated before anything runs.

    Raises:
        UnknownExperimentError, UnknownProfileError, ExperimentError and the configs' errors.
    """
    profile = profiles.pick(cfg.profile, backend)
    over = {**cfg.overrides, "run.seeds": cfg.seeds}
    return profile, [profiles.load(name, profile, over) for name in cfg.experiments]


def _trained_steps(run_dir: Path) -> int:
    """Env steps per seed of the last complete line of ``metrics.jsonl`` (0: none)."""
    path = run_dir / "metrics.jsonl"
    steps = 0
    if path.is_file():
        for line in path.read_text().splitlines():
            try:
                steps = int(json.loads(line)["env_steps"])
            except (ValueError, KeyError, TypeError):  # a line cut short by a kill
                continue
    return steps


def run_state(run_dir: Path, exp: experiments.Experiment) -> str:
    """``new``, ``restart`` (a folder without a checkpoint), ``resume`` or ``trained``.

    Raises:
        ReproduceError: the folder holds a run of another configuration.
    """
    spec_file = run_dir / "experiment.json"
    if not spec_file.is_file():
        return "new"
    planned = json.loads(json.dumps(exp.to_dict()))
    if json.loads(spec_file.read_text()) != planned:
        raise ReproduceError(f"{run_dir} holds a run of another configuration than this "
                             "reproduce's (other seeds, profile or --set): give another out "
                             "folder, or remove that run")
    if ((run_dir / "policy" / "experiment.json").is_file()
            and _trained_steps(run_dir) >= exp.run.total_steps):
        return "trained"
    ckpts = run_dir / "checkpoints"
    if ckpts.is_dir() and any(p.name.isdigit() for p in ckpts.iterdir()):
        return "resume"
    return "restart"


def _eval_done(run_dir: Path, cfg: ReproduceConfig) -> dict | None:
    """The run's ``eval.json`` when it is the one asked for (episodes, native replay)."""
    from textile_mjx.evaluate import EVAL_FILE

    try:
        ev = json.loads((run_dir / EVAL_FILE).read_text())
        ok = ev["episodes"] == cfg.episodes and (ev["native"]["checked"] or not cfg.native)
    except (OSError, ValueError, KeyError, TypeError):
        return None
    return ev if ok else None


def default_jobs(backend: str | None = None) -> int:
    """Experiments trained at once when :attr:`ReproduceConfig.jobs` is None: all of them
    (:data:`ALL_JOBS`) on an accelerator, whose card the runs share, and 1 on a CPU, whose
    cores one run's XLA already keeps busy."""
    if backend is None:
        import jax

        backend = jax.default_backend()
    return 1 if backend == "cpu" else ALL_JOBS


def _steps_done(cfg: ReproduceConfig, exps: Sequence) -> int:
    """Env steps trained so far, every seed of every experiment (read off metrics.jsonl)."""
    done = 0
    for e in exps:
        run_dir = cfg.out / "runs" / e.name / RUN_ID
        if (run_dir / "experiment.json").is_file():
            done += min(_trained_steps(run_dir), e.run.total_steps) * e.run.seeds
    return done
