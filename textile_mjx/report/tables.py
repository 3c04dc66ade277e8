"""The metrics table: every held-out evaluation metric of every experiment as mean +- 95% CI
across seeds (Student t), as markdown (``metrics.md``) and long-format CSV (``metrics.csv``).
"""

from __future__ import annotations

import csv
import io
import math
from typing import NamedTuple

from textile_mjx.report import evals, stats
from textile_mjx.report.runs import ExperimentRuns


def display(name: str) -> str:
    """``"ea_ppo"`` -> ``"EA-PPO"``."""
    return name.upper().replace("_", "-")

__all__ = ["KEPT_NOTE", "KEY_METRICS", "METRICS", "METRICS_NOTE", "MetricInfo", "display",
           "kept_markdown", "label", "metrics_by_metric_markdown", "metrics_csv",
           "metrics_markdown", "metrics_rows", "order_metrics"]


class MetricInfo(NamedTuple):
    label: str
    unit: str


#: Labels and units of the metrics the report knows (``eval.json``'s, plus ``q_jitter``); a
#: ``<name>_success`` variant (mean over the successful episodes only) takes its base's label.
METRICS = {
    "success": MetricInfo("success rate", "-"),
    "collision": MetricInfo("collision rate", "-"),
    "timeout": MetricInfo("time-out rate", "-"),
    "at_limit": MetricInfo("joint-limit rate", "-"),
    "native_collision": MetricInfo("native collision rate", "-"),
    "path_length": MetricInfo("path length", "m"),
    "steps": MetricInfo("steps", "steps"),
    "f1": MetricInfo("motion time f1", "s"),
    "duration": MetricInfo("duration", "s"),
    "control_time": MetricInfo("control time", "s"),
    "f2": MetricInfo("joint mileage f2", "rad"),
    "f3": MetricInfo("safety cost f3", "-"),
    "f4": MetricInfo("TCP smoothness f4", "m^2"),
    "joint_speed": MetricInfo("joint speed", "rad/s"),
    "joint_speed_limit_ratio": MetricInfo("joint speed / limit", "-"),
    "stability": MetricInfo("stability S", "-"),
    "q_jitter": MetricInfo("joint jitter", "rad"),
    "min_clearance": MetricInfo("min clearance", "m"),
    "return": MetricInfo("return", "-"),
    "bad_actions": MetricInfo("bad actions", "steps"),
}

#: The metrics of the page's table; path metrics over the successful episodes (the planned
#: paths; a seed without a success has no value).
KEY_METRICS = ("success", "collision", "timeout", "path_length_success", "steps_success",
               "f1_success", "f2_success", "f3_success", "f4_success", "joint_speed_success",
               "stability_success", "q_jitter_success", "min_clearance_success")


#: What the metrics tables hold, as the pages say it.
METRICS_NOTE = (
    "Per experiment, mean ± 95% CI across seeds (Student t) of each seed's mean over its "
    "held-out episodes; n = seeds with a value. 'successful' metrics average a seed's successful "
    "episodes only (a seed without a success has none). Every metric, in long format: "
    "`metrics.csv`.")


def _base(metric: str) -> tuple[str, bool]:
    if metric.endswith("_success") and metric.removesuffix("_success") in METRICS:
        return metric.removesuffix("_success"), True
    return metric, False


def order_metrics(names) -> list[str]:
    """Known metrics in :data:`METRICS` order (each followed by its ``_success`` variant),
    then the others sorted."""
    names = set(names)
    known = [m for k in METRICS for m in (k, f"{k}_success") if m in names]
    return known + sorted(names - set(known))


def label(metric: str, unit: bool = True) -> str:
    """``"path length, successful [m]"`` for ``path_length_success``; unknown keys as is."""
    base, succ = _base(metric)
    info = METRICS.get(base)
    if info is None:
        return metric
    text = info.label + (", successful" if succ else "")
    return text + ("" if info.unit == "-" or not unit else f" [{info.unit}]")


class Row(NamedTuple):
    experiment: str
    metric: str
    value: stats.MeanCI
    runs: tuple[str, ...]


def metrics_rows(groups: dict[str, ExperimentRuns], experiments: list[str]) -> list[Row]:
    """One row per (evaluated experiment, metric) in ``experiments`` order."""
    present = [groups[n] for n in experiments if n in groups and groups[n].evaluated]
    names = order_metrics(evals.metric_names(present))
    rows = []
    for er in present:
        runs = tuple(r.label for r in er.evaluated)
        for metric in names:
            rows.append(Row(er.name, metric, stats.mean_ci(evals.values(er, metric)), runs))
    return rows


def metrics_csv(rows: list[Row]) -> str:
    """Long format: ``experiment, metric, mean, ci95_half, lo, hi, n_seeds, runs``."""
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(["experiment", "metric", "mean", "ci95_half", "lo", "hi", "n_seeds", "runs"])
    for r in rows:
        v = r.value

        def num(x):
            return "" if not math.isfinite(x) else repr(float(x))

        w.writerow([r.experiment, r.metric, num(v.mean), num(v.half), num(v.lo), num(v.hi), v.n,
                    " ".join(r.runs)])
    return buf.getvalue()


def metrics_markdown(rows: list[Row], groups: dict[str, ExperimentRuns],
                     experiments: list[str], metrics: tuple[str, ...] | None = None) -> str:
    """Experiments as rows, ``metrics`` (default: all in ``rows``) as columns; unevaluated or
    missing experiments say so."""
    names = order_metrics({r.metric for r in rows}) if metrics is None else list(metrics)
    by = {(r.experiment, r.metric): r.value for r in rows}
    head = ["experiment", "seeds", "env steps / seed", "episodes / seed"] + [label(m)
                                                                            for m in names]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for name in experiments:
        er = groups.get(name)
        shown = display(name)
        if er is None or not er.used:
            lines.append(f"| {shown} | missing: no finished runs |" + " |" * (len(head) - 2))
            continue
        if not er.evaluated:
            lines.append(f"| {shown} | {er.seeds} | {er.env_steps:,} | not evaluated |"
                         + " |" * (len(head) - 4))
            continue
        eps = sorted({int(r.eval.get("episodes", 0)) for r in er.evaluated})
        cells = [shown, str(sum(len(r.eval["seeds"]) for r in er.evaluated)), f"{er.env_steps:,}",
                 "/".join(str(e) for e in eps)]
        cells += [by[(name, m)].fmt() if (name, m) in by else "-" for m in names]
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def metrics_by_metric_markdown(rows: list[Row]) -> str:
    """Metrics as rows, evaluated experiments as columns (the full table)."""
    exps = list(dict.fromkeys(r.experiment for r in rows))
    names = order_metrics({r.metric for r in rows})
    by = {(r.experiment, r.metric): r.value for r in rows}
    lines = ["| metric | " + " | ".join(display(e) for e in exps) + " |",
             "|" + "---|" * (len(exps) + 1)]
    for m in names:
        cells = [by[(e, m)].fmt() if (e, m) in by else "-" for e in exps]
        lines.append(f"| {label(m)} | " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


KEPT_NOTE = (
    "Runs with `run.track_best` (the paper protocol) judge the last policy and keep, per seed, "
    "the one its validation evaluations rated best (success, then return; validation spools of "
    "their own seed), evaluated once on the held-out spools (`selection.json`). *last*: the "
    "held-out success of the judged policy (`eval.json`); *kept*: that of the kept one; "
    "*kept - last*: the mean of the per-seed differences with its 95% Student-t interval "
    "(seeds paired).")


def kept_markdown(groups: dict[str, ExperimentRuns], experiments: list[str]) -> str | None:
    """The kept policy beside the judged one, per experiment whose evaluated runs have a
    ``selection.json`` (see :data:`KEPT_NOTE`); None when none has.

    Columns: experiment, judged (``last`` or ``kept``), seeds, the last and the kept policy's
    held-out success (mean ± 95% CI), the paired difference, and the env steps at which the
    seeds kept their policy (median [min, max]).

    Raises:
        RunFormatError: a malformed ``selection.json`` (:meth:`.runs.Run.selection`).
    """
    lines = []
    for name in experiments:
        er = groups.get(name)
        last, kept, steps, judged = [], [], [], set()
        for r in er.evaluated if er is not None else []:
            doc = r.selection()
            if doc is None:
                continue
            judged.add(str(doc["judged"]))
            for s in r.eval["seeds"]:
                i = int(s["seed_index"])
                last.append(float(s["metrics"]["success"]))
                kept.append(float(doc["held_out"]["success"][i]))
                steps.append(int(doc["env_steps_per_seed"][i]))
        if not last:
            continue
        d = stats.mean_ci(list(map(float.__sub__, kept, last)))
        diff = ("-" if not math.isfinite(d.half) else
                f"{d.mean:+.3f} [{d.lo:+.3f}, {d.hi:+.3f}]")
        s = sorted(steps)
        lines.append(f"| {display(name)} | {'/'.join(sorted(judged))} | {len(last)} | "
                     f"{stats.mean_ci(last).fmt()} | {stats.mean_ci(kept).fmt()} | {diff} | "
                     f"{s[len(s) // 2]:,} [{s[0]:,}, {s[-1]:,}] |")
    if not lines:
        return None
    head = ("| experiment | judged | seeds | last: held-out success | kept: held-out success | "
            "kept - last | kept at env steps, median [min, max] |\n|---|---|---:|---|---|---|---|")
    return KEPT_NOTE + "\n\n" + head + "\n" + "\n".join(lines) + "\n"
