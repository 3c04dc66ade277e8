"""The report's figures (the paper's Figures 10-14) as PNGs, drawn with matplotlib's Agg canvas
(no display, no pyplot state). Every function returns a :class:`FigureOut` whose caption says
how many seeds, how many env steps and which runs fed the figure, or None where no run can feed
it (the page then says what is missing).

Here: the training curves (Figs 10, 11) and the radar (Fig 12); the path figures (Figs 13, 14)
are in :mod:`textile_mjx.report.paths`.
"""

from __future__ import annotations

from pathlib import Path
from typing import NamedTuple

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure
from matplotlib.ticker import FuncFormatter

from textile_mjx.report import evals, stats
from textile_mjx.report.runs import CurveSet, ExperimentRuns
from textile_mjx.report.tables import display

__all__ = ["ALGOS", "BAND", "VARIANTS", "FigureOut", "fig10_training_curves", "fig11_stability",
           "fig12_radar", "source_line"]

ALGOS = ("ppo", "sac", "ddpg", "td3")
VARIANTS = {"": ("base", "tab:blue"), "ea_": ("EA", "tab:orange"), "em_": ("EM", "tab:green")}
#: Radar axes: success, then path properties over the successful episodes where every
#: experiment shown has them, else over all episodes (the axis label says which).
RADAR_METRICS = ("success", "path_length", "steps", "f1", "f2", "f3", "f4", "joint_speed",
                 "stability", "q_jitter", "min_clearance")
RADAR_LABELS = {"success": "success", "path_length": "path length", "steps": "steps",
                "f1": "time f1", "f2": "mileage f2", "f3": "safety f3", "f4": "smooth. f4",
                "joint_speed": "joint speed", "stability": "S", "q_jitter": "jitter",
                "min_clearance": "clearance"}
RADAR_FLOOR = 0.1  # radius of an axis' smallest value
BAND = "mean ± 95% CI across seeds (Student t)"

Groups = dict[str, ExperimentRuns]


class FigureOut(NamedTuple):
    path: Path
    caption: str


def _save(fig: Figure, path: Path) -> Path:
    FigureCanvasAgg(fig)
    fig.savefig(path, dpi=110)
    return path


def source_line(er: ExperimentRuns, seeds: int | None = None) -> str:
    """``"EA-PPO: 5 seeds, 1,000,000 env steps/seed (runs ea_ppo/2026...)"``."""
    n = er.seeds if seeds is None else seeds
    runs = ", ".join(r.label for r in er.used)
    return f"{display(er.name)}: {n} seed(s), {er.env_steps:,} env steps/seed (runs {runs})"


def _missing(groups: Groups, names) -> list[str]:
    return [n for n in names if n not in groups or not groups[n].used]


def _sources(groups: Groups, names) -> str:
    present = [groups[n] for n in names if n in groups and groups[n].used]
    text = "; ".join(source_line(er) for er in present) if present else "no runs"
    missing = _missing(groups, names)
    if missing:
        text += ". Missing (no finished runs): " + ", ".join(display(m) for m in missing)
    return text + "."


#: Curves that are rates: their CI bands are cut to [0, 1], where a rate can lie.
RATE_KEYS = ("success", "success_from_a")


def _plot_band(ax, cs: CurveSet, color: str, label: str, smooth: bool = True,
               limits: tuple[float, float] | None = None) -> int:
    """Mean line and CI band of ``cs``; the band is cut to ``limits`` when given."""
    window = stats.default_window(cs.x.size) if smooth else 1
    ys = np.vstack([stats.smooth(row, window) for row in cs.y])
    mean, half, _ = stats.band(ys)
    n = ys.shape[0]
    unit = "seed" if cs.per_seed else "run"
    ax.plot(cs.x, mean, color=color, lw=1.8, label=f"{label} (n={n} {unit}{'s' * (n != 1)})")
    if n >= 2:
        lo, hi = mean - half, mean + half
        if limits is not None:
            lo, hi = np.clip(lo, *limits), np.clip(hi, *limits)
        ax.fill_between(cs.x, lo, hi, color=color, alpha=0.22, lw=0)
    return n


def note(ax, text: str) -> None:
    """``text`` in grey in the middle of ``ax``, where a panel has nothing to draw."""
    ax.text(0.5, 0.5, text, transform=ax.transAxes, ha="center", va="center", fontsize=10,
            color="0.4", wrap=True)


def steps_label(v: float, _pos=None) -> str:
    """Tick label of an env-step axis: ``250k``, ``1.5M``."""
    if abs(v) >= 1e6:
        return f"{v / 1e6:g}M"
    if abs(v) >= 1e3:
        return f"{v / 1e3:g}k"
    return f"{v:g}"


def _steps_axis(ax, drawn: bool = True) -> None:
    if drawn:
        ax.xaxis.set_major_formatter(FuncFormatter(steps_label))
        ax.set_xlabel("env steps per seed")
        ax.grid(alpha=0.3)
    else:
        ax.set_xticks([])
        ax.set_yticks([])


def _curve_panels(groups: Groups, axes_rows, keys, variants) -> list[str]:
    """Draw ``keys`` (one per row of axes; a tuple: the first one a run logs) for each
    algorithm (columns); notes what's missing."""
    kinds = set()
    for col, algo in enumerate(ALGOS):
        for row, key in enumerate(keys):
            ax = axes_rows[row][col]
            drawn, absent, empty = 0, [], []
            for prefix in variants:
                name = prefix + algo
                er = groups.get(name)
                alternatives = (key,) if isinstance(key, str) else key
                used, cs = (er.first_curves(*alternatives) if er is not None and er.used
                            else (None, None))
                if cs is None:
                    absent.append(display(name))
                    continue
                if not np.isfinite(cs.y).any():
                    empty.append(display(name))
                    continue
                kinds.add("per-seed" if cs.per_seed else "per-run")
                _plot_band(ax, cs, VARIANTS[prefix][1], display(name),
                           limits=(0.0, 1.0) if used in RATE_KEYS else None)
                drawn += 1
            msg = "\n".join(([f"no runs: {', '.join(absent)}"] if absent else [])
                            + ([f"no value logged yet: {', '.join(empty)}"] if empty else []))
            if msg and drawn:
                ax.set_title(msg.replace("\n", "; "), fontsize=8, color="0.4", loc="right")
            elif msg:
                note(ax, msg)
            if drawn:
                ax.legend(fontsize=8, loc="best")
            _steps_axis(ax, drawn > 0)
    return sorted(kinds)


def fig10_training_curves(groups: Groups, out: Path) -> FigureOut | None:
    """Figure 10: training success rate and return of base vs EA, one column per algorithm."""
    names = [p + a for a in ALGOS for p in ("", "ea_")]
    if len(_missing(groups, names)) == len(names):
        return None
    fig = Figure(figsize=(17, 7.6), layout="constrained")
    axes = fig.subplots(2, 4, squeeze=False)
    _curve_panels(groups, axes, (("success_from_a", "success"),
                                 ("episode_return_from_a", "episode_return")), ("", "ea_"))
    for col, algo in enumerate(ALGOS):
        axes[0][col].set_title(f"({'abcd'[col]}) {display(algo)} vs {display('ea_' + algo)}")
        axes[0][col].set_ylim(-0.03, 1.03)
    axes[0][0].set_ylabel("training success rate")
    axes[1][0].set_ylabel("training episode return")
    fig.suptitle("Training comparison of the base and EA versions (cf. paper Fig. 10)")
    path = _save(fig, out / "fig10_training_curves.png")
    per_seed = {n: groups[n].first_curves("episode_return_from_a", "episode_return")[1]
                for n in names if n in groups and groups[n].used}
    from_a = [display(n) for n in names if n in groups and groups[n].used
              and groups[n].curves("success_from_a") is not None]
    ret_note = ("the return is logged per seed, so its band spans seeds too"
                if per_seed and all(c is not None and c.per_seed for c in per_seed.values())
                else "the runner logs the return as the mean over a run's seeds, so each "
                     "return curve is one run and its band (shown only with several runs of an "
                     "experiment) spans runs, not seeds")
    which = (f" (for {', '.join(from_a)}: only the episodes that started near A, as the "
             "paper's do; the exploring starts next to B, a training-only extension, left out)"
             if from_a else "")
    caption = (
        "Training curves of the base and EA versions of each algorithm. Top: success rate of "
        f"the training episodes ended in each logged update{which}; bottom: their undiscounted "
        "return (the EA return includes -α·S, so its scale differs from the base return). "
        "Lines: mean "
        f"of the curves after a trailing mean over 1/25 of the logged points; bands: {BAND}, "
        "the success band cut to [0, 1]. "
        f"The success rate is logged per seed; {ret_note}; n in the legend counts the curves. "
        f"Runs: {_sources(groups, names)}")
    return FigureOut(path, caption)


def fig11_stability(groups: Groups, out: Path) -> FigureOut | None:
    """Figure 11: stability S over training (the evaluations during training), base / EA / EM
    per algorithm."""
    names = [p + a for a in ALGOS for p in VARIANTS]
    have = [n for n in names if n in groups and groups[n].used
            and groups[n].curves("eval/stability") is not None]
    if not have:
        return None
    fig = Figure(figsize=(17, 4.4), layout="constrained")
    axes = fig.subplots(1, 4, squeeze=False)
    kinds = _curve_panels(groups, axes, ("eval/stability",), tuple(VARIANTS))
    for col, algo in enumerate(ALGOS):
        axes[0][col].set_title(display(algo), loc="left")
    axes[0][0].set_ylabel("mean S (Eq. 12), evaluation spools")
    fig.suptitle("Stability S of the solutions over training (cf. paper Fig. 11)")
    path = _save(fig, out / "fig11_stability.png")
    unit = ("one curve per seed" if kinds == ["per-seed"] else
            "one curve per run: the runner logs the S as the mean over a run's seeds, "
            "so a band (shown only with several runs of an experiment) spans runs")
    caption = (
        "Mean stability S (Eq. 12, per step) of the deterministic policy at every evaluation "
        "during training, on the validation spool positions (runs with run.keep_best, which "
        "pick their policy on them) or else the held-out ones; lower S = more stable IK "
        "solutions. "
        f"Lines: mean of the curves after a trailing mean over 1/25 of the points; bands: "
        f"{BAND}; {unit}. Runs: {_sources(groups, names)}")
    return FigureOut(path, caption)


def fig12_radar(groups: Groups, out: Path) -> FigureOut | None:
    """Figure 12: radar chart of the held-out metrics, one panel per algorithm."""
    names = [p + a for a in ALGOS for p in VARIANTS]
    ev = [groups[n] for n in names if n in groups and groups[n].evaluated]
    if not ev:
        return None
    metrics, labels, means = _radar_axes(ev)
    if len(metrics) < 3:
        return None
    lo = {m: min(means[e][m] for e in means if np.isfinite(means[e][m])) for m in metrics}
    hi = {m: max(means[e][m] for e in means if np.isfinite(means[e][m])) for m in metrics}
    angles = np.linspace(0, 2 * np.pi, len(metrics), endpoint=False)
    fig = Figure(figsize=(12, 11.5), layout="constrained")
    for col, algo in enumerate(ALGOS):
        ax = fig.add_subplot(2, 2, col + 1, projection="polar")
        ax.set_xticks(angles)
        ax.set_xticklabels(labels, fontsize=9)
        ax.tick_params(axis="x", pad=8)
        ax.set_ylim(0, 1.0)
        ax.set_yticks([RADAR_FLOOR, 0.55, 1.0])
        ax.set_yticklabels(["min", "", "max"], fontsize=7, color="0.5")
        ax.set_title(display(algo), pad=14, fontsize=12)
        drawn = 0
        for prefix, (_, color) in VARIANTS.items():
            name = prefix + algo
            if name not in means:
                continue
            r = np.array([_radar_radius(means[name][m], lo[m], hi[m]) for m in metrics])
            ring = np.r_[angles, angles[:1]]
            ax.plot(ring, np.r_[r, r[:1]], color=color, lw=1.8, label=display(name))
            ax.fill(ring, np.r_[r, r[:1]], color=color, alpha=0.10)
            drawn += 1
        if drawn:
            ax.legend(fontsize=9, loc="lower left", bbox_to_anchor=(-0.12, -0.12))
        else:
            ax.text(0, 0, "no evaluated runs", ha="center", va="center", color="0.4")
    fig.suptitle("Held-out metrics of the base, EA and EM versions (cf. paper Fig. 12)")
    path = _save(fig, out / "fig12_radar.png")
    srcs = "; ".join(source_line(er, len(evals.values(er, "success"))) for er in ev)
    missing = [display(n) for n in names if n not in means]
    caption = (
        "Held-out evaluation metrics (mean over seeds of each seed's mean over its episodes). "
        f"Each axis runs linearly from the smallest (radius {RADAR_FLOOR:g}, 'min') to the largest "
        "value ('max') over all the experiments shown (an axis where they all agree sits "
        "halfway), so the outer ring is the largest, not the best (values and 95% CIs: the "
        "metrics table). An axis marked * averages the "
        "successful episodes only (the planned paths); unmarked path axes average all "
        "episodes because some experiment shown has no successful one. Seeds pooled per "
        f"experiment: {srcs}."
        + (f" Not evaluated or missing: {', '.join(missing)}." if missing else ""))
    return FigureOut(path, caption)


def _radar_axes(ev: list[ExperimentRuns]) -> tuple[list[str], list[str], dict]:
    """The radar's metrics, their labels and each experiment's seed-mean of each metric."""
    def mean(er, m):
        return stats.mean_ci(evals.values(er, m)).mean

    metrics, labels = [], []
    for base in RADAR_METRICS:
        for m, suffix in ((f"{base}_success", "*"), (base, "")):
            if base == "success" and suffix:
                continue
            if all(np.isfinite(mean(er, m)) for er in ev):
                metrics.append(m)
                labels.append(RADAR_LABELS[base] + suffix)
                break
    return metrics, labels, {er.name: {m: mean(er, m) for m in metrics} for er in ev}


def _radar_radius(v: float, lo: float, hi: float) -> float:
    """``v`` on an axis from ``lo`` (radius :data:`RADAR_FLOOR`) to ``hi`` (1); NaN -> 0."""
    if not np.isfinite(v):
        return 0.0
    if hi <= lo:  # every experiment shown has the same value
        return 0.5 * (1.0 + RADAR_FLOOR)
    return RADAR_FLOOR + (1.0 - RADAR_FLOOR) * (v - lo) / (hi - lo)
