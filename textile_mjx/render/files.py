"""Files: PNG pictures, H.264 MP4s (imageio-ffmpeg's bundled ffmpeg) and
:func:`render_episode` (an MP4 and a PNG filmstrip of one joint path)."""

from __future__ import annotations

import os
import warnings
from pathlib import Path
from typing import NamedTuple

import mujoco
import numpy as np

from textile_mjx.render.gl import (
    GLInfo,
    RenderInputError,
    _gl_info,
    _path_model,
    _renderer,
    path_camera,
    render_frame,
)
from textile_mjx.render.paths import (
    FILMSTRIP_PAD,
    _check_grid,
    _check_size,
    _frames,
    _positive,
    _prepare,
    _strip_indices,
    _tile,
)
from textile_mjx.scene import Scene


class EpisodeFiles(NamedTuple):
    """What :func:`render_episode` wrote."""

    mp4: Path
    filmstrip: Path
    frames: int  # frames in the MP4
    fps: float  # its frame rate [1/s]
    gl: GLInfo


def picture(cell: Scene, path: str | os.PathLike, **kwargs) -> Path:
    """Render the cell (see :func:`render_frame`) to a PNG file; returns its path."""
    return _write_png(render_frame(cell, **kwargs), path)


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
