"""The report page ``index.md``: coverage of the twelve experiments, the figures with their
captions, the metrics table, the claims table, the baselines' comparison and the parts beyond
the paper (robustness, the cycle, layouts)."""

from __future__ import annotations

import time
from pathlib import Path

from textile_mjx.report import stats, tables
from textile_mjx.report.figures import FigureOut
from textile_mjx.report.runs import ExperimentRuns
from textile_mjx.report.tables import display

__all__ = ["FIGURES", "coverage_markdown", "page_markdown"]

#: File name, title and what a figure needs when it cannot be drawn.
FIGURES = (
    ("fig10_training_curves.png", "Figure 10: training curves, base vs EA",
     "finished runs of a base or EA experiment"),
    ("fig11_stability.png", "Figure 11: stability S over training",
     "finished runs with evaluations during training (run.eval_episodes > 0)"),
    ("fig12_radar.png", "Figure 12: radar chart of the held-out metrics",
     "evaluated runs (eval.json)"),
    ("fig13_paths.png", "Figure 13: final paths among the obstacles",
     "evaluated runs of EM-SAC, SAC, DDPG or EM-DDPG with TCP paths"),
    ("fig14_joint_angles.png", "Figure 14: joint angles along the final paths",
     "evaluated runs of EM-SAC, SAC, DDPG or EM-DDPG with joint paths"),
    ("fig15_baseline_paths.png", "Figure 15 (beyond the paper): baselines against EM-SAC",
     "baselines.json in the runs directory (python -m textile_mjx baselines)"),
    ("fig16_robustness.png", "Figure 16 (beyond the paper): robustness to noise and new layouts",
     "robustness.json in the runs directory (python -m textile_mjx robustness)"),
    ("fig17_cycle.png", "Figure 17 (beyond the paper): the whole yarn cycle",
     "cycle.json in the runs directory (python -m textile_mjx cycle)"),
    ("fig18_layouts.png", "Figure 18 (beyond the paper): held-out layouts and the planned paths",
     "evaluated runs of an experiment on drawn layouts (layout_em_sac, layout_em_ppo)"),
    ("fig19_aggregate.png", "Figure 19 (beyond the paper): aggregate statistics (rliable)",
     "evaluated runs (eval.json)"),
)


def coverage_markdown(groups: dict[str, ExperimentRuns], experiments: list[str]) -> str:
    """One line per experiment: runs used, seeds, env steps, evaluation; then runs left out."""
    lines = ["| experiment | status | runs used | seeds | env steps / seed | evaluated seeds |",
             "|---|---|---|---|---|---|"]
    for name in experiments:
        er = groups.get(name)
        if er is None or not er.used:
            why = "no runs" if er is None else "no finished runs"
            lines.append(f"| {display(name)} | **missing** ({why}) | - | - | - | - |")
            continue
        n_eval = sum(len(r.eval["seeds"]) for r in er.evaluated)
        status = "evaluated" if n_eval else "trained, not evaluated"
        runs = ", ".join(r.run_id for r in er.used)
        lines.append(f"| {display(name)} | {status} | {runs} | {er.seeds} | "
                     f"{er.env_steps:,} | {n_eval} |")
    diverged = [(r.label, r.diverged_text()) for er in groups.values() for r in er.used
                if r.diverged()]
    if diverged:
        lines += ["", "Diverged seeds (their last policies are evaluated as they are, as failures "
                  "where their actions are non-finite):", ""]
        lines += [f"- {label}: {text}" for label, text in diverged]
    skipped = [(er.name, rid, why) for er in groups.values() for rid, why in er.skipped]
    if skipped:
        lines += ["", "Runs left out:", ""]
        lines += [f"- {name}/{rid}: {why}" for name, rid, why in skipped]
    return "\n".join(lines) + "\n"


def page_markdown(runs_dir: Path, groups: dict[str, ExperimentRuns], experiments: list[str],
                  figures: dict[str, FigureOut | None], metrics_md: str, claims_md: str,
                  evaluated_now: list[str], baselines_md: str | None = None,
                  robustness_md: str | None = None, cycle_md: str | None = None,
                  layouts_md: str | None = None) -> str:
    """The whole ``index.md``."""
    n_runs = sum(len(er.used) for er in groups.values())
    parts = [
        "# Reproduction report: DRL path planning for the textile robot arm",
        "",
        f"Built {time.strftime('%Y-%m-%d %H:%M')} from `{runs_dir}` ({n_runs} run(s) used). "
        f"Every interval is a {stats.CONFIDENCE:.0%} confidence interval across seeds "
        "(Student t); seeds are the unit of replication.",
        "",
        "## Experiments",
        "",
        coverage_markdown(groups, experiments),
    ]
    if evaluated_now:
        parts += [f"Evaluated while building this report: {', '.join(evaluated_now)}.", ""]
    parts += ["## Figures", ""]
    for file, title, needs in FIGURES:
        parts += [f"### {title}", ""]
        fig = figures.get(file)
        if fig is None:
            parts += [f"*Not drawn: no {needs}.*", ""]
        else:
            parts += [f"![{title}]({file})", "", fig.caption, ""]
    parts += ["## Metrics (held-out evaluation)", "", tables.METRICS_NOTE,
              "The full table: [metrics.md](metrics.md).", "", metrics_md,
              "## The paper's claims (Section 6.3)", "", claims_md]
    parts += ["## Baselines: straight-line IK, trajectory optimisation, RRT-Connect", ""]
    parts += [baselines_md if baselines_md else
              "*No baselines.json in the runs directory (python -m textile_mjx baselines).*", ""]
    parts += ["## Robustness: sensing and actuation noise, moved obstacles, new spools", ""]
    parts += [robustness_md if robustness_md else
              "*No robustness.json in the runs directory (python -m textile_mjx robustness).*",
              ""]
    parts += ["## The whole yarn cycle: segments 1-3 with the grasp and the placing", ""]
    parts += [cycle_md if cycle_md else
              "*No cycle.json in the runs directory (python -m textile_mjx cycle).*", ""]
    parts += ["## Layouts: one policy for cells it has never seen", ""]
    parts += [layouts_md if layouts_md else
              "*No evaluated runs of an experiment on drawn layouts (python -m textile_mjx train "
              "layout_em_sac).*", ""]
    return "\n".join(parts)
