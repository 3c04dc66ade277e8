"""One experiment (train, evaluate) and the baselines of a reproduce, each skipped when done."""

from __future__ import annotations

import json
import shutil
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

from textile_mjx.reproduce.plan import (
    RUN_ID,
    ReproduceConfig,
    _eval_done,
    _trained_steps,
    run_state,
)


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
