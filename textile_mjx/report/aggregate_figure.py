"""Figure 19 of the report: the aggregate statistics of :mod:`textile_mjx.report.aggregate`
(IQM, probability of improvement, performance profiles, sample efficiency) in four panels."""

from __future__ import annotations

from pathlib import Path

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure
from matplotlib.ticker import FuncFormatter
from rliable import plot_utils

from textile_mjx.report.aggregate import (
    REFERENCE,
    EfficiencyCurve,
    Groups,
    ImprovementTable,
    IqmRow,
    Profile,
    efficiency_curves,
    improvement_table,
    iqm_table,
    performance_profiles,
    prefix,
)
from textile_mjx.report.figures import VARIANTS, FigureOut, note, source_line, steps_label
from textile_mjx.report.tables import display

__all__ = ["ALGO_COLORS", "VERSION_STYLES", "fig_aggregate"]

ALGO_COLORS = {"ppo": "tab:blue", "sac": "tab:red", "ddpg": "tab:purple", "td3": "tab:brown"}
VERSION_STYLES = {"": "-", "ea_": "--", "em_": ":"}


def _panel_iqm(ax, rows: list[IqmRow]) -> None:
    for i, r in enumerate(rows):
        color = VARIANTS.get(prefix(r.experiment), ("", "0.3"))[1]
        ax.barh(i, r.iqm.hi - r.iqm.lo, left=r.iqm.lo, height=0.6, color=color, alpha=0.75)
        ax.vlines(r.iqm.point, i - 0.3, i + 0.3, color="k")
    ax.set_yticks(range(len(rows)), [f"{display(r.experiment)} (n={r.n})" for r in rows])
    ax.set_ylim(max(len(rows), 4) - 0.5, -0.5)  # top to bottom; a lone bar stays thin
    ax.set_xlim(-0.03, 1.03)
    ax.set_xlabel("IQM of the held-out success rate")
    ax.grid(axis="x", alpha=0.3)
    ax.set_title("(a) IQM with 95% bootstrap interval", loc="left")


def _panel_improvement(ax, table: ImprovementTable) -> None:
    if not table.rows:
        note(ax, "no pair with evaluated seeds on both sides")
    else:
        sep = ","
        rows = table.rows[::-1]  # rliable draws the first pair at the bottom
        est = {f"{display(r.x)}{sep}{display(r.y)}": r.p.point for r in rows}
        ci = {f"{display(r.x)}{sep}{display(r.y)}": np.array([r.p.lo, r.p.hi]) for r in rows}
        colors = [VARIANTS.get(prefix(r.x), ("", "0.3"))[1] for r in rows]
        plot_utils.plot_probability_of_improvement(
            est, ci, pair_separator=sep, ax=ax, colors=colors, xticks=[0, 0.25, 0.5, 0.75, 1],
            xlabel="P(X > Y), held-out success", left_ylabel="", right_ylabel="",
            labelsize="medium", ticklabelsize="medium")
        ax.axvline(0.5, color="0.4", lw=1, ls="--")
    ax.set_title("(b) P(X > Y): X (left) over the base version Y (right)", loc="left")


def _panel_profiles(ax, profiles: list[Profile]) -> None:
    if not profiles:
        note(ax, "no evaluated seeds")
    else:
        plot_utils.plot_performance_profiles(
            {f"{p.version} (n={p.n})": p.fraction for p in profiles}, profiles[0].tau,
            performance_profile_cis={f"{p.version} (n={p.n})": (p.lo, p.hi) for p in profiles},
            ax=ax,
            colors={f"{p.version} (n={p.n})": _version_color(p.version) for p in profiles},
            xlabel=r"held-out success rate $\tau$",
            ylabel=r"fraction of seeds with success > $\tau$",
            labelsize="medium", ticklabelsize="medium", legend=True, legendsize="small")
    ax.set_title("(c) performance profiles, seeds pooled over the algorithms", loc="left")


def _version_color(version: str) -> str:
    return next(c for v, c in VARIANTS.values() if v == version)


def _panel_efficiency(ax, curves: list[EfficiencyCurve]) -> None:
    ax.set_title("(d) IQM of the validation success over training", loc="left")
    if not curves:
        note(ax, "no eval/success logged during training")
        return
    for c in curves:
        color = ALGO_COLORS.get(c.experiment.split("_")[-1], "0.3")
        ls = VERSION_STYLES.get(prefix(c.experiment), "-")
        ax.plot(c.x, c.iqm, color=color, ls=ls, lw=1.8,
                marker="o", ms=3, label=f"{display(c.experiment)} (n={c.n})")
        ax.fill_between(c.x, c.lo, c.hi, color=color, alpha=0.12, lw=0)
    ax.set_ylim(-0.03, 1.03)
    ax.xaxis.set_major_formatter(FuncFormatter(steps_label))
    ax.set_xlabel("env steps per seed")
    ax.set_ylabel("IQM of eval/success")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7, ncol=3, loc="best")


def fig_aggregate(groups: Groups, out: Path, *, reps: int = 2000,
                  seed: int = 0) -> FigureOut | None:
    """Figure 19 (``out/fig19_aggregate.png``): (a) IQM of the held-out success per experiment,
    (b) P(X > Y) of EA and EM over base, (c) performance profiles per version, (d) IQM of the
    validation success over env steps; None when no experiment has evaluated seeds."""
    rows = iqm_table(groups, "success", reps, seed)
    if not rows:
        return None
    table = improvement_table(groups, "success", reps, seed)
    profiles = performance_profiles(groups, "success", reps=reps, seed=seed)
    curves = efficiency_curves(groups, "eval/success", reps=reps, seed=seed)
    fig = Figure(figsize=(16, 11), layout="constrained")
    axes = fig.subplots(2, 2)
    _panel_iqm(axes[0][0], rows)
    _panel_improvement(axes[0][1], table)
    _panel_profiles(axes[1][0], profiles)
    _panel_efficiency(axes[1][1], curves)
    fig.suptitle("Aggregate statistics across seeds (rliable; Agarwal et al., NeurIPS 2021)")
    FigureCanvasAgg(fig)
    path = Path(out) / "fig19_aggregate.png"
    fig.savefig(path, dpi=110)
    sources = "; ".join(source_line(groups[r.experiment], seeds=r.n) for r in rows)
    skipped = ("" if not table.skipped else " Pairs not compared: " + "; ".join(
        f"{display(x)} vs {display(y)} ({why})" for x, y, why in table.skipped) + ".")
    kinds = {c.per_seed for c in curves}
    unit = ("one curve per seed" if kinds == {True} else
            "some curves are a run's mean over its seeds (no per-seed log)" if curves else "")
    caption = (
        "Aggregate statistics of the held-out success rate (eval.json, one value per seed). "
        "(a) interquartile mean (mean of the middle 50% of the seeds) with its 95% stratified "
        "bootstrap interval over seeds; (b) probability that a seed of the EA or EM version "
        "scores above a seed of the base version (ties count half; 0.5 = no difference), with "
        "its 95% bootstrap interval; (c) fraction of seeds (pooled over the four algorithms) "
        "whose success exceeds τ, with 95% bands; (d) IQM of the success on the evaluation "
        "spools during training (eval/success) over env steps, curves interpolated onto a "
        f"common grid, with 95% pointwise bootstrap bands{'; ' + unit if unit else ''}; "
        "colour: algorithm, line style: base (solid), EA (dashed), EM (dotted). "
        f"{reps:,} bootstrap resamples, seed {seed}. Reference: {REFERENCE}.{skipped} "
        f"Runs: {sources}.")
    return FigureOut(path, caption)
