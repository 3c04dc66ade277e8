"""The whole reproduce: the experiments one after the other or side by side, the baselines,
the report (:func:`reproduce`)."""

from __future__ import annotations

import os
import time
from collections.abc import Callable, Sequence
from typing import Any

from textile_mjx import profiles
from textile_mjx.reproduce.plan import (
    RUN_ID,
    SHARED_CARD,
    ReproduceConfig,
    Reproduced,
    _steps_done,
    default_jobs,
    plan,
    run_state,
)
from textile_mjx.reproduce.side_by_side import _mps_hint, _on_gpu, _side_by_side, mps_running
from textile_mjx.reproduce.steps import _baselines, _experiment, _success, query_sets


def _drop_compiled() -> None:
    """Drop every program JAX compiled so far in this process (``jax.clear_caches``): on the
    CPU each experiment's executables keep about 4,000 memory mappings, and the twelve and
    trajectory optimisation in one process pass Linux's default limit of 65,530
    (``vm.max_map_count``), where LLVM's next compile aborts the process."""
    import jax

    jax.clear_caches()


def _bar(cfg: ReproduceConfig, exps: Sequence):
    """The overall bar: env steps of every seed of every experiment, the trained ones done."""
    if not cfg.progress:
        return None
    import sys

    from tqdm import tqdm

    total = sum(e.run.total_steps * e.run.seeds for e in exps)
    return tqdm(total=total, initial=_steps_done(cfg, exps), desc="reproduce",
                unit=" env steps", unit_scale=True, file=sys.stderr, dynamic_ncols=True)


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
    query_sets(exps)  # as are layout experiments of different ranges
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
        if cfg.baselines:
            _baselines(cfg, exps, pool, log, timed)
        else:
            log("reproduce: no baselines (--no-baselines)")
    finally:
        if bar is not None:
            bar.close()
        if pool is not None:
            pool.shutdown()
    rep = report.build_report(cfg.out / "runs", cfg.out, evaluate=False, episodes=cfg.episodes,
                              log=log, protocol="paper" if profile == "paper" else "ours")
    log(f"reproduce: done in {time.time() - t0:.0f} s; the report is {cfg.out / 'index.md'}")
    return Reproduced(cfg.out, profile, success, rep)
