"""Offscreen pictures of the cell through MuJoCo's renderer (CPU: OSMesa; GPU machines: EGL).

The GL backend is chosen by MuJoCo from ``MUJOCO_GL`` when the renderer is first created; the
Makefile sets ``MUJOCO_GL=osmesa`` unless it is already set. On Debian/Ubuntu OSMesa comes from
the package ``libosmesa6``.

Example (needs a GL backend, so not run as a doctest):
    from textile_mjx import render, scene
    render.picture(scene.load_scene(), "docs/cell.png")
"""

from __future__ import annotations

import os
from pathlib import Path

import mujoco
import numpy as np

from textile_mjx.scene import Scene

__all__ = ["RenderError", "default_camera", "picture", "render_frame"]


class RenderError(RuntimeError):
    """No working OpenGL backend for offscreen rendering."""


def default_camera() -> mujoco.MjvCamera:
    """A free camera that shows the arm at A, the gantry, the table with the spool and C."""
    cam = mujoco.MjvCamera()
    cam.type = mujoco.mjtCamera.mjCAMERA_FREE
    cam.lookat[:] = (0.65, -0.45, 1.05)
    cam.distance = 4.4
    cam.azimuth = 55.0
    cam.elevation = -26.0
    return cam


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


def render_frame(
    cell: Scene,
    qpos: np.ndarray | None = None,
    spool_pos: np.ndarray | None = None,
    size: tuple[int, int] = (960, 1280),
    camera: mujoco.MjvCamera | None = None,
    show_sites: bool = True,
) -> np.ndarray:
    """(H, W, 3) uint8 image of the cell with the arm at ``qpos`` (6,) [rad] (default: home)."""
    data = cell.make_data(qpos)
    if spool_pos is not None:
        data.mocap_pos[cell.ids.spool_mocap] = spool_pos
        mujoco.mj_forward(cell.model, data)
    option = mujoco.MjvOption()
    option.geomgroup[:] = (1, 1, 1, 0, 0, 0)  # visual geoms; collision shapes hidden
    option.sitegroup[:] = (1, 1, 1, 0, 0, 1) if show_sites else (0,) * 6
    with _renderer(cell.model, *size) as renderer:
        renderer.update_scene(data, camera=camera or default_camera(), scene_option=option)
        return renderer.render().copy()


def picture(cell: Scene, path: str | os.PathLike, **kwargs) -> Path:
    """Render the cell (see :func:`render_frame`) to a PNG file; returns its path."""
    import matplotlib.image

    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    matplotlib.image.imsave(path, render_frame(cell, **kwargs))
    return path
