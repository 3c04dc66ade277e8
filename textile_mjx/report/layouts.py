"""The layouts section of the report: policies trained on drawn cell layouts (experiments whose
env config sets ``layout_max_boxes``, e.g. ``layout_em_sac``, ``layout_em_ppo``) on their
held-out layouts, beside the planners on the same (spool, layout) queries, and Figure 18.

Inputs: the runs' ``eval.json`` (every episode with its layout, ``docs/notes/evaluation.md``)
and ``layout_baselines.json`` (``python -m textile_mjx baselines --experiment layout_em_sac
--policies RUN ... --out RUNS_DIR/layout_baselines.json``; :func:`textile_mjx.baselines.compare
.compare`'s schema, every query planned in its held-out layout). The table is
:func:`textile_mjx.report.baselines.comparison_markdown`'s; above it, each experiment against
the targets of a policy for unseen layouts:

- collision-free held-out success (an episode that reached B without any contact, JAX or
  native), mean over seeds, against :data:`TARGET_SUCCESS`;
- the native replay agreeing with the JAX verdict on every configuration (``eval.json``'s
  ``native.count`` = 0);
- the policy's time per query against RRT-Connect's on the same machine (the ratio, against
  :data:`TARGET_SPEEDUP`);
- the training's wall time (the last ``metrics.jsonl`` row's ``wall_s``: from the start of the
  run, compile included) against :data:`TARGET_TRAIN_S`.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
from matplotlib.figure import Figure

from textile_mjx.report import evals, stats
from textile_mjx.report.baselines import PLANNER_NAMES, comparison_markdown
from textile_mjx.report.baselines import load as load_baselines
from textile_mjx.report.figures import FigureOut, _save
from textile_mjx.report.runs import ExperimentRuns, RunFormatError
from textile_mjx.report.tables import display

__all__ = ["FILE", "TARGET_SPEEDUP", "TARGET_SUCCESS", "TARGET_TRAIN_S", "collision_free",
           "fig18_layouts", "layout_boxes", "layout_experiments", "layouts_markdown", "load"]

FILE = "layout_baselines.json"
#: collision-free held-out success over the unseen layouts, mean over seeds
TARGET_SUCCESS = 0.95
#: RRT-Connect's time per query over the policy's (batched), on the same machine
TARGET_SPEEDUP = 100.0
#: [s] training, compile included
TARGET_TRAIN_S = 600.0
#: the planners Figure 18 draws beside the policies, and each method's colour
_FIG_PLANNERS = ("rrt_connect", "trajopt")
_COLORS = ("tab:green", "tab:blue", "tab:purple", "tab:orange", "tab:brown", "k")


def load(path: Path) -> dict | None:
    """``layout_baselines.json`` at ``path`` (the baselines' schema), or None if there is none.

    Raises:
        RunFormatError: the file is malformed, or its queries were not planned in layouts.
    """
    data = load_baselines(path)
    if data is None:
        return None
    eps = [ep for rec in data["planners"].values() for ep in rec.get("episodes", [])]
    if eps and not all("layout" in ep for ep in eps):
        raise RunFormatError(f"{path}: its episodes have no layout (planned in the paper's cell: "
                             "python -m textile_mjx baselines --experiment layout_em_sac)")
    return data


def layout_experiments(groups: dict[str, ExperimentRuns]) -> tuple[str, ...]:
    """The experiments of ``groups`` whose runs train on drawn layouts, sorted."""
    def drawn(er: ExperimentRuns) -> bool:
        return any(int(r.spec.get("env_overrides", {}).get("layout_max_boxes", 0)) > 0
                   for r in er.used)

    return tuple(sorted(n for n, er in groups.items() if er is not None and drawn(er)))


def collision_free(episode: dict) -> bool:
    """An episode that reached B with no contact: neither the JAX verdict nor the native
    replay (when it ran) found one."""
    native = episode.get("native") or {}
    return (bool(episode.get("success")) and not bool(episode.get("collision"))
            and not bool(native.get("collision", False)))


def _per_seed(er: ExperimentRuns, fn) -> np.ndarray:
    return np.asarray([np.mean([fn(ep) for ep in seed["episodes"]])
                       for run in er.evaluated for seed in run.eval["seeds"]], float)


def _disagreements(er: ExperimentRuns) -> tuple[int, int, bool]:
    """(flagged episodes, replayed configurations, every run replayed natively)."""
    nat = [run.eval.get("native", {}) for run in er.evaluated]
    return (sum(int(n.get("count", 0)) for n in nat), sum(int(n.get("configs", 0)) for n in nat),
            all(n.get("checked", False) for n in nat))


def _train_seconds(er: ExperimentRuns) -> float:
    """The longest evaluated run's training wall time [s] (its last row's ``wall_s``)."""
    walls = [float(r.rows[-1].get("wall_s", math.nan)) for r in er.evaluated if r.rows]
    return max(walls, default=math.nan)


def _met(ok: bool) -> str:
    return "**met**" if ok else "**not met**"


def _target_lines(name: str, er: ExperimentRuns, data: dict | None) -> list[str]:
    free = stats.mean_ci(_per_seed(er, collision_free))
    flagged, configs, replayed = _disagreements(er)
    n_eps = sum(len(seed["episodes"]) for run in er.evaluated for seed in run.eval["seeds"])
    seeds = f"{free.n} seed{'' if free.n == 1 else 's'}"
    out = [f"- **{display(name)}** ({seeds}, {n_eps // max(free.n, 1)} held-out layouts "
           f"each): collision-free success {free.fmt(3)}, target >= {TARGET_SUCCESS:.2f}: "
           f"{_met(free.mean >= TARGET_SUCCESS)}."]
    if replayed:
        out.append(f"  Native replay: {configs:,} configurations, {flagged} episode(s) where it "
                   f"disagrees with the JAX verdict or clearance: {_met(flagged == 0)}.")
    else:
        out.append("  Native replay: not run for every seed (target not checked).")
    t = (data or {}).get("policies", {}).get(name)
    rrt = (data or {}).get("planners", {}).get("rrt_connect")
    if t is not None and rrt is not None and t["seconds_per_query"] > 0:
        ratio = rrt["seconds_per_query"] / t["seconds_per_query"]
        out.append(f"  Time per query {1e3 * t['seconds_per_query']:.3g} ms against "
                   f"RRT-Connect's {1e3 * rrt['seconds_per_query']:.3g} ms: {ratio:,.0f}x, "
                   f"target >= {TARGET_SPEEDUP:.0f}x: {_met(ratio >= TARGET_SPEEDUP)}.")
    else:
        out.append("  Time per query against RRT-Connect's: not measured (no "
                   f"{FILE} timing this policy).")
    wall = _train_seconds(er)
    if math.isfinite(wall):
        out.append(f"  Training {wall:,.0f} s wall time from the start of the run (compile "
                   f"included) to {er.env_steps:,} env steps per seed, target <= "
                   f"{TARGET_TRAIN_S:.0f} s: {_met(wall <= TARGET_TRAIN_S)} (on the machine "
                   "the run trained on).")
    return out


def layouts_markdown(groups: dict[str, ExperimentRuns], data: dict | None) -> str | None:
    """The section: the targets per layout experiment, then the comparison with the planners
    (when ``data``); None when no layout experiment is evaluated."""
    names = tuple(n for n in layout_experiments(groups) if groups[n].evaluated)
    if not names:
        return None
    lines = ["Policies trained on drawn layouts, judged on held-out layouts no training episode "
             "drew (the paper's cell is episode 0). Collision-free success: the episode reached "
             "B and neither the JAX verdict nor the native replay found a contact; mean ± 95% CI "
             "across seeds.", ""]
    for name in names:
        lines += _target_lines(name, groups[name], data)
    lines.append("")
    if data is None:
        lines.append(f"*No {FILE} in the runs directory (python -m textile_mjx baselines "
                     f"--experiment {names[0]} --policies RUN ... --out RUNS_DIR/{FILE}).*")
    else:
        lines.append(comparison_markdown(data, groups, names, "(spool, layout) pairs"))
    return "\n".join(lines) + "\n"


def layout_boxes(episode: dict) -> list:
    """The active boxes of an episode's layout as :class:`textile_mjx.report.paths.Box`."""
    from textile_mjx.report.paths import Box

    lay = episode.get("layout")
    if lay is None:
        return []
    try:
        center, half = np.asarray(lay["center"], float), np.asarray(lay["half"], float)
        yaw, active = np.asarray(lay["yaw"], float), np.asarray(lay["active"], bool)
    except KeyError as err:
        raise RunFormatError(f"an episode's layout lacks {err}") from err
    out = []
    for k in np.flatnonzero(active):
        c, s = math.cos(yaw[k]), math.sin(yaw[k])
        rot = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
        out.append(Box(f"box {k}", center[k], half[k], rot, "tab:red"))
    return out


def _outcome(ep: dict) -> str:
    if collision_free(ep):
        return "success"
    return "collision" if ep.get("collision") else "no success"


def _methods(groups: dict[str, ExperimentRuns], data: dict | None) -> dict[str, list[dict]]:
    """Figure 18's paths: ``{label: episodes}`` of each layout experiment's best seed, then of
    the planners of :data:`_FIG_PLANNERS` in ``data``."""
    methods: dict[str, list[dict]] = {}
    for name in layout_experiments(groups):
        best = evals._best_seed(groups[name]) if groups[name].evaluated else None
        if best is not None:
            methods[f"{display(name)} (seed {best[1]['seed_index']})"] = best[1]["episodes"]
    for name in _FIG_PLANNERS:
        rec = (data or {}).get("planners", {}).get(name)
        if rec is not None and rec.get("episodes"):
            methods[PLANNER_NAMES.get(name, name)] = rec["episodes"]
    return methods


def _panel(ax, e: int, boxes: list, n_fixed: int, first: dict, methods: dict, lo, hi) -> None:
    """One panel of Figure 18: episode ``e``'s boxes, spool, target and every method's path."""
    from mpl_toolkits.mplot3d.art3d import Poly3DCollection

    from textile_mjx.report.paths import _box_faces, _draw_spool, frame_axes

    for b in boxes:
        ax.add_collection3d(Poly3DCollection(_box_faces(b, lo, hi), facecolor=b.color,
                                             alpha=0.25, edgecolor="0.3", lw=0.3))
    spool, target = evals.spool_of(first), evals.target_of(first)
    if spool is not None:
        _draw_spool(ax, spool)
    if target is not None:
        ax.scatter(*target, color="k", marker="x", s=40)
    for (label, eps), color in zip(methods.items(), _COLORS, strict=False):
        tcp = evals.tcp_path(eps[e]) if e < len(eps) else None
        if tcp is not None:
            ax.plot(*tcp.T, color=color, lw=1.8, label=f"{label}: {_outcome(eps[e])}")
            ax.scatter(*tcp[-1], color=color, s=16)
    ax.set_title(f"held-out episode {e}: {'the paper’s cell' if e == 0 else 'a new layout'}"
                 f", {len(boxes) - n_fixed} boxes", fontsize=10)
    frame_axes(ax, lo, hi)
    ax.legend(fontsize=6.5, loc="upper left")


def fig18_layouts(groups: dict[str, ExperimentRuns], data: dict | None, out: Path,
                  episodes: tuple[int, ...] = (0, 1, 2, 3, 4, 5), cell=None) -> FigureOut | None:
    """Figure 18: one panel per held-out episode of ``episodes``, its layout's boxes, the
    gantry and the table, and the TCP path of each layout experiment's best seed and of
    RRT-Connect and trajectory optimisation on the same query."""
    from textile_mjx import scene
    from textile_mjx.report.paths import _box_faces, scene_boxes

    methods = _methods(groups, data)
    if not methods:
        return None
    first = next(iter(methods.values()))
    shown = [e for e in episodes if e < len(first) and "layout" in first[e]]
    if not shown:
        return None
    cell = cell if cell is not None else scene.load_scene()
    fixed = [b for b in scene_boxes(cell) if not b.name.startswith("obstacle_")]
    pts = [evals.tcp_path(eps[e]) for eps in methods.values() for e in shown if e < len(eps)]
    pts += [np.vstack(_box_faces(b)) for e in shown for b in fixed + layout_boxes(first[e])]
    pts = np.vstack([p for p in pts if p is not None])
    lo, hi = pts.min(0), pts.max(0)
    lo[2] = max(lo[2], float(cell.task.B[2]) - 0.45)
    cols = 3
    rows = -(-len(shown) // cols)
    fig = Figure(figsize=(5.2 * cols, 4.8 * rows), layout="constrained")
    for i, e in enumerate(shown):
        ax = fig.add_subplot(rows, cols, i + 1, projection="3d")
        _panel(ax, e, fixed + layout_boxes(first[e]), len(fixed), first[e], methods, lo, hi)
    fig.suptitle("Held-out layouts: the policies trained on drawn layouts and the planners")
    path = _save(fig, out / "fig18_layouts.png")
    caption = ("Figure 18 (beyond the paper). TCP paths on held-out (spool, layout) queries "
               f"{', '.join(map(str, shown))} (episode 0: the paper's cell), each among its "
               "own table boxes (red), the gantry's beams and the table top; every method "
               "plans the same start and target B (x). Policies: each layout experiment's seed "
               "of highest held-out success; planners: the query planned in the same layout "
               "(layout_baselines.json). A path that collides stops where the arm first "
               "touches an obstacle; success here is collision-free success.")
    return FigureOut(path, caption)
