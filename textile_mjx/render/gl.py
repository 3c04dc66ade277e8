"""The offscreen GL renderer: its errors, the GL stack it opened, the cameras, single frames.

:func:`_renderer` opens a ``mujoco.Renderer`` or raises :class:`RenderError` saying how to get
a GL backend; :func:`probe_gl` says which one opened (:class:`GLInfo`); :func:`render_frame`
renders one pose of the cell.
"""

from __future__ import annotations

import copy
import os
import sys
from typing import NamedTuple

import mujoco
import numpy as np

from textile_mjx.scene import Scene

#: Shadow map size [px] of path frames (the MJCF's 4096 costs 2-3x the frame time on OSMesa);
#: path frames also skip the floor reflection.
PATH_SHADOW_SIZE = 2048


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


def _check_display() -> None:
    """Refuse GLFW without a display: MuJoCo's GLFW context aborts the process there (a C
    abort no ``except`` can catch) instead of raising."""
    if os.environ.get("MUJOCO_GL") or not sys.platform.startswith("linux"):
        return
    if not (os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY")):
        raise RenderError(
            "MUJOCO_GL is unset, so MuJoCo would open a GLFW window, and there is no display "
            "(DISPLAY and WAYLAND_DISPLAY are unset). Offscreen: set MUJOCO_GL=osmesa on a CPU "
            "machine (Debian/Ubuntu: apt-get install libosmesa6) or MUJOCO_GL=egl on a GPU "
            "machine, before Python starts (`make render` sets it).")


def _renderer(model: mujoco.MjModel, height: int, width: int) -> mujoco.Renderer:
    _check_display()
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
