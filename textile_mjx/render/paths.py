"""Joint paths to frames: input checks, resampling, the TCP trace, :func:`render_path` and
:func:`filmstrip`."""

from __future__ import annotations

from collections.abc import Iterator

import mujoco
import numpy as np

from textile_mjx._checks import positive_number
from textile_mjx.render.gl import (
    RenderInputError,
    _path_model,
    _renderer,
    _scene_option,
    path_camera,
)
from textile_mjx.scene import Scene

#: TCP trace: colour (RGBA) and capsule radius [m] of the travelled part and of the whole path.
TRACE_RGBA = np.array([0.85, 0.05, 0.65, 1.0], np.float32)
TRACE_WIDTH = 0.015
PLAN_RGBA = np.array([0.85, 0.05, 0.65, 0.35], np.float32)
PLAN_WIDTH = 0.007
#: Trace points are kept at least this far apart [m] (fewer capsules, same picture).
TRACE_SPACING = 0.015
#: White gutter between filmstrip panels [px].
FILMSTRIP_PAD = 4


def _check_path(q) -> np.ndarray:
    """``q`` as a float64 (T, 6) array, or :class:`RenderInputError`."""
    try:
        q = np.asarray(q, dtype=np.float64)
    except (TypeError, ValueError) as err:
        raise RenderInputError(f"q must be a (T, 6) array of joint angles [rad]: {err}") from err
    if q.ndim != 2 or q.shape[1] != 6:
        raise RenderInputError(f"q must have shape (T, 6) joint angles [rad], got {q.shape}")
    if q.shape[0] == 0:
        raise RenderInputError("q is an empty path (T = 0): nothing to render")
    bad = ~np.isfinite(q).all(axis=1)
    if bad.any():
        steps = np.flatnonzero(bad)
        raise RenderInputError(f"q has non-finite joint angles at steps {steps[:10].tolist()}"
                               + (" ..." if steps.size > 10 else ""))
    return q


def _positive(name: str, value) -> float:
    return positive_number(name, value, RenderInputError)


def _check_size(size, cell: Scene | None = None, even: bool = False) -> tuple[int, int]:
    try:
        h, w = (int(s) for s in size)
        ok = (h, w) == tuple(size) and h >= 1 and w >= 1
    except (TypeError, ValueError):
        ok = False
    if not ok:
        raise RenderInputError(f"size must be two positive integers (H, W) [px], got {size!r}")
    if even and (h % 2 or w % 2):
        raise RenderInputError(f"an MP4 (H.264, yuv420p) needs an even height and width, got "
                               f"{h}x{w}")
    if cell is not None:
        vis = cell.model.vis.global_
        if h > vis.offheight or w > vis.offwidth:
            raise RenderInputError(
                f"size {h}x{w} exceeds the cell's offscreen buffer {vis.offheight}x"
                f"{vis.offwidth} (<visual><global offheight/offwidth> in the MJCF)")
    return h, w


def spool_origin(cell: Scene, target) -> np.ndarray:
    """(3,) [m] spool body origin (bottom centre) that puts the cell's site B at ``target`` (3,).

    The environment places the spool the same way: ``target - task.spool_to_B``.
    """
    target = np.asarray(target, dtype=np.float64)
    if target.shape != (3,) or not np.isfinite(target).all():
        raise RenderInputError(f"target must be a finite (3,) position [m], got {target!r}")
    return target - np.asarray(cell.task.spool_to_B)


def resample_path(q, dt: float, fps: float) -> np.ndarray:
    """Joint path ``q`` (T, 6) [rad], sampled every ``dt`` [s], resampled at about ``fps`` [1/s].

    Returns (M, 6) [rad] with ``M = round((T - 1) * dt * fps) + 1``: evenly spaced in time over
    the whole path, first and last pose kept, joint angles linearly interpolated.

    Example:
        >>> resample_path(np.zeros((11, 6)), dt=0.1, fps=30).shape  # 1 s of path at 30 fps
        (31, 6)
    """
    q = _check_path(q)
    dt, fps = _positive("dt", dt), _positive("fps", fps)
    m = int(round((q.shape[0] - 1) * dt * fps)) + 1
    t = np.linspace(0.0, q.shape[0] - 1, m)
    steps = np.arange(q.shape[0])
    return np.stack([np.interp(t, steps, q[:, j]) for j in range(6)], axis=1)


def tcp_trace(cell: Scene, q) -> np.ndarray:
    """(T, 3) [m] TCP positions (site ``er10_tcp``) of the joint path ``q`` (T, 6) [rad]."""
    q = _check_path(q)
    data = mujoco.MjData(cell.model)
    out = np.empty((q.shape[0], 3))
    for i, qi in enumerate(q):
        data.qpos[cell.ids.arm_qpos] = qi
        mujoco.mj_kinematics(cell.model, data)
        out[i] = data.site_xpos[cell.ids.tcp_site]
    return out


def _thin(points: np.ndarray, spacing: float) -> np.ndarray:
    """Indices into ``points`` (n, 3) [m]: the first, then each one ``spacing`` [m] or more from
    the last kept one, and the last (so that a trace needs few segments at any frame rate)."""
    keep, last = [0], points[0]
    for i in range(1, points.shape[0]):
        if np.linalg.norm(points[i] - last) >= spacing:
            keep.append(i)
            last = points[i]
    if keep[-1] != points.shape[0] - 1:
        keep.append(points.shape[0] - 1)
    return np.array(keep)


def _add_trace(scene: mujoco.MjvScene, points: np.ndarray, width: float, rgba) -> None:
    """Append capsules joining consecutive ``points`` (n, 3) [m] to the scene's geoms."""
    eye, zero = np.eye(3).ravel(), np.zeros(3)
    for a, b in zip(points[:-1], points[1:], strict=True):
        if scene.ngeom >= scene.maxgeom:
            return
        if np.linalg.norm(b - a) < 1e-6:
            continue
        geom = scene.geoms[scene.ngeom]
        mujoco.mjv_initGeom(geom, mujoco.mjtGeom.mjGEOM_CAPSULE, zero, zero, eye, rgba)
        mujoco.mjv_connector(geom, mujoco.mjtGeom.mjGEOM_CAPSULE, width, a, b)
        scene.ngeom += 1


def _frames(renderer: mujoco.Renderer, cell: Scene, q: np.ndarray, spool: np.ndarray,
            camera: mujoco.MjvCamera, trace: bool) -> Iterator[np.ndarray]:
    data = cell.make_data(q[0])
    data.mocap_pos[cell.ids.spool_mocap] = spool
    option = _scene_option(show_sites=True)
    if trace:
        tcp = tcp_trace(cell, q)
        kept = _thin(tcp, TRACE_SPACING)
        plan = tcp[kept]
    for i, qi in enumerate(q):
        data.qpos[cell.ids.arm_qpos] = qi
        mujoco.mj_forward(cell.model, data)
        renderer.update_scene(data, camera=camera, scene_option=option)
        renderer.scene.flags[mujoco.mjtRndFlag.mjRND_REFLECTION] = 0
        if trace:
            _add_trace(renderer.scene, plan, PLAN_WIDTH, PLAN_RGBA)
            done = np.concatenate([tcp[kept[kept < i]], tcp[i: i + 1]])
            _add_trace(renderer.scene, done, TRACE_WIDTH, TRACE_RGBA)
        yield renderer.render().copy()


def _prepare(cell: Scene, q, target, dt: float, fps: float | None, size, even: bool = False):
    q = _check_path(q)
    spool = spool_origin(cell, target)
    dt = _positive("dt", dt)
    size = _check_size(size, cell, even)
    if fps is None:
        return q, spool, 1.0 / dt, size
    return resample_path(q, dt, fps), spool, _positive("fps", fps), size


def render_path(
    cell: Scene,
    q,
    target,
    dt: float = 0.1,
    fps: float | None = None,
    size: tuple[int, int] = (480, 640),
    camera: mujoco.MjvCamera | None = None,
    trace: bool = True,
) -> np.ndarray:
    """(M, H, W, 3) uint8 frames of the joint path ``q`` (T, 6) [rad] with B at ``target`` (3,).

    The spool is placed so that its site B is at ``target`` [m] (:func:`spool_origin`).
    ``q[t]`` is the pose at time ``t * dt`` [s]. With ``fps`` None there is one frame per pose
    (M = T); otherwise the path is resampled at ``fps`` [1/s] (:func:`resample_path`).
    ``trace`` draws the TCP path: all of it faint, the part up to the frame's pose bold.

    Raises:
        RenderInputError: empty path, shape not (T, 6), non-finite angles or target, dt or fps
            not > 0, size not positive or beyond the MJCF's offscreen buffer.
        RenderError: no working GL backend.
    """
    q, spool, _, size = _prepare(cell, q, target, dt, fps, size)
    with _renderer(_path_model(cell), *size) as renderer:
        return np.stack(list(_frames(renderer, cell, q, spool, camera or path_camera(), trace)))


def _strip_indices(n: int, k: int) -> np.ndarray:
    return np.round(np.linspace(0, n - 1, min(k, n))).astype(int)


def filmstrip(frames, k: int = 8, cols: int = 4, pad: int = FILMSTRIP_PAD) -> np.ndarray:
    """Grid of ``k`` evenly spaced frames (first and last included) of ``frames`` (M, H, W, 3).

    Row-major, ``cols`` per row, ``pad`` [px] of white between panels; with ``n = min(k, M)``
    panels the image is ``(rows * H + (rows - 1) * pad, c * W + (c - 1) * pad, 3)`` uint8 with
    ``c = min(cols, n)`` and ``rows = ceil(n / c)``; unused panels are white.

    Example:
        >>> filmstrip(np.zeros((10, 48, 64, 3), np.uint8), k=6, cols=4, pad=2).shape
        (98, 262, 3)
    """
    frames = np.asarray(frames)
    if frames.ndim != 4 or frames.shape[-1] != 3 or frames.shape[0] == 0:
        raise RenderInputError(f"frames must have shape (M >= 1, H, W, 3), got {frames.shape}")
    _check_grid(k, cols, pad)
    return _tile(frames[_strip_indices(frames.shape[0], k)], cols, pad)


def _check_grid(k, cols, pad) -> None:
    for name, value, low in (("k", k, 1), ("cols", cols, 1), ("pad", pad, 0)):
        if not (isinstance(value, (int, np.integer)) and value >= low):
            raise RenderInputError(f"{name} must be an integer >= {low}, got {value!r}")


def _tile(picks: np.ndarray, cols: int, pad: int) -> np.ndarray:
    n, h, w, _ = picks.shape
    c = min(cols, n)
    rows = -(-n // c)
    out = np.full((rows * h + (rows - 1) * pad, c * w + (c - 1) * pad, 3), 255, np.uint8)
    for i, frame in enumerate(picks):
        r, cc = divmod(i, c)
        out[r * (h + pad): r * (h + pad) + h, cc * (w + pad): cc * (w + pad) + w] = frame
    return out
