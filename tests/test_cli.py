"""Command line: experiment validation before compiling, viewer and picture."""

import os
import subprocess
import sys

import numpy as np
import pytest

from textile_mjx import cli, experiments, render, scene


def test_twelve_experiments_are_named():
    assert len(experiments.EXPERIMENTS) == 12
    assert {"ppo", "ea_sac", "em_sac", "em_td3"} <= set(experiments.EXPERIMENTS)


@pytest.mark.parametrize("argv, names", [
    (["train", "em_sac", "--set", "agent.learning_rate=-1"], ["learning_rate"]),
    (["train", "ppo", "--set", "agent.num_envs=0"], ["num_envs"]),
    (["train", "ppo", "--steps", "0"], ["total_steps"]),
    (["train", "ppo", "--set", "agent.lr=1"], ["learning_rate", "num_envs"]),
    (["train", "ppo", "--set", "env.nope=1"], ["collision_penalty"]),
    (["train", "ppo", "--set", "foo=1"], ["section.key=value"]),
])
def test_bad_train_options_are_rejected_by_name(capsys, argv, names):
    assert cli.main(argv) == cli.BAD_INPUT
    err = capsys.readouterr().err
    assert all(name in err for name in names)


def test_unknown_flag_lists_the_valid_ones(capsys):
    assert cli.main(["train", "ppo", "--sedes", "2"]) == cli.BAD_INPUT
    err = capsys.readouterr().err
    assert "--seeds" in err and "--resume" in err


def test_unknown_experiment_lists_the_valid_ones(capsys):
    assert cli.main(["train", "em_sacc"]) == 1
    err = capsys.readouterr().err
    assert "em_sacc" in err and all(name in err for name in experiments.EXPERIMENTS)


def test_view_without_display_says_how(monkeypatch, capsys):
    monkeypatch.delenv("DISPLAY", raising=False)
    monkeypatch.delenv("WAYLAND_DISPLAY", raising=False)
    assert cli.main(["view"]) == 1
    assert "make picture" in capsys.readouterr().err


def test_picture_shows_the_arm_where_it_is():
    cell = scene.load_scene()
    try:
        home = render.render_frame(cell, size=(120, 160))
    except render.RenderError as err:
        pytest.skip(f"no offscreen GL backend here: {err}")
    moved = render.render_frame(cell, qpos=cell.task.home_qpos + [0.8, 0, 0, 0, 0, 0],
                                size=(120, 160))
    assert home.shape == (120, 160, 3) and home.dtype == np.uint8
    assert home.std() > 10  # not a blank frame
    changed = np.abs(home.astype(int) - moved.astype(int)).sum(-1) > 30
    assert 0.005 < changed.mean() < 0.5  # the arm moved, the cell did not


@pytest.mark.parametrize("preset", [None, "2"])
def test_import_sets_openblas_threads_unless_set(preset):
    """``import textile_mjx`` makes OpenBLAS (jaxlib's CPU LAPACK) single-threaded by default,
    and leaves a value the user set alone."""
    env = {k: v for k, v in os.environ.items() if k != "OPENBLAS_NUM_THREADS"}
    if preset is not None:
        env["OPENBLAS_NUM_THREADS"] = preset
    code = "import os, textile_mjx; print(os.environ['OPENBLAS_NUM_THREADS'])"
    out = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True,
                         check=True).stdout.strip()
    assert out == (preset or "1")
