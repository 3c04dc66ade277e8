"""The whole paper in one command: train, evaluate, compare and report the twelve experiments.

:func:`reproduce` trains each experiment once with all its seeds vmapped
(:func:`textile_mjx.train.run`, the device's profile under the caller's ``--set``;
:mod:`textile_mjx.profiles`), evaluates every seed on the held-out spools with the native
replay (:func:`textile_mjx.evaluate.evaluate_run`), plans the same spools with the baselines
(:func:`textile_mjx.baselines.compare.compare`, the policies timed beside them) and builds the
report (:func:`textile_mjx.report.build_report`) into ``OUT``: ``OUT/index.md`` and the rest of
the report, ``OUT/runs/<experiment>/reproduce/`` the runs, ``OUT/runs/baselines.json``.

Resume: what is done is read off the files, with no state file of its own, because every step
already ends by writing its result atomically or as its last act, and a separate record could
only disagree with them. A run is trained when its ``policy/`` exists and its ``metrics.jsonl``
reached the budget (``run.total_steps``); a run with a checkpoint resumes from it
(``train.run(resume=True)``); a run folder without one starts again. A run's ``experiment.json``
must be the planned experiment (another ``--seeds`` or ``--set`` into the same ``OUT`` is an
error, not a silent mix). An evaluation is done when ``eval.json`` holds the asked number of
episodes (native-checked when asked), the baselines when ``baselines.json`` does and times
every policy; the report is rebuilt every time (it reads only those files).

Processes: on an accelerator the experiments train side by side, each in a process of its own
that also evaluates it and times its policy for the baselines' table (``jobs``;
:func:`default_jobs`), sharing the card and the compile cache, and the baselines' planners run
in one more process meanwhile, trajectory optimisation (compiled at the start) once every
experiment has ended, so that its batch has the card to itself (their time per query is then
measured on a shared machine, which ``baselines.json`` says under ``beside``); on a CPU
everything runs one after the other in one process, which drops its compiled programs after
each experiment (:func:`_drop_compiled`). The native replays and the RRT-Connect queries outside
the training processes use a pool of worker processes on a machine with more than two cores
(:mod:`textile_mjx.evaluate.workers`; the numbers are those of the serial code).
"""

from __future__ import annotations

import dataclasses
import json
import os
import shutil
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, NamedTuple

from textile_mjx import experiments, profiles

__all__ = ["ALL_JOBS", "RUN_ID", "ReproduceConfig", "ReproduceError", "Reproduced",
           "SHARED_CARD", "default_jobs", "mps_running", "plan", "reproduce", "run_state"]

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


def _success(ev: dict) -> list[float]:
    return [float(sd["metrics"]["success"]) for sd in ev["seeds"]]


def _line(ev: dict, seconds: float | None) -> str:
    succ = _success(ev)
    when = "done before" if seconds is None else f"{seconds:.0f} s"
    return (f"held-out success per seed {', '.join(f'{s:.2f}' for s in succ)} "
            f"(mean {sum(succ) / len(succ):.2f}, {ev['episodes']} spools); {when}")


def _experiment(exp, cfg: ReproduceConfig, pool, tag: str, log, bar) -> dict:
    """Train (or resume) and evaluate one experiment unless done; its eval.json dict."""
    from textile_mjx import evaluate, train

    runs_dir = cfg.out / "runs"
    run_dir = runs_dir / exp.name / RUN_ID
    state = run_state(run_dir, exp)
    ev = _eval_done(run_dir, cfg) if state == "trained" else None
    if ev is not None:
        log(f"{tag} {exp.name}: {_line(ev, None)}")
        return ev
    t0 = time.time()
    before = min(_trained_steps(run_dir), exp.run.total_steps) if state == "resume" else 0
    if state != "trained":
        log(f"{tag} {exp.name}: {'resuming' if state == 'resume' else 'training'} "
            f"{exp.run.seeds} seed(s) x {exp.run.total_steps:,} env steps ({exp.algorithm}, "
            f"{exp.env})")
        if state == "restart":
            shutil.rmtree(run_dir)
        train.run(exp, runs_dir=runs_dir, resume=state == "resume", run_id=RUN_ID,
                  progress=cfg.progress, log=lambda _msg: None)
        if bar is not None:
            bar.update((exp.run.total_steps - before) * exp.run.seeds)
    log(f"{tag} {exp.name}: evaluating {cfg.episodes} held-out spools per seed")
    ev = evaluate.evaluate_run(run_dir, episodes=cfg.episodes, native_check=cfg.native,
                               workers=pool if pool is not None else 0)
    log(f"{tag} {exp.name}: {_line(ev, time.time() - t0)}")
    return ev


def _drop_compiled() -> None:
    """Drop every program JAX compiled so far in this process (``jax.clear_caches``): on the
    CPU each experiment's executables keep about 4,000 memory mappings, and the twelve and
    trajectory optimisation in one process pass Linux's default limit of 65,530
    (``vm.max_map_count``), where LLVM's next compile aborts the process."""
    import jax

    jax.clear_caches()


def mps_running(environ: dict[str, str] | None = None) -> bool:
    """Whether NVIDIA's Multi-Process Service control daemon is reachable: its ``control``
    pipe in ``$CUDA_MPS_PIPE_DIRECTORY`` (default ``/tmp/nvidia-mps``). With it the kernels of
    the experiments' processes run on the card at once; without it they take turns."""
    environ = os.environ if environ is None else environ
    return (Path(environ.get("CUDA_MPS_PIPE_DIRECTORY", "/tmp/nvidia-mps")) / "control").exists()


def _on_gpu(backend: str | None) -> bool:
    if backend is None:
        import jax

        backend = jax.default_backend()
    return backend == "gpu"


def _mps_hint(at_once: int) -> str:
    return (f"reproduce: the CUDA Multi-Process Service is not running, so the {at_once} "
            "processes' kernels take turns on the card; `nvidia-cuda-mps-control -d` before "
            "the reproduce ran the whole matrix 1.87x faster on an H100 (docs/usage.md)")


def _baselines_file(cfg: ReproduceConfig) -> Path:
    return cfg.out / "runs" / "baselines.json"


def _planned(cfg: ReproduceConfig) -> dict | None:
    """``baselines.json`` when it holds every planner on the asked number of spools."""
    from textile_mjx.baselines import compare

    try:
        result = json.loads(_baselines_file(cfg).read_text())
        ok = result["episodes"] == cfg.episodes and set(result["planners"]) == set(compare.PLANNERS)
    except (OSError, ValueError, KeyError, TypeError):
        return None
    return result if ok else None


def _plan_baselines(cfg: ReproduceConfig, pool, log, beside: str | None = None,
                    wait_for_device: Callable[[], Any] | None = None) -> dict:
    """The planners on the held-out spools, written to ``baselines.json`` (its policies kept
    when the file has some); ``beside`` says what ran on the machine meanwhile, and
    ``wait_for_device`` holds trajectory optimisation back (``compare.compare``)."""
    from textile_mjx.baselines import compare

    log(f"baselines: {', '.join(compare.PLANNERS)} on {cfg.episodes} held-out spools")
    result = compare.compare("reach_em", cfg.episodes, compare.PLANNERS,
                             native_check=cfg.native, workers=pool if pool else 0, log=log,
                             wait_for_device=wait_for_device)
    if beside is not None:
        result["beside"] = beside
    result["policies"] = {}
    compare.write(result, _baselines_file(cfg))
    return result


def _baselines(cfg: ReproduceConfig, exps: Sequence, pool, log,
               timed: dict[str, dict] | None = None) -> None:
    """``OUT/runs/baselines.json``: the planners on the held-out spools (unless done), and the
    trained policies of segment 1 timed the same way (those not in the file or ``timed``)."""
    from textile_mjx.baselines import compare

    path = _baselines_file(cfg)
    result = before = _planned(cfg)
    if result is None:
        result = _plan_baselines(cfg, pool, log)
    timed = {**result.get("policies", {}), **(timed or {})}
    todo = [cfg.out / "runs" / e.name / RUN_ID for e in exps
            if e.name not in timed and _segment_1(e)]
    if todo or before is None or timed != result.get("policies"):
        result["policies"] = {**timed, **compare.time_policies(todo, cfg.episodes)}
        compare.write(result, path)
        log(f"baselines: wrote {path}")
    else:
        log(f"baselines: done before ({path})")


def _segment_1(exp) -> bool:
    """Whether ``exp`` plans A -> B, the baselines' query (its policy is timed beside them)."""
    from textile_mjx import envs

    return envs.default_config(exp.env, **exp.env_overrides).segment == 1


def _steps_done(cfg: ReproduceConfig, exps: Sequence) -> int:
    """Env steps trained so far, every seed of every experiment (read off metrics.jsonl)."""
    done = 0
    for e in exps:
        run_dir = cfg.out / "runs" / e.name / RUN_ID
        if (run_dir / "experiment.json").is_file():
            done += min(_trained_steps(run_dir), e.run.total_steps) * e.run.seeds
    return done


def _bar(cfg: ReproduceConfig, exps: Sequence):
    """The overall bar: env steps of every seed of every experiment, the trained ones done."""
    if not cfg.progress:
        return None
    import sys

    from tqdm import tqdm

    total = sum(e.run.total_steps * e.run.seeds for e in exps)
    return tqdm(total=total, initial=_steps_done(cfg, exps), desc="reproduce",
                unit=" env steps", unit_scale=True, file=sys.stderr, dynamic_ncols=True)


def default_jobs(backend: str | None = None) -> int:
    """Experiments trained at once when :attr:`ReproduceConfig.jobs` is None: all of them
    (:data:`ALL_JOBS`) on an accelerator, whose card the runs share, and 1 on a CPU, whose
    cores one run's XLA already keeps busy."""
    if backend is None:
        import jax

        backend = jax.default_backend()
    return 1 if backend == "cpu" else ALL_JOBS


def _enable_cache(cache: str | None) -> None:
    if cache is not None:
        from textile_mjx.compile_cache import enable_compile_cache

        enable_compile_cache(cache)


def _job(exp, cfg: ReproduceConfig, tag: str, lines, cache: str | None, time_it: bool
         ) -> tuple[list[float], dict | None]:
    """One experiment in a process of its own: train, evaluate (the native replay in this
    process) and, when ``time_it``, time its policy as the baselines are timed (while the card
    is still shared); its log lines go to ``lines`` (a queue the parent prints). Returns the
    held-out success per seed and the timing (or None)."""
    from textile_mjx.baselines import compare

    _enable_cache(cache)
    quiet = dataclasses.replace(cfg, progress=False)
    success = _success(_experiment(exp, quiet, None, tag, lines.put, None))
    if not time_it:
        return success, None
    return success, compare.time_policies([cfg.out / "runs" / exp.name / RUN_ID],
                                          cfg.episodes)[exp.name]


def _planners_job(cfg: ReproduceConfig, lines, cache: str | None, beside: str,
                  trained=None) -> None:
    """The baselines' planners in a process of their own beside the training (their
    RRT-Connect queries and native replays in a pool of ``cfg.workers`` processes); with
    ``trained`` (an event), trajectory optimisation, compiled at the start, plans once it is
    set, so that its batch has the card to itself."""
    from textile_mjx.evaluate import workers

    def wait():
        lines.put("baselines: trajopt compiled, waiting for the experiments to end")
        trained.wait()

    _enable_cache(cache)
    pool = workers.pool(cfg.workers)
    try:
        _plan_baselines(cfg, pool, lines.put, beside, None if trained is None else wait)
    finally:
        if pool is not None:
            pool.shutdown()


def _beside(n: int, at_once: int) -> str:
    """``baselines.json``'s ``beside`` when the planners run beside ``n`` experiments."""
    return (f"the planners ran while {n} experiment(s) trained on the same machine, {at_once} "
            "at a time, trajectory optimisation (compiled meanwhile) once they had ended; the "
            "policies were timed in their own processes after their evaluation, the card still "
            "shared")


def _side_by_side(exps: Sequence, cfg: ReproduceConfig, jobs: int, log, bar
                  ) -> tuple[dict[str, list[float]], dict[str, dict]]:
    """Every experiment in a ``spawn`` process of its own, ``jobs`` at a time, and the
    baselines' planners (unless done) in one more, the bar following the metrics files; a job
    that fails does not stop the others, and the first failure is raised once all have ended.
    Returns each experiment's held-out success per seed and the policies timed in their jobs
    (those of segment 1 that ``baselines.json`` does not time yet)."""
    import multiprocessing
    from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
    from queue import Empty

    from textile_mjx import compile_cache

    def drain():
        while True:
            try:
                log(lines.get_nowait())
            except Empty:
                return

    ctx = multiprocessing.get_context("spawn")
    cache = compile_cache.folder()
    cache = None if cache is None else str(cache)
    planned = _planned(cfg)
    timed = set() if planned is None else set(planned.get("policies", {}))
    at_once = min(jobs, len(exps))
    success, timing, failed = {}, {}, {}
    with ctx.Manager() as manager, ProcessPoolExecutor(at_once + (planned is None),
                                                       mp_context=ctx) as ex:
        lines = manager.Queue()
        trained = manager.Event()
        futures = {}
        if planned is None:  # first, so that it starts at once
            futures[ex.submit(_planners_job, cfg, lines, cache, _beside(len(exps), at_once),
                              trained)] = "baselines"
        for k, exp in enumerate(exps, 1):
            time_it = exp.name not in timed and _segment_1(exp)
            futures[ex.submit(_job, exp, cfg, f"[{k}/{len(exps)}]", lines, cache,
                              time_it)] = exp.name
        pending = set(futures)
        while pending:
            done, pending = wait(pending, timeout=2.0, return_when=FIRST_COMPLETED)
            drain()
            if not trained.is_set() and pending <= {f for f, n in futures.items()
                                                     if n == "baselines"}:
                trained.set()  # every experiment has ended (or failed)
            for fut in done:
                name = futures[fut]
                try:
                    out = fut.result()
                except Exception as err:  # noqa: BLE001  (raised below, after the others)
                    failed[name] = err
                    log(f"{name}: failed: {type(err).__name__}: {err}")
                    continue
                if name != "baselines":
                    success[name] = out[0]
                    if out[1] is not None:
                        timing[name] = out[1]
            if bar is not None:
                bar.n = _steps_done(cfg, exps)
                bar.refresh()
        drain()
    if failed:
        raise next(iter(failed.values()))
    return {e.name: success[e.name] for e in exps}, timing


def reproduce(cfg: ReproduceConfig, backend: str | None = None,
              log: Callable[[str], Any] | None = None) -> Reproduced:
    """Train, evaluate, compare and report everything ``cfg`` names, skipping what is done
    (the module docstring); returns a :class:`Reproduced`.

    ``backend`` is what the ``auto`` profile follows (default ``jax.default_backend()``);
    ``log`` gets one line per experiment as it starts and ends (default: above the bar).

    Raises:
        the errors of :func:`plan` and :class:`ReproduceError` before anything trains; then
        whatever training, evaluation or the report raise (what was done stays done).
    """
    from textile_mjx import report
    from textile_mjx.evaluate import workers

    if log is None:
        from tqdm import tqdm

        log = tqdm.write
    os.environ.setdefault(*SHARED_CARD)  # the runs' processes inherit it
    profile, exps = plan(cfg, backend)
    jobs = default_jobs(backend) if cfg.jobs is None else cfg.jobs
    for exp in exps:  # a folder of another configuration is an error before anything trains
        run_state(cfg.out / "runs" / exp.name / RUN_ID, exp)
    changed = [e for e in cfg.experiments if profiles.load_profile(profile).of(e)]
    log(f"reproduce: {len(exps)} experiment(s) x {cfg.seeds} seed(s), profile {profile} "
        f"({'changing ' + ', '.join(changed) if changed else 'the files as they are'}), "
        f"{min(jobs, len(exps))} at a time, into {cfg.out}")
    (cfg.out / "runs").mkdir(parents=True, exist_ok=True)
    bar = _bar(cfg, exps)
    side_by_side = jobs > 1 and len(exps) > 1
    if side_by_side and _on_gpu(backend) and not mps_running():
        log(_mps_hint(min(jobs, len(exps))))
    pool = None  # the replay/RRT workers, started when the parent needs them
    t0 = time.time()
    timed: dict[str, dict] = {}
    try:
        if side_by_side:
            success, timed = _side_by_side(exps, cfg, jobs, log, bar)
        pool = workers.pool(cfg.workers)
        if not side_by_side:
            success = {}
            for k, exp in enumerate(exps, 1):
                ev = _experiment(exp, cfg, pool, f"[{k}/{len(exps)}]", log, bar)
                success[exp.name] = _success(ev)
                _drop_compiled()
        _baselines(cfg, exps, pool, log, timed)
    finally:
        if bar is not None:
            bar.close()
        if pool is not None:
            pool.shutdown()
    rep = report.build_report(cfg.out / "runs", cfg.out, evaluate=False, episodes=cfg.episodes,
                              log=log)
    log(f"reproduce: done in {time.time() - t0:.0f} s; the report is {cfg.out / 'index.md'}")
    return Reproduced(cfg.out, profile, success, rep)
