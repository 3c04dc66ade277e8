"""The experiments side by side, a ``spawn`` process each, sharing one accelerator.

Each process trains, evaluates and times one experiment (:func:`_job`); one more runs the
baselines' planners (:func:`_planners_job`), trajectory optimisation once every experiment has
ended. :func:`mps_running` tells whether NVIDIA's Multi-Process Service is there to run the
processes' kernels at once (docs/usage.md).
"""

from __future__ import annotations

import dataclasses
import os
from collections.abc import Sequence
from pathlib import Path

from textile_mjx.reproduce.plan import RUN_ID, ReproduceConfig, _steps_done
from textile_mjx.reproduce.steps import (
    _experiment,
    _plan_baselines,
    _planned,
    _success,
    query_sets,
)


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
            "the reproduce lets them run at once (docs/usage.md, BENCHMARKS.md)")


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


def _planners_job(cfg: ReproduceConfig, sets: Sequence, lines, cache: str | None, beside: str,
                  trained=None) -> None:
    """The baselines' planners on each query set of ``sets`` (:func:`.steps.query_sets`), one
    after the other, in a process of their own beside the training (their RRT-Connect queries
    and native replays in a pool of ``cfg.workers`` processes); with ``trained`` (an event),
    trajectory optimisation, compiled at the start, plans once it is set, so that its batch
    has the card to itself."""
    from textile_mjx.evaluate import workers

    def wait():
        lines.put("baselines: trajopt compiled, waiting for the experiments to end")
        trained.wait()

    _enable_cache(cache)
    pool = workers.pool(cfg.workers)
    try:
        for q in sets:
            _plan_baselines(cfg, q, pool, lines.put, beside, None if trained is None else wait)
    finally:
        if pool is not None:
            pool.shutdown()


def _beside(n: int, at_once: int) -> str:
    """``baselines.json``'s ``beside`` when the planners run beside ``n`` experiments."""
    return (f"the planners ran while {n} experiment(s) trained on the same machine, {at_once} "
            "at a time, trajectory optimisation (compiled meanwhile) once they had ended; the "
            "policies were timed in their own processes after their evaluation, the card still "
            "shared")


def _still_to_do(cfg: ReproduceConfig, exps: Sequence) -> tuple[list, set[str]]:
    """The query sets whose planners are not done yet, and the experiments whose policies
    their files do not time yet."""
    sets = query_sets(exps)
    planned = {q.file: _planned(cfg, q) for q in sets}
    to_time = {n for q in sets for n in q.experiments
               if n not in (planned[q.file] or {}).get("policies", {})}
    return [q for q in sets if planned[q.file] is None], to_time


def _side_by_side(exps: Sequence, cfg: ReproduceConfig, jobs: int, log, bar
                  ) -> tuple[dict[str, list[float]], dict[str, dict]]:
    """Every experiment in a ``spawn`` process of its own, ``jobs`` at a time, and the
    baselines' planners (unless done) in one more, the bar following the metrics files; a job
    that fails does not stop the others, and the first failure is raised once all have ended.
    Returns each experiment's held-out success per seed and the policies timed in their jobs
    (those of segment 1 that their query set's file does not time yet)."""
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
    unplanned, to_time = _still_to_do(cfg, exps) if cfg.baselines else ([], set())
    at_once = min(jobs, len(exps))
    success, timing, failed = {}, {}, {}
    with ctx.Manager() as manager, ProcessPoolExecutor(at_once + bool(unplanned),
                                                       mp_context=ctx) as ex:
        lines = manager.Queue()
        trained = manager.Event()
        futures = {}
        if unplanned:  # first, so that it starts at once
            futures[ex.submit(_planners_job, cfg, unplanned, lines, cache,
                              _beside(len(exps), at_once), trained)] = "baselines"
        for k, exp in enumerate(exps, 1):
            time_it = exp.name in to_time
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
