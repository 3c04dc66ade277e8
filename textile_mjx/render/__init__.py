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

The package: :mod:`.gl` (errors, :class:`GLInfo`, cameras, :func:`probe_gl`,
:func:`render_frame`), :mod:`.paths` (path checks, resampling, the TCP trace,
:func:`render_path`, :func:`filmstrip`), :mod:`.files` (:func:`picture`, :func:`write_mp4`,
:func:`render_episode`) and :mod:`.runs` (:func:`latest_run`, :func:`render_run`); this
package presents their public API (the drawing constants stay in :mod:`.gl` and :mod:`.paths`).
"""

from __future__ import annotations

from textile_mjx.render.files import EpisodeFiles, picture, render_episode, write_mp4
from textile_mjx.render.gl import (
    GLInfo,
    RenderError,
    RenderInputError,
    default_camera,
    path_camera,
    probe_gl,
    render_frame,
)
from textile_mjx.render.paths import (
    filmstrip,
    render_path,
    resample_path,
    spool_origin,
    tcp_trace,
)
from textile_mjx.render.runs import RunEpisode, latest_run, render_run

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
