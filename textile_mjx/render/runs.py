"""Trained runs: the newest run of an experiment and :func:`render_run`, which rolls out a
saved policy on a held-out episode and renders it."""

from __future__ import annotations

import os
from pathlib import Path
from typing import NamedTuple

import numpy as np

from textile_mjx.render.files import EpisodeFiles, render_episode
from textile_mjx.render.gl import RenderInputError
from textile_mjx.render.paths import FILMSTRIP_PAD, _check_grid, _check_size, _positive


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
    positions (:func:`textile_mjx.agents.evaluation.held_out_targets`; ``episodes`` of them,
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
    from textile_mjx.agents import evaluation
    from textile_mjx.experiments import EXPERIMENTS

    if run is None and exp not in EXPERIMENTS:
        raise RenderInputError(f"unknown experiment {exp!r}; valid: {', '.join(EXPERIMENTS)}")
    _check_size(size, scene.load_scene(), even=True)
    if fps is not None:
        _positive("fps", fps)
    _check_grid(k, 4, FILMSTRIP_PAD)
    run_dir, policy_dir = evaluate.run_paths(run if run is not None
                                             else latest_run(runs_dir, exp))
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
    ro = evaluate.rollout(env, policy, evaluation.held_out_targets(env, n))
    q, _ = ro.path(episode)
    exp_name = policy.experiment.name
    name = run_dir.name + (f"_seed{seed_index}" if seed_index else "") + f"_ep{episode}"
    files = render_episode(env.cell, q, ro.targets[episode], Path(out_dir) / exp_name / name,
                           dt=float(env.cfg.control_dt), fps=fps, size=size, k=k)
    return RunEpisode(files, exp_name, run_dir, seed_index, episode, ro.targets[episode],
                      int(ro.steps[episode]), bool(ro.success[episode]),
                      bool(ro.collision[episode]))
