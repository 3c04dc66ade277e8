"""The baselines in the report: one comparison table and one paths figure.

Input: ``baselines.json`` of :func:`textile_mjx.baselines.compare.compare` (``python -m
textile_mjx baselines --out RUNS_DIR/baselines.json``), scored on the first ``episodes`` spool
positions of the same held-out set as the policies. The table puts each planner (one row, the
means over its episodes, with the Wilson 95% interval of its success rate) beside each
evaluated experiment (mean +- 95% CI across seeds, as in ``metrics.md``); metrics over the
successful episodes only carry the ``_success`` suffix. Under the table, one line per policy
names every column where some planner does better than the policy's seed mean, and the training
the policy needed before its first query (a planner needs none). The figure draws the TCP path
of one held-out episode (the first) for every planner and for EM-SAC's best seed.
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
from matplotlib.figure import Figure

from textile_mjx.evaluate.metrics import wilson
from textile_mjx.report import evals, stats
from textile_mjx.report.figures import FigureOut, _save
from textile_mjx.report.runs import RunFormatError
from textile_mjx.report.tables import display

__all__ = ["BETTER", "COLUMNS", "FILE", "PLANNER_NAMES", "comparison_markdown",
           "fig15_baseline_paths", "load", "where_policies_lose"]

FILE = "baselines.json"
PLANNER_NAMES = {"straight_line": "straight-line IK", "via_point": "via-point route",
                 "trajopt": "trajectory optimisation on F(X)", "rrt_connect": "RRT-Connect (OMPL)"}
#: (metric, header, digits); per planner / experiment
COLUMNS = (
    ("success", "success", 3),
    ("collision", "collision", 3),
    ("native_collision", "native collision", 3),
    ("min_clearance_obstacles_success", "min clearance to obstacles [m]", 3),
    ("path_length_success", "TCP path length [m]", 3),
    ("f1_success", "motion time f1 [s]", 3),
    ("f2_success", "energy f2 [rad]", 3),
    ("f4_success", "smoothness f4 [m²]", 3),
)
#: +1 where a higher value is better, -1 where a lower one is; one entry per column
BETTER = {"success": 1, "collision": -1, "native_collision": -1,
          "min_clearance_obstacles_success": 1, "path_length_success": -1, "f1_success": -1,
          "f2_success": -1, "f4_success": -1}
#: the policies' rows, in this order where evaluated: the twelve experiments of segment 1, the EM
#: versions first, then EA, then the base ones
EXPERIMENTS = ("em_sac", "em_ppo", "em_ddpg", "em_td3", "ea_sac", "ea_ppo", "ea_ddpg", "ea_td3",
               "sac", "ppo", "ddpg", "td3")


def load(path: Path) -> dict | None:
    """``baselines.json`` at ``path``, or None if there is none."""
    if not path.exists():
        return None
    try:
        data = json.loads(path.read_text())
        data["planners"]  # noqa: B018  (the one key every use needs)
    except (json.JSONDecodeError, KeyError, TypeError) as err:
        raise RunFormatError(f"{path} is not a baselines file: {err}") from err
    return data


def _fmt(value, digits: int) -> str:
    if value is None or (isinstance(value, float) and not math.isfinite(value)):
        return "-"
    return f"{value:.{digits}g}"


def comparison_markdown(data: dict, groups: dict, experiments: tuple[str, ...] = EXPERIMENTS,
                        queries: str = "spool positions") -> str:
    """The comparison table (planners, then the evaluated ``experiments``) with its notes;
    ``queries`` names what the held-out episodes draw (in the notes)."""
    head = ["method", *(h for _, h, _ in COLUMNS), "time per query [ms]"]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    n = int(data["episodes"])
    for name, rec in data["planners"].items():
        m = rec["metrics"]
        k = round(m["success"] * n)
        lo, hi = wilson(k, n)
        cells = [f"{m['success']:.3g} [{lo:.2f}, {hi:.2f}]"]
        cells += [_fmt(m.get(key), d) for key, _, d in COLUMNS[1:]]
        cells.append(f"{1e3 * rec['seconds_per_query']:.3g}")
        lines.append(f"| {PLANNER_NAMES.get(name, name)} | " + " | ".join(cells) + " |")
    timing = data.get("policies", {})
    for name in experiments:
        er = groups.get(name)
        if er is None or not er.evaluated:
            continue
        cells = [stats.mean_ci(evals.values(er, key)).fmt(d) for key, _, d in COLUMNS]
        t = timing.get(name)
        cells.append("-" if t is None else f"{1e3 * t['seconds_per_query']:.3g}")
        lines.append(f"| {display(name)} (policy) | " + " | ".join(cells) + " |")
    machine = data.get("machine", {})
    notes = [
        "",
        f"Planners: the first {n} held-out {queries}, one episode each (success with its "
        "Wilson 95% interval); policies: their own held-out evaluation (mean ± 95% CI across "
        "seeds, n = seeds). Every path, planned or learnt, is scored by the same metrics and "
        "replayed in native MuJoCo; columns after the collision rates are means over the "
        "successful episodes. Time per query: wall time from the query to the joint path, "
        "compile excluded; batched methods divide the batch's time by its size (policies: one "
        f"deterministic rollout of a seed's policy). Measured on {machine.get('processor', '?')} "
        f"({', '.join(machine.get('devices', []))}), jax {machine.get('jax', '?')}, "
        f"{data.get('created', '?')}" + (f"; {data['beside']}." if data.get("beside") else "."),
    ]
    for name, rec in data["planners"].items():
        nat = rec.get("native", {})
        if nat.get("checked") and nat.get("count"):
            notes.append(f"- {PLANNER_NAMES.get(name, name)}: {nat['count']} episode(s) where the "
                         "native replay disagrees with the JAX verdict or clearance.")
    losses = where_policies_lose(data, groups, experiments)
    if losses:
        notes += ["", "Where the policies lose: every column where a planner does better than "
                  "the policy's mean over seeds (a planner's success rate is named where it is "
                  "below the policy's, as its other columns are means over fewer episodes), and "
                  "the training a policy needs before its first query; no planner needs any.",
                  "", *losses]
    return "\n".join(lines + notes) + "\n"


def _named(label: str, text: str, rec: dict, pol_success: float) -> str:
    """``"label text"``, with the planner's success rate where it is below the policy's."""
    s = rec["metrics"].get("success", 0.0)
    return f"{label} {text}" + (f" (success {s:.2g})" if s < pol_success else "")


def _training(er) -> str:
    """The training an experiment's evaluated runs took: env steps over all seeds, wall time
    from their ``metrics.jsonl``."""
    runs = er.evaluated
    steps = sum(r.seeds * r.env_steps for r in runs)
    wall = sum(float(r.rows[-1].get("wall_s", math.nan)) for r in runs if r.rows)
    seeds = sum(r.seeds for r in runs)
    return (f"it trained for {steps:,} env steps ({seeds} seeds"
            + (f", {wall:,.0f} s wall time" if math.isfinite(wall) and wall > 0 else "")
            + ") before its first query")


def where_policies_lose(data: dict, groups: dict,
                        experiments: tuple[str, ...] = EXPERIMENTS) -> list[str]:
    """One markdown bullet per evaluated policy of ``experiments``: the columns where a planner
    beats it, and the training it took (:func:`_training`)."""
    heads = {key: (head, d) for key, head, d in COLUMNS}
    planners = {PLANNER_NAMES.get(name, name): rec for name, rec in data["planners"].items()}
    timing = data.get("policies", {})
    out = []
    for name in experiments:
        er = groups.get(name)
        if er is None or not er.evaluated:
            continue
        pol_success = stats.mean_ci(evals.values(er, "success")).mean
        parts = []
        for key, sign in BETTER.items():
            pol = stats.mean_ci(evals.values(er, key))
            if pol.n == 0 or not math.isfinite(pol.mean):
                continue
            head, d = heads[key]
            floor = -math.inf if key == "success" else pol_success  # no note on success itself
            better = [_named(label, _fmt(v, d), rec, floor) for label, rec in planners.items()
                      if (v := rec["metrics"].get(key)) is not None and math.isfinite(v)
                      and sign * (v - pol.mean) > 0]
            if better:
                parts.append(f"{head}, {_fmt(pol.mean, d)}: " + ", ".join(better))
        t = timing.get(name)
        if t is not None:
            faster = [_named(label, f"{1e3 * rec['seconds_per_query']:.3g}", rec, pol_success)
                      for label, rec in planners.items()
                      if rec["seconds_per_query"] < t["seconds_per_query"]]
            if faster:
                parts.append(f"time per query [ms], {1e3 * t['seconds_per_query']:.3g}: "
                             + ", ".join(faster))
        lost = "; ".join(parts) if parts else "no planner does better on any column"
        out.append(f"- **{display(name)}** (policy): {lost}; {_training(er)}.")
    return out


def fig15_baseline_paths(data: dict, groups: dict, out: Path, cell=None,
                         episode: int = 0) -> FigureOut | None:
    """TCP paths of held-out episode ``episode`` for every planner and EM-SAC's best seed."""
    from mpl_toolkits.mplot3d.art3d import Poly3DCollection

    from textile_mjx import scene
    from textile_mjx.report.paths import _box_faces, _draw_spool, frame_axes, scene_boxes

    paths = {}
    for name, rec in data["planners"].items():
        eps = rec.get("episodes", [])
        if len(eps) > episode and evals.tcp_path(eps[episode]) is not None:
            paths[PLANNER_NAMES.get(name, name)] = eps[episode]
    best = evals._best_seed(groups["em_sac"]) if groups.get("em_sac") is not None else None
    if best is not None and len(best[1]["episodes"]) > episode:
        paths[f"EM-SAC (policy, seed {best[1]['seed_index']})"] = best[1]["episodes"][episode]
    if not paths:
        return None
    cell = cell if cell is not None else scene.load_scene()
    boxes = scene_boxes(cell)
    first = next(iter(paths.values()))
    target, spool = evals.target_of(first), evals.spool_of(first)
    pts = np.vstack([evals.tcp_path(ep) for ep in paths.values()])
    box_pts = np.vstack([np.vstack(_box_faces(b)) for b in boxes])
    lo, hi = np.minimum(pts.min(0), box_pts.min(0)), np.maximum(pts.max(0), box_pts.max(0))
    lo[2] = max(lo[2], float(cell.task.B[2]) - 0.45)
    fig = Figure(figsize=(11, 8.5), layout="constrained")
    ax = fig.add_subplot(projection="3d")
    for b in boxes:
        ax.add_collection3d(Poly3DCollection(_box_faces(b, lo, hi), facecolor=b.color, alpha=0.2,
                                             edgecolor="0.3", lw=0.3))
    if spool is not None:
        _draw_spool(ax, spool)
    colors = ("tab:red", "tab:orange", "tab:blue", "tab:green", "k")
    for (label, ep), color in zip(paths.items(), colors, strict=False):
        tcp = evals.tcp_path(ep)
        outcome = "success" if ep.get("success") else (
            "collision" if ep.get("collision") else "no success")
        ax.plot(*tcp.T, color=color, lw=2, label=f"{label}: {outcome}, {len(tcp) - 1} steps")
        ax.scatter(*tcp[-1], color=color, s=25)
    if target is not None:
        ax.scatter(*target, color="k", marker="x", s=60, label="B (target)")
    frame_axes(ax, lo, hi)
    ax.legend(fontsize=8, loc="upper left")
    with_policy = any(label.startswith("EM-SAC") for label in paths)
    fig.suptitle(f"Baselines{' and EM-SAC' if with_policy else ''} on held-out episode {episode}")
    path = _save(fig, out / "fig15_baseline_paths.png")
    caption = (f"TCP paths of held-out episode {episode} (the same start and B for every method) "
               "among the cell's boxes; a dot marks where each path ends. A path that collides "
               "stops where the arm (any link or the gripper, not only the TCP) first touches "
               "an obstacle.")
    return FigureOut(path, caption)
