"""Offscreen pictures and videos of the cell through MuJoCo's renderer (CPU: OSMesa; GPU: EGL).

Single frames (:func:`render_frame`, :func:`picture`) and joint paths: :func:`render_path`
turns a path ``q`` (T, 6) [rad] sampled every ``dt`` seconds into frames with the spool placed
under the episode's target B and the TCP trace drawn (the whole path faint, the part already
travelled bold); :func:`filmstrip` tiles k evenly spaced frames into one image and
:func:`render_episode` writes both an MP4 (H.264 through the ``ffmpeg`` binary that the
``imageio-ffmpeg`` wheel ships, so no system ffmpeg is needed) and a PNG filmstrip.

The GL backend is chosen by MuJoCo from ``MUJOCO_GL`` when ``mujoco`` is first imported; the
Makefile sets ``MUJOCO_GL=osmesa`` unless it is already set. On Debian/Ubuntu OSMesa comes from
the package ``libosmesa6``. :class:`GLInfo` says which context and OpenGL renderer opened.

Example (needs a GL backend, so not run as a doctest):
    import numpy as np
    from textile_mjx import render, scene
    cell = scene.load_scene()
    render.picture(cell, "docs/cell.png")
    q = np.linspace(cell.task.home_qpos, cell.task.home_qpos + [-1.2, 0.3, 0, 0, 0, 0], 20)
    files = render.render_episode(cell, q, cell.task.B, "renders/demo", dt=0.1, fps=30)
    print(files.mp4, files.filmstrip, files.gl)
"""

from __future__ import annotations

import copy
import math
import os
import warnings
from collections.abc import Iterator
from pathlib import Path
from typing import NamedTuple

import mujoco
import numpy as np

from textile_mjx.scene import Scene

__all__ = [
    "EpisodeFiles",
    "GLInfo",
    "RenderError",
    "RenderInputError",
    "RunEpisode",
    "default_camera",
    "filmstrip",
    "latest_run",
    "path_camera",
    "picture",
    "probe_gl",
    "render_episode",
    "render_frame",
    "render_path",
    "render_run",
    "resample_path",
    "spool_origin",
    "tcp_trace",
    "write_mp4",
]

#: TCP trace: colour (RGBA) and capsule radius [m] of the travelled part and of the whole path.
TRACE_RGBA = np.array([0.85, 0.05, 0.65, 1.0], np.float32)
TRACE_WIDTH = 0.015
PLAN_RGBA = np.array([0.85, 0.05, 0.65, 0.35], np.float32)
PLAN_WIDTH = 0.007
#: Trace points are kept at least this far apart [m] (fewer capsules, same picture).
TRACE_SPACING = 0.015
#: Shadow map size [px] of path frames (the MJCF's 4096 costs 2-3x the frame time on OSMesa);
#: path frames also skip the floor reflection.
PATH_SHADOW_SIZE = 2048
#: White gutter between filmstrip panels [px].
FILMSTRIP_PAD = 4


class RenderError(RuntimeError):
    """No working OpenGL backend for offscreen rendering."""


class RenderInputError(ValueError):
    """Bad input to the renderer: path, target, image size, timing or frame count."""


class GLInfo(NamedTuple):
    """The GL stack a renderer opened: ``MUJOCO_GL``, the context MuJoCo created, GL strings."""

    mujoco_gl: str  # the MUJOCO_GL value ("" when unset: MuJoCo then uses GLFW)
    context: str  # module of MuJoCo's GL context class: "osmesa", "egl" or "glfw"
    renderer: str  # GL_RENDERER, e.g. "llvmpipe (LLVM 15.0.6, 256 bits)" (software)
    version: str  # GL_VERSION, e.g. "4.5 (Compatibility Profile) Mesa 22.3.6"

    def __str__(self) -> str:
        env = self.mujoco_gl or "(unset)"
        return (f"MUJOCO_GL={env}, {self.context} context, GL renderer {self.renderer}, "
                f"OpenGL {self.version}")


class EpisodeFiles(NamedTuple):
    """What :func:`render_episode` wrote."""

    mp4: Path
    filmstrip: Path
    frames: int  # frames in the MP4
    fps: float  # its frame rate [1/s]
    gl: GLInfo


def _free_camera(lookat, distance: float, azimuth: float, elevation: float) -> mujoco.MjvCamera:
    cam = mujoco.MjvCamera()
    cam.type = mujoco.mjtCamera.mjCAMERA_FREE
    cam.lookat[:] = lookat
    cam.distance, cam.azimuth, cam.elevation = distance, azimuth, elevation
    return cam


def default_camera() -> mujoco.MjvCamera:
    """A free camera that shows the arm at A, the gantry, the table with the spool and C."""
    return _free_camera((0.65, -0.45, 1.05), 4.4, 55.0, -26.0)


def path_camera() -> mujoco.MjvCamera:
    """A free camera on the reach A -> B: the arm, the gantry, the table, obstacles and spool."""
    return _free_camera((0.80, -0.70, 1.10), 3.0, 40.0, -40.0)


def _path_model(cell: Scene) -> mujoco.MjModel:
    """A copy of the cell's model with the path frames' (smaller) shadow map."""
    model = copy.copy(cell.model)
    model.vis.quality.shadowsize = min(PATH_SHADOW_SIZE, model.vis.quality.shadowsize)
    return model


def _renderer(model: mujoco.MjModel, height: int, width: int) -> mujoco.Renderer:
    try:
        return mujoco.Renderer(model, height=height, width=width)
    except Exception as err:  # the GL stack raises many types; report them all the same way
        backend = os.environ.get("MUJOCO_GL", "(unset: glfw)")
        raise RenderError(
            f"offscreen rendering failed with MUJOCO_GL={backend}: {err!r}. On a CPU machine "
            "install OSMesa (Debian/Ubuntu: apt-get install libosmesa6) and set MUJOCO_GL=osmesa; "
            "on a GPU machine use MUJOCO_GL=egl."
        ) from err


def _gl_info(renderer: mujoco.Renderer) -> GLInfo:
    """The GL stack of ``renderer`` (its context is current right after it is created)."""
    gl_context = getattr(renderer, "_gl_context", None)  # MuJoCo's context object, if any
    context = "none" if gl_context is None else type(gl_context).__module__.rsplit(".", 1)[-1]
    strings = []
    for name in ("GL_RENDERER", "GL_VERSION"):
        try:
            from OpenGL import GL

            strings.append(GL.glGetString(getattr(GL, name)).decode())
        except Exception:  # no current context or no PyOpenGL: say so instead of failing
            strings.append("unknown")
    return GLInfo(os.environ.get("MUJOCO_GL", ""), context, *strings)


def probe_gl(cell: Scene) -> GLInfo:
    """Open a small offscreen renderer on the cell and say which GL stack it got.

    Raises:
        RenderError: no working GL backend (the message says how to get one).
    """
    with _renderer(cell.model, 8, 8) as renderer:
        return _gl_info(renderer)


def _scene_option(show_sites: bool) -> mujoco.MjvOption:
    option = mujoco.MjvOption()
    option.geomgroup[:] = (1, 1, 1, 0, 0, 0)  # visual geoms; collision shapes hidden
    option.sitegroup[:] = (1, 1, 1, 0, 0, 1) if show_sites else (0,) * 6
    return option


def render_frame(
    cell: Scene,
    qpos: np.ndarray | None = None,
    spool_pos: np.ndarray | None = None,
    size: tuple[int, int] = (960, 1280),
    camera: mujoco.MjvCamera | None = None,
    show_sites: bool = True,
) -> np.ndarray:
    """(H, W, 3) uint8 image of the cell with the arm at ``qpos`` (6,) [rad] (default: home).

    ``spool_pos`` (3,) [m] is the spool body's origin (bottom centre; see :func:`spool_origin`),
    ``size`` is (H, W) [px].
    """
    data = cell.make_data(qpos)
    if spool_pos is not None:
        data.mocap_pos[cell.ids.spool_mocap] = spool_pos
        mujoco.mj_forward(cell.model, data)
    with _renderer(cell.model, *size) as renderer:
        renderer.update_scene(data, camera=camera or default_camera(),
                              scene_option=_scene_option(show_sites))
        return renderer.render().copy()


def picture(cell: Scene, path: str | os.PathLike, **kwargs) -> Path:
    """Render the cell (see :func:`render_frame`) to a PNG file; returns its path."""
    return _write_png(render_frame(cell, **kwargs), path)


# ----------------------------------------------------------------------------- paths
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
    try:
        value = float(value)
    except (TypeError, ValueError) as err:
        raise RenderInputError(f"{name} must be a number > 0, got {value!r}") from err
    if not (math.isfinite(value) and value > 0):
        raise RenderInputError(f"{name} must be a finite number > 0, got {value!r}")
    return value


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


# ----------------------------------------------------------------------------- files
def _write_png(image: np.ndarray, path: str | os.PathLike) -> Path:
    import matplotlib.image

    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    matplotlib.image.imsave(path, image)
    return path


class _MP4Writer:
    """Streams (H, W, 3) uint8 frames into an H.264 MP4 (imageio-ffmpeg's bundled ffmpeg)."""

    def __init__(self, path: str | os.PathLike, size: tuple[int, int], fps: float):
        import imageio_ffmpeg

        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self.size, self.count = size, 0
        self._gen = imageio_ffmpeg.write_frames(
            str(self.path), (size[1], size[0]), fps=fps, codec="libx264", quality=8,
            macro_block_size=2, ffmpeg_log_level="error")
        with warnings.catch_warnings():
            # JAX warns on any fork; subprocess execs ffmpeg right away, which is safe
            warnings.filterwarnings("ignore", message=r"os\.fork\(\) was called",
                                    category=RuntimeWarning)
            self._gen.send(None)  # starts the ffmpeg process

    def write(self, frame: np.ndarray) -> None:
        if frame.shape != (*self.size, 3) or frame.dtype != np.uint8:
            raise RenderInputError(f"MP4 frames must be {(*self.size, 3)} uint8, got "
                                   f"{frame.shape} {frame.dtype}")
        self._gen.send(np.ascontiguousarray(frame))
        self.count += 1

    def close(self) -> None:
        self._gen.close()


def write_mp4(frames, path: str | os.PathLike, fps: float) -> Path:
    """Write ``frames`` (M, H, W, 3) uint8 (H and W even) as an H.264 MP4 at ``fps`` [1/s]."""
    frames = np.asarray(frames)
    if frames.ndim != 4 or frames.shape[-1] != 3 or frames.shape[0] == 0:
        raise RenderInputError(f"frames must have shape (M >= 1, H, W, 3), got {frames.shape}")
    if frames.dtype != np.uint8:
        raise RenderInputError(f"frames must be uint8, got {frames.dtype}")
    size = _check_size(frames.shape[1:3], even=True)
    writer = _MP4Writer(path, size, _positive("fps", fps))
    try:
        for frame in frames:
            writer.write(frame)
    finally:
        writer.close()
    return writer.path


def render_episode(
    cell: Scene,
    q,
    target,
    stem: str | os.PathLike,
    dt: float = 0.1,
    fps: float | None = 30.0,
    size: tuple[int, int] = (480, 640),
    k: int = 8,
    cols: int = 4,
    camera: mujoco.MjvCamera | None = None,
) -> EpisodeFiles:
    """Render a joint path to ``<stem>.mp4`` and a k-frame ``<stem>_filmstrip.png``.

    ``q`` (T, 6) [rad] sampled every ``dt`` [s], ``target`` (3,) [m] the episode's B; ``fps``
    [1/s] resamples the path for the video (None: one frame per pose, played at ``1 / dt``);
    ``size`` (H, W) [px], both even. Frames are streamed into the MP4 (only the k filmstrip
    frames are kept in memory). Raises as :func:`render_path`.
    """
    q, spool, rate, size = _prepare(cell, q, target, dt, fps, size, even=True)
    _check_grid(k, cols, FILMSTRIP_PAD)
    stem = Path(stem)
    keep = set(_strip_indices(q.shape[0], k).tolist())
    picks = []
    with _renderer(_path_model(cell), *size) as renderer:
        gl = _gl_info(renderer)
        writer = _MP4Writer(stem.with_name(stem.name + ".mp4"), size, rate)
        try:
            for i, frame in enumerate(_frames(renderer, cell, q, spool,
                                              camera or path_camera(), trace=True)):
                writer.write(frame)
                if i in keep:
                    picks.append(frame)
        finally:
            writer.close()
    strip = _write_png(_tile(np.stack(picks), cols, FILMSTRIP_PAD),
                       stem.with_name(stem.name + "_filmstrip.png"))
    return EpisodeFiles(writer.path, strip, writer.count, rate, gl)


# ----------------------------------------------------------------------------- trained runs
class RunEpisode(NamedTuple):
    """A rendered held-out episode of a trained run (what :func:`render_run` returns)."""

    files: EpisodeFiles
    experiment: str
    run_dir: Path
    seed_index: int
    episode: int
    target: np.ndarray  # (3,) B [m]
    steps: int  # env steps taken (the path has steps + 1 poses)
    success: bool
    collision: bool


def latest_run(runs_dir: str | os.PathLike, exp: str) -> Path:
    """The newest run of ``exp`` under ``runs_dir`` that saved its policy (run ids sort by time).

    Raises:
        textile_mjx.evaluate.RunNotFoundError: none has.
    """
    from textile_mjx.evaluate import RunNotFoundError

    exp_dir = Path(runs_dir) / exp
    runs = sorted(p for p in exp_dir.glob("*") if (p / "policy" / "experiment.json").is_file())
    if not runs:
        raise RunNotFoundError(
            f"no run of {exp} with a saved policy under {exp_dir} (a run saves policy/ when "
            f"training ends): train one with `make train EXP={exp}` or pass RUN=<run dir>")
    return runs[-1]


def _held_out_count(run_dir: Path) -> int:
    """Held-out episodes of the run's ``eval.json`` (so episode i is the same one), else 100."""
    import json

    from textile_mjx import evaluate

    try:
        return int(json.loads((run_dir / evaluate.EVAL_FILE).read_text())["episodes"])
    except (OSError, ValueError, KeyError, TypeError):
        return evaluate.DEFAULT_EPISODES


def _check_index(name: str, value, low: int = 0) -> None:
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < low:
        raise RenderInputError(f"{name} must be an integer >= {low}, got {value!r}")


def render_run(
    exp: str,
    run: str | os.PathLike | None = None,
    episode: int = 0,
    seed_index: int = 0,
    episodes: int | None = None,
    runs_dir: str | os.PathLike = "runs",
    out_dir: str | os.PathLike = "renders",
    fps: float | None = 30.0,
    size: tuple[int, int] = (480, 640),
    k: int = 8,
) -> RunEpisode:
    """Render held-out episode ``episode`` of a trained policy to an MP4 and a filmstrip.

    The policy of seed ``seed_index`` of ``run`` (default: :func:`latest_run` of ``exp``) is
    rolled out deterministically by :func:`textile_mjx.evaluate.rollout` on the held-out B
    positions (:func:`textile_mjx.agents.common.held_out_targets`; ``episodes`` of them,
    default the count of the run's ``eval.json`` or 100, so that the episode numbers match
    ``make eval``), and the episode's joint path is rendered by :func:`render_episode` to
    ``<out_dir>/<experiment>/<run-id>_ep<i>.mp4`` and ``..._filmstrip.png`` (``<run-id>_seed<j>
    _ep<i>`` for seed j > 0); the experiment is the run's own.

    Raises:
        RenderInputError: episode, seed_index or episodes out of range; the render options.
        textile_mjx.evaluate.RunNotFoundError, PolicyNotFoundError: no such run or policy.
        RenderError: no working GL backend.
    """
    from textile_mjx import evaluate, scene, train
    from textile_mjx.agents import common
    from textile_mjx.experiments import EXPERIMENTS

    if run is None and exp not in EXPERIMENTS:
        raise RenderInputError(f"unknown experiment {exp!r}; valid: {', '.join(EXPERIMENTS)}")
    _check_size(size, scene.load_scene(), even=True)
    if fps is not None:
        _positive("fps", fps)
    _check_grid(k, 4, FILMSTRIP_PAD)
    run_dir = Path(run) if run is not None else latest_run(runs_dir, exp)
    if run_dir.name == "policy":
        run_dir = run_dir.parent
    policy_dir = run_dir / "policy"
    if not run_dir.is_dir():
        raise evaluate.RunNotFoundError(f"run directory not found: {run_dir}")
    if not (policy_dir / "experiment.json").is_file():
        raise evaluate.PolicyNotFoundError(
            f"{run_dir} holds no saved policy (policy/experiment.json missing; a run saves it "
            "when training ends)")
    n = _held_out_count(run_dir) if episodes is None else episodes
    _check_index("episodes", n, low=1)
    _check_index("seed_index", seed_index)
    _check_index("episode", episode)
    if episode >= n:
        raise RenderInputError(f"episode {episode} out of range: the held-out set has {n} "
                               f"episodes (0 .. {n - 1})")
    try:
        policy = train.load_policy(policy_dir, seed_index)
    except IndexError as err:
        raise RenderInputError(str(err)) from err
    env = policy.env
    ro = evaluate.rollout(env, policy, common.held_out_targets(env, n))
    q, _ = ro.path(episode)
    exp_name = policy.experiment.name
    name = run_dir.name + (f"_seed{seed_index}" if seed_index else "") + f"_ep{episode}"
    files = render_episode(env.cell, q, ro.targets[episode], Path(out_dir) / exp_name / name,
                           dt=float(env.cfg.control_dt), fps=fps, size=size, k=k)
    return RunEpisode(files, exp_name, run_dir, seed_index, episode, ro.targets[episode],
                      int(ro.steps[episode]), bool(ro.success[episode]),
                      bool(ro.collision[episode]))
