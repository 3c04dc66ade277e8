"""The report's path figures: the 3-D TCP paths among the obstacles (paper Fig. 13) and the
joint angles along them (Fig. 14), one held-out episode per algorithm. Same conventions as
:mod:`textile_mjx.report.figures` (Agg canvas, a :class:`FigureOut` with its caption, or None
where no run can feed the figure).
"""

from __future__ import annotations

from pathlib import Path
from typing import NamedTuple

import numpy as np
from matplotlib.figure import Figure

from textile_mjx.report import evals
from textile_mjx.report.figures import VARIANTS, FigureOut, Groups, _save, note, source_line
from textile_mjx.report.tables import display

__all__ = ["PATH_EXPERIMENTS", "Box", "fig13_paths", "fig14_joint_angles", "frame_axes",
           "scene_boxes"]

#: Figures 13 and 14 compare these, in the paper's order.
PATH_EXPERIMENTS = ("em_sac", "sac", "ddpg", "em_ddpg")


class Box(NamedTuple):
    name: str
    center: np.ndarray  # (3,)
    half: np.ndarray  # (3,)
    rot: np.ndarray  # (3, 3) world from box
    color: str


def scene_boxes(cell) -> list[Box]:
    """The beams, the table top and the obstacles of the cell as world-frame boxes."""
    import mujoco

    data = cell.make_data()
    ids = cell.ids
    groups = ((ids.beam_geoms, "0.45"), (ids.obstacle_geoms, "tab:red"),
              ([g for g in ids.table_geoms if cell.model.geom(g).name == "table_top"], "peru"))
    out = []
    for geoms, color in groups:
        for g in geoms:
            if cell.model.geom_type[g] != mujoco.mjtGeom.mjGEOM_BOX:
                continue
            out.append(Box(cell.model.geom(g).name, data.geom_xpos[g].copy(),
                           cell.model.geom_size[g].copy(),
                           data.geom_xmat[g].reshape(3, 3).copy(), color))
    return out


_FACES = ((0, 1, 3, 2), (4, 5, 7, 6), (0, 1, 5, 4), (2, 3, 7, 6), (0, 2, 6, 4), (1, 3, 7, 5))


def _box_faces(box: Box, lo=None, hi=None) -> list[np.ndarray]:
    """The 6 faces of ``box``, its corners clamped to ``[lo, hi]`` (exact for axis-aligned
    boxes, which the cell's are: matplotlib's 3-D axes do not clip)."""
    corners = np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)])
    pts = box.center + (corners * box.half) @ box.rot.T
    if lo is not None:
        pts = np.clip(pts, lo, hi)
    return [pts[list(f)] for f in _FACES]


def _draw_spool(ax, bottom: np.ndarray, radius: float = 0.11, height: float = 0.28) -> None:
    th = np.linspace(0, 2 * np.pi, 40)
    z = np.array([0.0, height])
    T, Z = np.meshgrid(th, z)
    ax.plot_surface(bottom[0] + radius * np.cos(T), bottom[1] + radius * np.sin(T),
                    bottom[2] + Z, color="gold", alpha=0.35, lw=0)


def frame_axes(ax, lo: np.ndarray, hi: np.ndarray) -> None:
    """The 3-D path figures' axes: the box ``lo``..``hi`` [m] to scale, one viewpoint."""
    ax.set_xlim(lo[0], hi[0])
    ax.set_ylim(lo[1], hi[1])
    ax.set_zlim(lo[2], hi[2])
    ax.set_box_aspect(hi - lo)
    ax.view_init(elev=28, azim=-130)
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    ax.set_zlabel("z [m]")


def fig13_paths(groups: Groups, out: Path, cell=None) -> FigureOut | None:
    """Figure 13: 3-D TCP paths of EM-SAC, SAC, DDPG and EM-DDPG among the obstacles."""
    from mpl_toolkits.mplot3d.art3d import Poly3DCollection

    from textile_mjx import scene

    picks = evals.pick_episodes(groups, PATH_EXPERIMENTS)
    picks = {n: p for n, p in picks.items() if evals.tcp_path(p.episode) is not None}
    if not picks:
        return None
    cell = cell if cell is not None else scene.load_scene()
    boxes = scene_boxes(cell)
    fig = Figure(figsize=(13, 11), layout="constrained")
    pts_all = [evals.tcp_path(p.episode) for p in picks.values()]
    box_pts = np.vstack([np.vstack(_box_faces(b)) for b in boxes])
    lo = np.minimum(np.min(np.vstack(pts_all), 0), np.min(box_pts, 0))
    hi = np.maximum(np.max(np.vstack(pts_all), 0), np.max(box_pts, 0))
    lo[2] = max(lo[2], float(cell.task.B[2]) - 0.45)
    for i, name in enumerate(PATH_EXPERIMENTS):
        ax = fig.add_subplot(2, 2, i + 1, projection="3d")
        ax.set_title(f"({'abcd'[i]}) {display(name)}")
        for b in boxes:
            ax.add_collection3d(Poly3DCollection(_box_faces(b, lo, hi), facecolor=b.color,
                                                 alpha=0.25, edgecolor="0.3", lw=0.3))
        p = picks.get(name)
        if p is None:
            ax.text2D(0.5, 0.5, "no evaluated runs", transform=ax.transAxes, ha="center",
                      color="0.4")
        else:
            tcp = evals.tcp_path(p.episode)
            target = evals.target_of(p.episode)
            spool = evals.spool_of(p.episode)
            if spool is None and target is not None:
                spool = target - cell.task.spool_to_B
            if spool is not None:
                _draw_spool(ax, spool)
            if target is not None:
                ax.scatter(*target, color="k", marker="x", s=50, label="B (target)")
            ax.plot(*tcp.T, color=VARIANTS["em_" if name.startswith("em_") else ""][1], lw=2,
                    label="TCP path")
            ax.scatter(*tcp[0], color="tab:green", s=30, label="start (A)")
            ax.scatter(*tcp[-1], color="tab:purple", s=30, label="end")
            outcome = "success" if p.success else "no success"
            ax.text2D(0.02, 0.02, f"seed {p.seed_index}, episode {p.episode_index}: "
                      f"{outcome}, {len(tcp) - 1} steps", transform=ax.transAxes, fontsize=8)
            ax.legend(fontsize=7, loc="upper left")
        frame_axes(ax, lo, hi)
    fig.suptitle("Final paths among the obstacles (cf. paper Fig. 13)")
    path = _save(fig, out / "fig13_paths.png")
    caption = _path_caption(groups, picks, "TCP path of one held-out episode per algorithm "
                            "among the cross beam, the table top and the obstacles (boxes from "
                            "the cell's MJCF); the spool stands under its target B.")
    return FigureOut(path, caption)


def _path_caption(groups: Groups, picks: dict, lead: str) -> str:
    chosen = "; ".join(f"{display(n)}: run {p.run}, seed {p.seed_index}, episode "
                       f"{p.episode_index} ({'success' if p.success else 'no success'})"
                       for n, p in picks.items())
    srcs = "; ".join(source_line(groups[n], len(evals.values(groups[n], "success")))
                     for n in picks)
    missing = [display(n) for n in PATH_EXPERIMENTS if n not in picks]
    return (f"{lead} Per algorithm, the seed with the highest held-out success rate; the "
            "episode is the first held-out spool position all shown seeds succeeded on (else "
            f"each one's first success). Shown: {chosen}. Evaluated: {srcs}."
            + (f" Not evaluated or missing: {', '.join(missing)}." if missing else ""))


def fig14_joint_angles(groups: Groups, out: Path) -> FigureOut | None:
    """Figure 14: joint angles along the Figure 13 episodes."""
    picks = evals.pick_episodes(groups, PATH_EXPERIMENTS)
    if not picks:
        return None
    fig = Figure(figsize=(13, 8), layout="constrained")
    axes = fig.subplots(2, 2, squeeze=False).ravel()
    colors = ("tab:blue", "tab:orange", "tab:green", "tab:red", "tab:purple", "tab:brown")
    for i, name in enumerate(PATH_EXPERIMENTS):
        ax = axes[i]
        ax.set_title(f"({'abcd'[i]}) {display(name)}")
        p = picks.get(name)
        if p is None:
            note(ax, "no evaluated runs")
            ax.set_xticks([])
            ax.set_yticks([])
            continue
        q = np.rad2deg(evals.joint_path(p.episode))
        for j in range(q.shape[1]):
            ax.plot(np.arange(q.shape[0]), q[:, j], color=colors[j], lw=1.5, label=f"J{j + 1}")
        jit = evals.joint_jitter(np.deg2rad(q))
        ax.text(0.01, 0.02, f"seed {p.seed_index}, episode {p.episode_index}; joint jitter "
                f"{jit:.2g} rad", transform=ax.transAxes, fontsize=8)
        ax.set_xlabel("step")
        ax.set_ylabel("joint angle [deg]")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8, ncol=3, loc="best")
    fig.suptitle("Joint angles along the final paths (cf. paper Fig. 14)")
    path = _save(fig, out / "fig14_joint_angles.png")
    caption = _path_caption(groups, picks, "Joint angles J1-J6 along the episodes of Figure 13; "
                            "joint jitter = mean |second difference| of the joint path.")
    return FigureOut(path, caption)
