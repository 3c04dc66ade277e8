"""Path rendering: MP4 and filmstrip files, frames along the path, spool placement, bad input.

Frames are tiny (64x48) and paths a few poses long; rendering needs an offscreen GL backend
(OSMesa on a CPU machine, ``MUJOCO_GL=osmesa``): without one the rendering tests skip.
"""

from __future__ import annotations

import warnings

import imageio_ffmpeg
import numpy as np
import pytest

from textile_mjx import cli, render
from textile_mjx.render import paths

SIZE = (48, 64)
DT = 0.1


@pytest.fixture(scope="module")
def gl(cell):
    """The GL stack, or a skip saying why none opened."""
    try:
        return render.probe_gl(cell)
    except render.RenderError as err:
        pytest.skip(f"no offscreen GL backend here: {err}")


@pytest.fixture(scope="module")
def path(cell):
    """(5, 6) [rad]: J1 turns 1 rad and J2 0.3 rad from home (the arm sweeps across the view)."""
    return np.linspace(cell.task.home_qpos, cell.task.home_qpos + [-1.0, 0.3, 0, 0, 0, 0], 5)


def _read_mp4(path):
    """(metadata, (n, H, W, 3) uint8 frames) of an MP4, through imageio-ffmpeg's ffmpeg."""
    with warnings.catch_warnings():  # JAX warns on the fork that starts ffmpeg (it execs at once)
        warnings.filterwarnings("ignore", message=r"os\.fork\(\) was called")
        frames = imageio_ffmpeg.read_frames(str(path))
        meta = next(frames)
    w, h = meta["size"]
    return meta, np.stack([np.frombuffer(f, np.uint8).reshape(h, w, 3) for f in frames])


def test_glfw_without_a_display_is_refused_before_it_aborts(cell, monkeypatch):
    for name in ("MUJOCO_GL", "DISPLAY", "WAYLAND_DISPLAY"):
        monkeypatch.delenv(name, raising=False)
    with pytest.raises(render.RenderError, match="MUJOCO_GL is unset.*no display"):
        render.probe_gl(cell)


def test_gl_backend_is_named(gl):
    assert gl.context in ("osmesa", "egl", "glfw")
    assert gl.renderer != "unknown" and gl.context in str(gl)


def test_episode_files_read_back_with_the_frame_count_and_size(cell, gl, path, tmp_path):
    fps = 20.0
    files = render.render_episode(cell, path, cell.task.B, tmp_path / "ep", dt=DT, fps=fps,
                                  size=SIZE, k=3, cols=2)
    expected = round((len(path) - 1) * DT * fps) + 1  # 0.4 s at 20 fps: 9 frames
    assert files.mp4 == tmp_path / "ep.mp4" and files.filmstrip == tmp_path / "ep_filmstrip.png"
    assert files.frames == expected and files.fps == fps and files.gl == gl
    meta, video = _read_mp4(files.mp4)
    assert video.shape == (expected, *SIZE, 3)
    assert meta["fps"] == pytest.approx(fps) and meta["codec"] == "h264"
    import matplotlib.image

    strip = matplotlib.image.imread(files.filmstrip)
    pad = paths.FILMSTRIP_PAD
    assert strip.shape[:2] == (2 * SIZE[0] + pad, 2 * SIZE[1] + pad)  # 3 panels in 2 x 2
    # the fourth panel is blank white, the first shows the arm at the start of the path
    assert strip[SIZE[0] + pad:, SIZE[1] + pad:, :3].min() == 1.0
    first = video[0].astype(float) / 255.0
    assert np.abs(strip[: SIZE[0], : SIZE[1], :3] - first).mean() < 0.03  # H.264 loss only


def test_one_frame_per_pose_without_fps(cell, gl, path):
    frames = render.render_path(cell, path, cell.task.B, dt=DT, fps=None, size=SIZE)
    assert frames.shape == (len(path), *SIZE, 3) and frames.dtype == np.uint8
    assert frames.std() > 10  # not blank
    changed = np.abs(frames[0].astype(int) - frames[-1].astype(int)).sum(-1) > 30
    assert changed.mean() > 0.02  # the arm moved across the view


def test_trace_is_drawn_and_grows_along_the_path(cell, gl, path):
    size = (96, 128)  # the trace is thinner than a pixel at 64x48
    plain = render.render_path(cell, path, cell.task.B, fps=None, size=size, trace=False)
    traced = render.render_path(cell, path, cell.task.B, fps=None, size=size, trace=True)
    drawn = (np.abs(traced.astype(int) - plain.astype(int)).sum(-1) > 30).sum(axis=(1, 2))
    assert drawn[0] > 10  # the whole path, faint, from the first frame on
    assert drawn[-1] > 1.3 * drawn[0]  # the travelled part is drawn bold on top


def test_spool_is_placed_under_the_target(cell, gl):
    q = cell.task.home_qpos[None]
    b = cell.task.B
    here = render.render_path(cell, q, b, size=SIZE, trace=False)[0].astype(int)
    again = render.render_path(cell, q, b, size=SIZE, trace=False)[0].astype(int)
    moved = render.render_path(cell, q, b + [0.12, 0.08, 0], size=SIZE, trace=False)[0]
    assert np.array_equal(here, again)  # deterministic, so any difference is the spool
    assert (np.abs(here - moved.astype(int)).sum(-1) > 30).mean() > 0.002
    np.testing.assert_allclose(render.spool_origin(cell, b), cell.model.body_pos[
        cell.ids.spool_body], atol=1e-9)  # the MJCF's spool is the one under its own B


def test_resample_keeps_the_ends_and_interpolates():
    q = np.array([[0.0] * 6, [1.0] * 6, [3.0] * 6])
    r = render.resample_path(q, dt=0.5, fps=4)  # 1 s of path: 5 frames, 0.25 s apart
    assert r.shape == (5, 6)
    np.testing.assert_allclose(r[:, 0], [0.0, 0.5, 1.0, 2.0, 3.0])


def test_filmstrip_shape_and_panel_order():
    frames = np.arange(10, dtype=np.uint8)[:, None, None, None] * np.ones((1, 4, 6, 3), np.uint8)
    strip = render.filmstrip(frames, k=4, cols=3, pad=1)
    assert strip.shape == (2 * 4 + 1, 3 * 6 + 2, 3)
    assert [strip[0, 0, 0], strip[0, 7, 0], strip[0, 14, 0], strip[5, 0, 0]] == [0, 3, 6, 9]
    assert render.filmstrip(frames[:2], k=8).shape == (4, 2 * 6 + paths.FILMSTRIP_PAD, 3)


@pytest.mark.parametrize("q, match", [
    (np.zeros((0, 6)), "empty"),
    (np.zeros((4, 5)), r"shape \(T, 6\)"),
    (np.zeros(6), r"shape \(T, 6\)"),
    (np.array([[0.0] * 6, [0, 0, np.nan, 0, 0, 0], [0, np.inf, 0, 0, 0, 0]]), r"steps \[1, 2\]"),
    ([["a"] * 6], "joint angles"),
])
def test_bad_paths_are_rejected_by_name(cell, q, match):
    with pytest.raises(render.RenderInputError, match=match):
        render.render_path(cell, q, cell.task.B, size=SIZE)
    with pytest.raises(render.RenderInputError, match=match):
        render.resample_path(q, dt=DT, fps=30)


@pytest.mark.parametrize("kwargs, match", [
    ({"target": [0.0, 1.0]}, "target"),
    ({"target": [0.0, np.nan, 1.0]}, "target"),
    ({"dt": 0.0}, "dt"),
    ({"fps": -5}, "fps"),
    ({"fps": float("inf")}, "fps"),
    ({"size": (48, 0)}, "size"),
    ({"size": (2000, 64)}, "offscreen buffer"),
    ({"size": (47, 64)}, "even"),
    ({"k": 0}, "k must be"),
])
def test_bad_options_are_rejected_before_rendering(cell, path, tmp_path, kwargs, match):
    args = {"target": cell.task.B, "dt": DT, "fps": 10.0, "size": SIZE, "k": 2, **kwargs}
    with pytest.raises(render.RenderInputError, match=match):
        render.render_episode(cell, path, stem=tmp_path / "bad", **args)
    assert not list(tmp_path.iterdir())


def test_write_mp4_rejects_bad_frames(tmp_path):
    with pytest.raises(render.RenderInputError, match="uint8"):
        render.write_mp4(np.zeros((2, 8, 8, 3), np.float32), tmp_path / "a.mp4", fps=10)
    with pytest.raises(render.RenderInputError, match="M >= 1"):
        render.write_mp4(np.zeros((0, 8, 8, 3), np.uint8), tmp_path / "a.mp4", fps=10)


@pytest.mark.parametrize("argv, names", [
    (["render", "em_sacc"], ["em_sacc", "em_sac", "ppo"]),
    (["render", "em_sac", "--runs-dir", "{tmp}"], ["no run of em_sac", "make train"]),
    (["render", "em_sac", "--run", "{tmp}/nope"], ["not found", "nope"]),
    (["render", "em_sac", "--run", "{tmp}"], ["no saved policy"]),
    (["render", "em_sac", "--width", "63"], ["even"]),
])
def test_render_cli_errors_name_the_problem(capsys, tmp_path, argv, names):
    argv = [a.replace("{tmp}", str(tmp_path)) for a in argv]
    assert cli.main(argv) == cli.BAD_INPUT
    err = capsys.readouterr().err
    assert all(name in err for name in names), err


def test_latest_run_is_the_newest_with_a_policy(tmp_path):
    for run_id, policy in (("20260101-000000", True), ("20260102-000000", True),
                           ("20260103-000000", False)):
        (tmp_path / "em_sac" / run_id / ("policy" if policy else "checkpoints")).mkdir(
            parents=True)
        if policy:
            (tmp_path / "em_sac" / run_id / "policy" / "experiment.json").write_text("{}")
    assert render.latest_run(tmp_path, "em_sac").name == "20260102-000000"


@pytest.mark.slow
def test_render_cli_writes_the_episode_of_a_trained_policy(capsys, gl, tmp_path):
    """A tiny SAC run (a few updates, untrained), then ``render``: both files, GL named."""
    from textile_mjx import experiments, train

    exp = experiments.load("em_sac", {
        "agent.num_envs": 4, "agent.batch_size": 8, "agent.replay_size": 256,
        "agent.min_replay_size": 8, "agent.hidden_sizes": (16,), "agent.updates_per_call": 2,
        "run.total_steps": 16, "run.eval_episodes": 0, "run.seeds": 2,
        "env.episode_length": 12})
    result = train.run(exp, runs_dir=tmp_path / "runs", progress=False, log=lambda *_: None)
    argv = ["render", "em_sac", "--runs-dir", str(tmp_path / "runs"), "--out-dir",
            str(tmp_path / "renders"), "--episodes", "3", "--episode", "2", "--seed", "1",
            "--fps", "0", "--width", "64", "--height", "48", "--frames", "3"]
    assert cli.main(argv) == 0
    out = capsys.readouterr().out
    stem = tmp_path / "renders" / "em_sac" / f"{result.run_dir.name}_seed1_ep2"
    mp4, strip = stem.with_name(stem.name + ".mp4"), stem.with_name(stem.name + "_filmstrip.png")
    assert str(mp4) in out and str(strip) in out and f"{gl.context} context" in out
    steps = int(out.split(" steps")[0].rsplit(" ", 1)[-1])
    assert 1 <= steps <= 12
    assert _read_mp4(mp4)[1].shape == (steps + 1, 48, 64, 3)  # one frame per pose
    assert cli.main([*argv[:8], "--episode", "3", *argv[10:]]) == cli.BAD_INPUT
    assert "out of range" in capsys.readouterr().err
