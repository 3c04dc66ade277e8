"""The cycle section of the report: ``cycle.json`` (``python -m textile_mjx cycle``) as a table
of the five stages and Figure 17 (the TCP's whole cycle among the obstacles)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
from matplotlib.figure import Figure

from textile_mjx.report.figures import FigureOut, _save
from textile_mjx.report.runs import load_result
from textile_mjx.report.tables import display

__all__ = ["FILE", "cycle_markdown", "fig17_cycle", "load"]

FILE = "cycle.json"
_LABELS = {"segment_1": "segment 1 (A -> B)", "grasp": "grasp (down, attach, lift)",
           "segment_2": "segment 2 (B -> C, spool held)",
           "place": "place (down, release, up)", "segment_3": "segment 3 (C -> A)"}
_COLORS = {"segment_1": "tab:blue", "grasp": "k", "segment_2": "tab:orange", "place": "k",
           "segment_3": "tab:green"}


def load(path: Path) -> dict | None:
    """``cycle.json`` or None when there is none; a named error when it is malformed."""
    return load_result(path, "cycle",
                       lambda d: d["schema"] == 1 and set(_LABELS) <= set(d["stages"]))


def cycle_markdown(data: dict) -> str:
    """The stages' table: reached, passed [Wilson 95%], clearance, steps, path, f1..f4; with
    several seeds (``seeds``) a second table, a line per seed."""
    from textile_mjx.evaluate.metrics import wilson

    n = data["episodes"]
    names = ", ".join(display(p) for p in data.get("policies", []))
    complete = round(data["cycle_success"] * n)
    lo, hi = wilson(complete, n)
    time_s = data.get("cycle_time_s")
    lines = [f"{n} cycles on held-out (B in Region 1, C in Region 2) pairs, policies {names} "
             f"(seed {data.get('seed_index', 0)}). Complete cycles: **{complete}/{n}** "
             f"({data['cycle_success']:.2f} [{lo:.2f}, {hi:.2f}])"
             + (f", {time_s:.1f} s each (every env step and move step is one control period)"
                if time_s else "") + f"; the spool's largest jump at the grasp: "
             f"{data['grasp_offset'] * 1000:.3f} mm. A stage's pass rate counts the cycles "
             "that reached it; clearance is the least over those cycles; steps, path length "
             "and f1..f4 average the cycles that passed.", "",
             "| stage | reached | passed [95% CI] | min clearance [mm] | steps | path [m] "
             "| f1 time [s] | f2 energy [rad] | f3 safety | f4 smooth [m^2] |",
             "|---|---|---|---|---|---|---|---|---|---|"]
    for name, label in _LABELS.items():
        s = data["stages"][name]
        k = round(s["reached"] * n)
        plo, phi = wilson(round(s["passed"] * k), k) if k else (0.0, 0.0)
        d = "-" if s["d_min"] is None else f"{1000 * s['d_min']:.1f}"
        f = s.get("f") or [None] * 4
        cells = ["-" if v is None else f"{v:.3g}" for v in
                 (s.get("steps"), s.get("path_length"), *f)]
        lines.append(f"| {label} | {k}/{n} | {s['passed']:.2f} [{plo:.2f}, {phi:.2f}] | {d} | "
                     + " | ".join(cells) + " |")
    seeds = data.get("seeds") or []
    if len(seeds) > 1:
        lines += ["", f"Every seed on the same {n} pairs (seed i of each segment's run; the "
                  f"table above and Figure 17 are seed {data.get('seed_index', 0)}'s):", "",
                  "| seed | complete cycles [95% CI] | cycle time [s] | "
                  + " | ".join(f"{name.replace('_', ' ')} passed, min clearance [mm]"
                               for name in _LABELS)
                  + " |", "|---|---|---|" + "---|" * len(_LABELS)]
        for r in seeds:
            k = round(r["cycle_success"] * n)
            lo, hi = wilson(k, n)
            t = "-" if r["cycle_time_s"] is None else f"{r['cycle_time_s']:.1f}"
            cells = []
            for name in _LABELS:
                st = r["stages"][name]
                d = "-" if st["d_min"] is None else f"{1000 * st['d_min']:.1f}"
                cells.append(f"{st['passed']:.2f}, {d}")
            lines.append(f"| {r['seed_index']} | {k}/{n} [{lo:.2f}, {hi:.2f}] | {t} | "
                         + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def fig17_cycle(data: dict, out: Path, cell=None) -> FigureOut | None:
    """Figure 17: top and side views of the TCP over whole cycles, coloured by stage."""
    from matplotlib.patches import Rectangle

    from textile_mjx import scene
    from textile_mjx.report.paths import scene_boxes

    if not data.get("paths"):
        return None
    cell = cell if cell is not None else scene.load_scene()
    boxes = scene_boxes(cell)
    platform = cell.model.geom("platform").id
    d0 = cell.make_data()
    fig = Figure(figsize=(12, 5.2), layout="constrained")
    top, side = fig.subplots(1, 2)
    for ax, (i, j) in ((top, (1, 0)), (side, (1, 2))):
        for b in boxes + [type(boxes[0])("platform", d0.geom_xpos[platform],
                                          cell.model.geom_size[platform], np.eye(3), "tab:olive")]:
            ax.add_patch(Rectangle((b.center[i] - b.half[i], b.center[j] - b.half[j]),
                                   2 * b.half[i], 2 * b.half[j], color=b.color, alpha=0.3,
                                   lw=0))
        for k, path in enumerate(data["paths"]):
            for name, pts in path.items():
                pts = np.asarray(pts)
                if len(pts):
                    ax.plot(pts[:, i], pts[:, j], color=_COLORS[name], lw=1.4,
                            label=_LABELS[name] if k == 0 and name.startswith("seg") else None)
        ax.scatter(cell.task.A[i], cell.task.A[j], color="k", zorder=5)
        ax.annotate("A", (cell.task.A[i], cell.task.A[j]), xytext=(4, 4),
                    textcoords="offset points")
        kept = len(data["paths"])
        for name, m in (("B", "x"), ("C", "+")):
            pts = np.asarray(data[name])[:kept]
            ax.scatter(pts[:, i], pts[:, j], color="k", marker=m, zorder=5,
                       label=f"{name} (held-out)" if ax is top else None)
        ax.set_aspect("equal")
    top.set(xlabel="y [m]", ylabel="x [m]", title="top view")
    side.set(xlabel="y [m]", ylabel="z [m]", title="side view (looking along -x)")
    top.legend(fontsize=8, loc="lower right")
    fig.suptitle("The whole yarn cycle: A -> B, grasp, B -> C with the spool, place, C -> A")
    path = _save(fig, out / "fig17_cycle.png")
    caption = (f"Figure 17 (beyond the paper). The TCP over the first {len(data['paths'])} "
               "held-out cycles (segments coloured; the scripted grasp and placing in black), "
               "with the beams, obstacles, table top and platform as shaded boxes. "
               + cycle_markdown(data).splitlines()[0])
    return FigureOut(path, caption)
