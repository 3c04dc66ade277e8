"""Trajectory export: a joint path time-parameterised within Table 2's joint speed limits.

Each segment of a path ``q (n, 6)`` [rad] lasts ``max_j |dq_j| / (speed_fraction * vmax_j)``, so
no joint exceeds its limit (no acceleration limit is added). :func:`export_trajectory` writes
it as CSV (``t, q1..q6``) and JSON (units, the MJCF's joint names, the limits used) for a robot
controller; :func:`export_run` does so for the episodes of a run's ``eval.json``
(:func:`textile_mjx.evaluate.evaluate_run`).

Segments without motion are dropped so time strictly increases. The velocity is piecewise
constant and jumps at the waypoints, so a controller replays it with its own blending (or the
path is re-timed with acceleration limits before it runs on a real arm). Files: CSV (header ``t,
q1..q6``; s, rad; 17 significant digits, so reading back gives the same float64 numbers) and
JSON (units, joint names from the MJCF, the limits used, the samples and the episode's metadata).
"""

from __future__ import annotations

import json
from collections.abc import Sequence
from pathlib import Path
from typing import NamedTuple

import numpy as np

from textile_mjx import scene
from textile_mjx.evaluate import EVAL_FILE, EvaluationInputError, RunNotFoundError, runner
from textile_mjx.scene import Scene

__all__ = ["Trajectory", "export_run", "export_trajectory", "read_trajectory_csv",
           "time_parameterize"]

class Trajectory(NamedTuple):
    """A time-parameterised joint path and the files it was written to."""

    t: np.ndarray  # (m,) time stamps [s], t[0] = 0, strictly increasing
    q: np.ndarray  # (m, 6) joint angles [rad]
    csv: Path | None
    json: Path | None


def time_parameterize(q_path, vmax, speed_fraction: float = 1.0) -> tuple[np.ndarray, np.ndarray]:
    """Time stamps of a joint path at the joint speed limits (no acceleration limits).

    Segment ``k`` lasts ``max_j |q_{k+1,j} - q_{k,j}| / (speed_fraction * vmax_j)``: the joint
    that needs longest runs at its limit, every other joint slower. Segments without motion
    are dropped (their end point repeats the start), so the time stamps strictly increase.

    Args:
        q_path: ``(n, 6)`` joint angles [rad]. vmax: ``(6,)`` joint speed limits [rad/s], > 0.
        speed_fraction: fraction of the limits to use, in (0, 1].

    Returns:
        ``t`` (m,) [s] from 0 and ``q`` (m, 6) [rad], ``m <= n``.

    Example:
        >>> import numpy as np
        >>> from textile_mjx import trajectory
        >>> q = np.zeros((3, 6)); q[1, 0] = 0.5; q[2, 0] = 0.5; q[2, 1] = 0.2
        >>> t, _ = trajectory.time_parameterize(q, vmax=np.full(6, 1.0), speed_fraction=0.5)
        >>> t.round(6).tolist()
        [0.0, 1.0, 1.4]
    """
    q = np.asarray(q_path, dtype=float)
    vmax = np.asarray(vmax, dtype=float)
    if q.ndim != 2 or q.shape[1] != 6 or q.shape[0] < 1:
        raise EvaluationInputError(f"q_path must have shape (n, 6), got {q.shape}")
    if not np.all(np.isfinite(q)):
        raise EvaluationInputError("q_path holds non-finite values")
    if vmax.shape != (6,) or not np.all(vmax > 0):
        raise EvaluationInputError(f"vmax must be 6 speeds > 0 [rad/s], got {vmax!r}")
    if not 0 < speed_fraction <= 1:
        raise EvaluationInputError(f"speed_fraction must be in (0, 1], got {speed_fraction!r}")
    seg = np.max(np.abs(np.diff(q, axis=0)) / (speed_fraction * vmax), axis=1)
    keep = np.concatenate([[True], seg > 0])
    t = np.concatenate([[0.0], np.cumsum(seg[seg > 0])])
    return t, q[keep]


def export_trajectory(q_path, out_dir, name: str = "trajectory", vmax=None,
                      joint_names: Sequence[str] | None = None, speed_fraction: float = 1.0,
                      metadata: dict | None = None, cell: Scene | None = None) -> Trajectory:
    """Write a joint path, timed within the joint speed limits, as ``<name>.csv`` and ``.json``.

    Args:
        q_path: ``(n, 6)`` joint angles [rad].
        out_dir: folder to write into (created if missing).
        name: file stem.
        vmax: ``(6,)`` joint speed limits [rad/s]; default Table 2's (from the MJCF).
        joint_names: 6 names; default the MJCF's arm joints.
        speed_fraction: fraction of ``vmax`` to plan at, in (0, 1].
        metadata: JSON-able extras stored under ``"metadata"`` (e.g. the episode's target).
        cell: the scene for the defaults (default: :func:`textile_mjx.scene.load_scene`).

    Returns:
        :class:`Trajectory` (timing by :func:`time_parameterize`; no acceleration limits).
    """
    if vmax is None or joint_names is None:
        cell = cell or scene.load_scene()
        vmax = cell.task.max_joint_speed if vmax is None else vmax
        joint_names = runner.joint_names(cell) if joint_names is None else joint_names
    if len(joint_names) != 6:
        raise EvaluationInputError(f"joint_names must hold 6 names, got {list(joint_names)}")
    t, q = time_parameterize(q_path, vmax, speed_fraction)
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    csv_path, json_path = out / f"{name}.csv", out / f"{name}.json"
    header = "t," + ",".join(f"q{j}" for j in range(1, 7))
    np.savetxt(csv_path, np.column_stack([t, q]), fmt="%.17g", delimiter=",", header=header,
               comments="")
    vmax = np.asarray(vmax, dtype=float)
    doc = {
        "format": "textile_mjx joint trajectory", "version": 1,
        "units": {"t": "s", "q": "rad", "max_joint_speed": "rad/s"},
        "joint_names": list(joint_names),
        "columns": header.split(","),
        "interpolation": "linear in joint space between samples",
        "limits": {"max_joint_speed": vmax.tolist(),
                   "max_joint_speed_deg_s": np.rad2deg(vmax).tolist(),
                   "speed_fraction": float(speed_fraction), "acceleration": None,
                   "note": "each segment lasts max_j |dq_j| / (speed_fraction * vmax_j); "
                           "no acceleration limit (velocity steps at the samples)"},
        "duration": float(t[-1]), "samples": len(t),
        "t": t.tolist(), "q": q.tolist(),
        "metadata": metadata or {},
    }
    runner._write_json(json_path, doc)
    return Trajectory(t, q, csv_path, json_path)


def read_trajectory_csv(path) -> tuple[np.ndarray, np.ndarray]:
    """``(t (m,) [s], q (m, 6) [rad])`` from a CSV written by :func:`export_trajectory`."""
    path = Path(path)
    header = path.read_text().splitlines()[0].split(",")
    if header != ["t"] + [f"q{j}" for j in range(1, 7)]:
        raise EvaluationInputError(f"{path} is no trajectory CSV (header {header})")
    a = np.loadtxt(path, delimiter=",", skiprows=1, ndmin=2)
    return a[:, 0], a[:, 1:]


def _load_eval(source) -> tuple[Path, dict]:
    path = Path(source)
    if path.is_dir():
        path = path / EVAL_FILE
    if not path.is_file():
        raise RunNotFoundError(f"{path} not found: run `python -m textile_mjx eval RUN_DIR` "
                               "first")
    return path, json.loads(path.read_text())


def export_run(source, out_dir, seed_index: int | None = None, episode: int | None = None,
               speed_fraction: float = 1.0) -> list[Trajectory]:
    """Export joint trajectories of an evaluated run (its ``eval.json``) to ``out_dir``.

    Args:
        source: the run directory or its ``eval.json``.
        out_dir: folder of the files ``seed<s>_ep<i>.csv`` / ``.json``.
        seed_index: only this seed (default: every seed).
        episode: only this episode (exported whatever its outcome); default: every successful
            episode that the native replay (when it ran) found collision-free.
        speed_fraction: as in :func:`export_trajectory`.

    Returns:
        The written :class:`Trajectory` s (possibly none: no successful episode).
    """
    path, ev = _load_eval(source)
    seeds = ev["seeds"]
    if seed_index is not None:
        chosen = [sd for sd in seeds if sd["seed_index"] == seed_index]
        if not chosen:
            raise EvaluationInputError(f"seed_index {seed_index} not in {path} (seeds "
                                       f"{[sd['seed_index'] for sd in seeds]})")
        seeds = chosen
    if episode is not None and not 0 <= episode < ev["episodes"]:
        raise EvaluationInputError(f"episode {episode} out of range: {path} has "
                                   f"{ev['episodes']} per seed")
    vmax, names = ev["params"]["max_joint_speed"], ev["params"]["joint_names"]
    written = []
    for sd in seeds:
        for ep in sd["episodes"]:
            if episode is not None and ep["episode"] != episode:
                continue
            native_ok = ep["native"] is None or not ep["native"]["collision"]
            if episode is None and not (ep["success"] and native_ok):
                continue
            meta = {"experiment": ev["experiment"], "run_dir": ev["run_dir"],
                    "seed_index": sd["seed_index"], "episode": ep["episode"],
                    "target": ep["target"], "spool_pos": ep["spool_pos"],
                    "success": ep["success"], "collision": ep["collision"],
                    "native_collision": None if ep["native"] is None
                    else ep["native"]["collision"]}
            written.append(export_trajectory(
                ep["q"], out_dir, f"seed{sd['seed_index']}_ep{ep['episode']:03d}", vmax, names,
                speed_fraction, meta))
    return written
