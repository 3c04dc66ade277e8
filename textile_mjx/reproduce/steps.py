"""One experiment (train, evaluate) and the baselines of a reproduce, each skipped when done."""

from __future__ import annotations

import json
import shutil
import time
from collections.abc import Callable, Sequence
from typing import Any, NamedTuple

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


class Queries(NamedTuple):
    """One set of the baselines' queries: the file under ``OUT/runs`` they are written to, the
    env (and config changes) they are planned and scored in, and the experiments whose
    policies are timed beside them (segment 1, the same held-out queries)."""

    file: str
    env: str
    overrides: dict | None
    experiments: tuple[str, ...]


def _layout_fields(exp) -> dict:
    return {k: v for k, v in exp.env_overrides.items() if k.startswith("layout_")}


def query_sets(exps: Sequence) -> list[Queries]:
    """The baselines' query sets of a reproduce of ``exps``: the paper's cell
    (``baselines.json``, planned unless every experiment of segment 1 draws layouts) and,
    when some experiment draws layouts (``layout_max_boxes`` > 0), their held-out layouts
    (``layout_baselines.json``, planned in that experiment's env).

    Raises:
        ReproduceError: the layout experiments draw from different ranges (their held-out
            layouts differ, so no one set of planned queries serves them all).
    """
    from textile_mjx.report import baselines, layouts
    from textile_mjx.reproduce.plan import ReproduceError

    seg1 = [e for e in exps if _segment_1(e)]
    drawn = [e for e in seg1 if int(e.env_overrides.get("layout_max_boxes", 0)) > 0]
    cell = tuple(e.name for e in seg1 if e not in drawn)
    out = [] if drawn and not cell else [Queries(baselines.FILE, "reach_em", None, cell)]
    if drawn:
        kinds = {(e.env, json.dumps(_layout_fields(e), sort_keys=True)) for e in drawn}
        if len(kinds) > 1:
            raise ReproduceError("the layout experiments " + ", ".join(e.name for e in drawn)
                                 + " draw their layouts from different ranges (env config "
                                 "layout_*): reproduce them apart")
        out.append(Queries(layouts.FILE, drawn[0].env, dict(drawn[0].env_overrides),
                           tuple(e.name for e in drawn)))
    return out


def _planned(cfg: ReproduceConfig, q: Queries) -> dict | None:
    """``q``'s file when it holds every planner on the asked number of queries."""
    from textile_mjx.baselines import compare

    try:
        result = json.loads((cfg.out / "runs" / q.file).read_text())
        ok = result["episodes"] == cfg.episodes and set(result["planners"]) == set(compare.PLANNERS)
    except (OSError, ValueError, KeyError, TypeError):
        return None
    return result if ok else None


def _plan_baselines(cfg: ReproduceConfig, q: Queries, pool, log, beside: str | None = None,
                    wait_for_device: Callable[[], Any] | None = None) -> dict:
    """The planners on ``q``'s held-out queries, written to its file (no policies yet);
    ``beside`` says what ran on the machine meanwhile, and ``wait_for_device`` holds
    trajectory optimisation back (``compare.compare``)."""
    from textile_mjx.baselines import compare

    where = "" if q.overrides is None else f" in the layouts of {', '.join(q.experiments)}"
    log(f"baselines: {', '.join(compare.PLANNERS)} on {cfg.episodes} held-out queries{where}")
    result = compare.compare(q.env, cfg.episodes, compare.PLANNERS, env_overrides=q.overrides,
                             native_check=cfg.native, workers=pool if pool else 0, log=log,
                             wait_for_device=wait_for_device)
    if beside is not None:
        result["beside"] = beside
    result["policies"] = {}
    compare.write(result, cfg.out / "runs" / q.file)
    return result


def _baselines(cfg: ReproduceConfig, exps: Sequence, pool, log,
               timed: dict[str, dict] | None = None) -> None:
    """Every query set's file (:func:`query_sets`): the planners on its held-out queries
    (unless done), and its experiments' policies timed the same way (those not in the file or
    ``timed``)."""
    from textile_mjx.baselines import compare

    timed = timed or {}
    for q in query_sets(exps):
        path = cfg.out / "runs" / q.file
        result = before = _planned(cfg, q)
        if result is None:
            result = _plan_baselines(cfg, q, pool, log)
        have = {**result.get("policies", {}),
                **{n: t for n, t in timed.items() if n in q.experiments}}
        todo = [cfg.out / "runs" / n / RUN_ID for n in q.experiments if n not in have]
        if todo or before is None or have != result.get("policies"):
            result["policies"] = {**have, **compare.time_policies(todo, cfg.episodes)}
            compare.write(result, path)
            log(f"baselines: wrote {path}")
        else:
            log(f"baselines: done before ({path})")


def _segment_1(exp) -> bool:
    """Whether ``exp`` plans A -> B, the baselines' query (its policy is timed beside them)."""
    from textile_mjx import envs

    return envs.default_config(exp.env, **exp.env_overrides).segment == 1
