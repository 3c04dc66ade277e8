"""Command line: ``python -m textile_mjx {train,reproduce,report,eval,baselines,...} ...``.

``train EXP`` runs one of the twelve experiments (``experiments/<EXP>.toml``, under the device's
profile, :mod:`textile_mjx.profiles`) with the runner of :mod:`textile_mjx.train`;
``reproduce`` does the whole paper (:func:`textile_mjx.reproduce.reproduce`); ``report``
builds the reproduction report (:func:`textile_mjx.report.build_report`); ``eval RUN_DIR``
evaluates a run on held-out spools (:mod:`textile_mjx.evaluate`); ``baselines`` plans the
held-out episodes with the classical planners (:func:`textile_mjx.baselines.compare.compare`);
``robustness RUN_DIR ...`` rolls saved policies out under noise and moved obstacles
(:mod:`textile_mjx.evaluate.robustness`); ``cycle RUN1 RUN2 RUN3`` chains segments 1-3
(:func:`textile_mjx.cycle.evaluate_cycle`); ``render EXP`` writes a video and filmstrip of a
run (:func:`textile_mjx.render.render_run`). Every value is validated before anything
compiles; errors name the valid choices. Each command's options: ``docs/usage.md``.
"""

from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path

from textile_mjx.experiments import EXPERIMENTS

__all__ = ["main"]

BAD_INPUT = 1
#: commands that compile nothing (no compile cache, no JAX backend started for them)
NO_JAX = ("picture", "view")


def _error(err: Exception) -> int:
    """Print a named input error (a KeyError's message without its quotes); BAD_INPUT."""
    message = err.args[0] if isinstance(err, KeyError) and err.args else err
    print(f"error: {message}", file=sys.stderr)
    return BAD_INPUT


def _train(args: argparse.Namespace) -> int:
    from textile_mjx import experiments, profiles

    overrides = {}
    try:
        overrides.update(experiments.parse_overrides(args.set))
        if args.seeds is not None:
            overrides["run.seeds"] = args.seeds
        if args.steps is not None:
            overrides["run.total_steps"] = args.steps
        if args.devices is not None:
            overrides["run.devices"] = args.devices
        profile = profiles.pick(args.profile)
        exp = profiles.load(args.exp, profile, overrides)
    except (KeyError, ValueError) as err:
        return _error(err)
    print(profiles.describe(args.exp, profile, args.profile))
    from textile_mjx import train

    try:
        train.run(exp, runs_dir=args.runs_dir, resume=args.resume, run_id=args.run_id,
                  progress=not args.no_progress)
    except FileNotFoundError as err:
        return _error(err)
    return 0


def _reproduce(args: argparse.Namespace) -> int:
    from textile_mjx import experiments, reproduce

    try:
        names = tuple(n.strip() for n in args.experiments.split(",") if n.strip())
        cfg = reproduce.ReproduceConfig(
            out=Path(args.out), seeds=args.seeds, profile=args.profile,
            experiments=names, episodes=args.episodes, native=not args.no_native,
            overrides=experiments.parse_overrides(args.set), workers=args.workers,
            jobs=args.jobs, progress=not args.no_progress)
        reproduce.plan(cfg)  # every experiment validated before anything trains
    except (KeyError, ValueError) as err:
        return _error(err)
    from textile_mjx.report import ReportError

    try:
        reproduce.reproduce(cfg)
    except (reproduce.ReproduceError, ReportError) as err:  # a run folder of another config
        return _error(err)
    return 0


def _report(args: argparse.Namespace) -> int:
    from textile_mjx.report import ReportError, build_report

    if args.episodes < 1:
        print(f"error: --episodes must be >= 1, got {args.episodes}", file=sys.stderr)
        return BAD_INPUT
    try:
        build_report(args.runs_dir, args.out, evaluate=not args.no_eval, episodes=args.episodes)
    except ReportError as err:
        return _error(err)
    return 0


def _eval(args: argparse.Namespace) -> int:
    from textile_mjx import evaluate, trajectory

    try:
        orphans = [flag for flag, value in (("--seed", args.seed), ("--episode", args.episode),
                                            ("--speed-fraction", args.speed_fraction))
                   if value is not None]
        if orphans and args.export is None:
            raise evaluate.EvaluationInputError(f"{', '.join(orphans)} choose what --export "
                                                "writes; give --export DIR too")
        if args.speed_fraction is not None and not 0 < args.speed_fraction <= 1:
            raise evaluate.EvaluationInputError(
                f"--speed-fraction must be in (0, 1], got {args.speed_fraction}")
        result = evaluate.evaluate_run(args.run_dir, episodes=args.episodes,
                                       native_check=not args.no_native, log=print)
        print(evaluate.summary(result))
        if args.export is not None:
            written = trajectory.export_run(args.run_dir, args.export, seed_index=args.seed,
                                          episode=args.episode,
                                          speed_fraction=args.speed_fraction or 1.0)
            print(f"exported {len(written)} trajectories to {args.export}")
    except evaluate.EvaluationError as err:
        return _error(err)
    return 0


def _baselines(args: argparse.Namespace) -> int:
    from textile_mjx import evaluate
    from textile_mjx.baselines import compare, trajopt
    from textile_mjx.baselines.straight import BaselineInputError

    try:
        planners = tuple(p.strip() for p in args.planners.split(",") if p.strip())
        cfg = trajopt.TrajOptConfig()
        if args.iterations is not None:
            cfg = cfg._replace(iterations=args.iterations)
        cfg.check()
        if args.rrt_time_limit is not None and not args.rrt_time_limit > 0:
            raise BaselineInputError(f"--rrt-time-limit must be > 0 s, got {args.rrt_time_limit}")
        result = compare.compare(args.env, args.episodes, planners,
                                 native_check=not args.no_native, trajopt_cfg=cfg,
                                 rrt_time_limit=args.rrt_time_limit, log=print)
        if args.policies:
            result["policies"] = compare.time_policies(args.policies, args.episodes)
        compare.write(result, args.out)
    except (BaselineInputError, evaluate.EvaluationError) as err:
        return _error(err)
    print(f"wrote {args.out}")
    return 0


def _robustness(args: argparse.Namespace) -> int:
    import json

    from textile_mjx import evaluate
    from textile_mjx.evaluate import robustness

    try:
        if args.episodes < 1 or args.draws < 1:
            raise evaluate.EvaluationInputError("--episodes and --draws must be >= 1")
        result = robustness.sweep_runs(args.run_dirs, args.episodes, draws=args.draws,
                                       seed_indices=args.seed_index)
    except (evaluate.EvaluationError, FileNotFoundError) as err:
        return _error(err)
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(result, indent=1))
    print(f"wrote {out}")
    return 0


def _cycle(args: argparse.Namespace) -> int:
    import json

    from textile_mjx import cycle, cycle_results
    from textile_mjx.train import load_policy

    try:
        if len(args.run_dirs) != 3:
            raise cycle.CycleError(f"need 3 runs (segments 1, 2, 3), got {len(args.run_dirs)}")
        policies = [load_policy(d, args.seed_index[0]) for d in args.run_dirs]
        result = cycle.evaluate_cycle(policies, args.episodes, seed_indices=args.seed_index)
    except (cycle.CycleError, FileNotFoundError, IndexError) as err:
        return _error(err)
    result["runs"] = [str(d) for d in args.run_dirs]
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(result, indent=1))
    print(cycle_results.summary(result))
    print(f"wrote {out}")
    return 0


def _picture(args: argparse.Namespace) -> int:
    from textile_mjx import render, scene

    try:
        path = render.picture(scene.load_scene(), args.out)
    except render.RenderError as err:
        print(err, file=sys.stderr)
        return 1
    print(f"wrote {path}")
    return 0


def _render(args: argparse.Namespace) -> int:
    from textile_mjx import evaluate, render

    try:
        out = render.render_run(
            args.exp, run=args.run, episode=args.episode, seed_index=args.seed,
            episodes=args.episodes, runs_dir=args.runs_dir, out_dir=args.out_dir,
            fps=args.fps or None, size=(args.height, args.width), k=args.frames)
    except (render.RenderInputError, evaluate.EvaluationError) as err:
        return _error(err)
    except render.RenderError as err:
        print(err, file=sys.stderr)
        return 1
    f = out.files
    end = "success" if out.success else "collision" if out.collision else "no success"
    b = [round(float(x), 4) for x in out.target]
    print(f"{out.experiment} run {out.run_dir.name}, seed {out.seed_index}, episode "
          f"{out.episode}: B = {b} m, {out.steps} steps, {end}")
    print(f"wrote {f.mp4} ({f.frames} frames at {f.fps:g} fps)")
    print(f"wrote {f.filmstrip}")
    print(f"GL backend: {f.gl}")
    return 0


def _view(args: argparse.Namespace) -> int:
    from textile_mjx import scene

    if not (os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY")):
        print(
            "no display found: the MuJoCo viewer needs a screen. On a desktop run `make view`; "
            "here use `make picture` (offscreen render to docs/cell.png), or run "
            f"`python -m mujoco.viewer --mjcf={scene.CELL_XML}` on a machine with a display.",
            file=sys.stderr,
        )
        return 1
    import mujoco.viewer

    cell = scene.load_scene()
    mujoco.viewer.launch(cell.model, cell.make_data())
    return 0


def _devices(text: str) -> int | str:
    """``--devices``: an integer, or any other word as given (``all``; ``run.devices`` names
    the valid values of a wrong one)."""
    return int(text) if text.lstrip("-").isdigit() else text


def _add_train(sub) -> None:
    train = sub.add_parser("train", help="train one of the paper's experiments")
    train.add_argument("exp", help=f"one of: {', '.join(EXPERIMENTS)}")
    train.add_argument("--seeds", type=int, default=None, help="seeds trained together (vmap)")
    train.add_argument("--steps", type=int, default=None, help="env steps per seed")
    train.add_argument("--devices", type=_devices, default=None,
                       help="devices each seed trains on, data-parallel: N or 'all'")
    train.add_argument("--set", action="append", default=[], metavar="SECTION.KEY=VALUE",
                       help="override a config value (sections: agent, env, run)")
    train.add_argument("--resume", action="store_true",
                       help="continue the newest run (or --run-id) from its last checkpoint")
    train.add_argument("--run-id", default=None, help="run directory name under runs/<exp>/")
    train.add_argument("--runs-dir", default="runs", help="where runs are written")
    train.add_argument("--no-progress", action="store_true", help="no progress bar")
    train.add_argument("--profile", default=None,
                       help="experiments/profiles/<name>.toml under the file (default: this "
                            "device's, gpu or cpu; none: the file as it is)")
    train.set_defaults(func=_train)


def _add_reproduce(sub) -> None:
    rep = sub.add_parser("reproduce", help="the whole paper: train, evaluate, baselines, report")
    rep.add_argument("--seeds", type=int, default=5, help="seeds per experiment (vmapped)")
    rep.add_argument("--profile", default="auto",
                     help="experiments/profiles/<name>.toml: gpu, cpu, none, auto (the device's)")
    rep.add_argument("--out", default="reproduce",
                     help="the folder: the report, and the runs under OUT/runs")
    rep.add_argument("--set", action="append", default=[], metavar="SECTION.KEY=VALUE",
                     help="override a config value of every experiment (wins over the profile)")
    rep.add_argument("--experiments", default=",".join(EXPERIMENTS),
                     help="comma-separated experiments (default: the twelve)")
    rep.add_argument("--episodes", type=int, default=100,
                     help="held-out spools per seed and for the baselines")
    rep.add_argument("--no-native", action="store_true", help="skip the native-MuJoCo replay")
    rep.add_argument("--workers", type=int, default=None, help="processes of the native "
                     "replay and RRT-Connect (default: every core when more than two; 0: none)")
    rep.add_argument("--jobs", type=int, default=None, help="experiments training at once, "
                     "a process each (default: all on an accelerator, 1 on a CPU)")
    rep.add_argument("--no-progress", action="store_true", help="no progress bars")
    rep.set_defaults(func=_reproduce)


def _add_report(sub) -> None:
    rep = sub.add_parser("report", help="figures, tables and claims of the trained runs")
    rep.add_argument("--runs-dir", default="runs", help="where the runs are")
    rep.add_argument("--out", default="report", help="the report folder to write")
    rep.add_argument("--episodes", type=int, default=100,
                     help="held-out episodes per seed when evaluating a run without eval.json")
    rep.add_argument("--no-eval", action="store_true",
                     help="do not evaluate runs that lack eval.json (they stay out of the "
                          "evaluation-based figures and tables)")
    rep.set_defaults(func=_report)


def _add_eval(sub) -> None:
    ev = sub.add_parser("eval", help="evaluate a run's policies on held-out spools")
    ev.add_argument("run_dir", help="runs/<exp>/<run-id>")
    ev.add_argument("--episodes", type=int, default=100, help="held-out episodes per seed")
    ev.add_argument("--no-native", action="store_true", help="skip the native-MuJoCo replay")
    ev.add_argument("--export", default=None, metavar="DIR",
                    help="write joint trajectories (CSV + JSON) into DIR")
    ev.add_argument("--seed", type=int, default=None, help="export only this seed index")
    ev.add_argument("--episode", type=int, default=None,
                    help="export only this episode (default: every successful one)")
    ev.add_argument("--speed-fraction", type=float, default=None,
                    help="export at this fraction of Table 2's joint speeds (default 1)")
    ev.set_defaults(func=_eval)


def _add_baselines(sub) -> None:
    bl = sub.add_parser("baselines", help="straight-line IK, trajectory optimisation and "
                        "RRT-Connect on the held-out spools")
    bl.add_argument("--episodes", type=int, default=100, help="held-out episodes")
    bl.add_argument("--planners", default="straight_line,via_point,trajopt,rrt_connect",
                    help="comma-separated: straight_line, via_point, trajopt, rrt_connect")
    bl.add_argument("--env", default="reach_em", help="env whose IK, rules and weights are used")
    bl.add_argument("--iterations", type=int, default=None,
                    help="trajectory optimisation iterations (default 150)")
    bl.add_argument("--rrt-time-limit", type=float, default=1.0,
                    help="RRT-Connect budget per query [s]")
    bl.add_argument("--no-native", action="store_true", help="skip the native-MuJoCo replay")
    bl.add_argument("--policies", nargs="*", default=[], metavar="RUN_DIR",
                    help="trained runs whose policies are timed the same way")
    bl.add_argument("--out", default="runs/baselines.json", help="the JSON file to write")
    bl.set_defaults(func=_baselines)


def _add_robustness(sub) -> None:
    rob = sub.add_parser("robustness", help="trained policies under sensing and actuation "
                         "noise, moved obstacles and spools outside Region 1")
    rob.add_argument("run_dirs", nargs="+", metavar="RUN_DIR", help="runs/<exp>/<run-id>")
    rob.add_argument("--episodes", type=int, default=50, help="held-out spools per level")
    rob.add_argument("--draws", type=int, default=4, help="moved-obstacle layouts per level")
    rob.add_argument("--seed-index", type=int, nargs="+", default=[0],
                     help="which of each run's seeds (policies) to test")
    rob.add_argument("--out", default="runs/robustness.json", help="the JSON file to write")
    rob.set_defaults(func=_robustness)


def _add_cycle(sub) -> None:
    cyc = sub.add_parser("cycle", help="the whole yarn cycle: the policies of segments 1, 2 "
                         "and 3 chained, with the grasp and the placing")
    cyc.add_argument("run_dirs", nargs="+", metavar="RUN_DIR",
                     help="runs/<exp>/<run-id> of segments 1, 2 and 3, in order")
    cyc.add_argument("--episodes", type=int, default=50, help="held-out (B, C) pairs")
    cyc.add_argument("--seed-index", type=int, nargs="+", default=[0],
                     help="which seed of each run (several: each chained on the same pairs; "
                     "the file's stage table and paths are the first's)")
    cyc.add_argument("--out", default="runs/cycle.json", help="the JSON file to write")
    cyc.set_defaults(func=_cycle)


def _add_render(sub) -> None:
    ren = sub.add_parser("render", help="MP4 and PNG filmstrip of a trained policy's path")
    ren.add_argument("exp", help=f"one of: {', '.join(EXPERIMENTS)}")
    ren.add_argument("--run", default=None,
                     help="runs/<exp>/<run-id> (default: the newest run of EXP with a policy)")
    ren.add_argument("--episode", type=int, default=0, help="held-out episode index")
    ren.add_argument("--seed", type=int, default=0, help="seed index of the run's policies")
    ren.add_argument("--episodes", type=int, default=None,
                     help="size of the held-out set (default: the run's eval.json, else 100)")
    ren.add_argument("--fps", type=float, default=30.0,
                     help="video frame rate, path interpolated (0: one frame per env step)")
    ren.add_argument("--width", type=int, default=640, help="frame width [px] (even)")
    ren.add_argument("--height", type=int, default=480, help="frame height [px] (even)")
    ren.add_argument("--frames", type=int, default=8, help="filmstrip frames")
    ren.add_argument("--runs-dir", default="runs", help="where the runs are")
    ren.add_argument("--out-dir", default="renders", help="where the files are written")
    ren.set_defaults(func=_render)


def _add_picture(sub) -> None:
    pic = sub.add_parser("picture", help="offscreen render of the cell to a PNG")
    pic.add_argument("--out", default="docs/cell.png")
    pic.set_defaults(func=_picture)


def _add_view(sub) -> None:
    view = sub.add_parser("view", help="open the MuJoCo viewer on the cell (needs a display)")
    view.set_defaults(func=_view)


def _parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="textile_mjx", description=__doc__.splitlines()[0])
    sub = parser.add_subparsers(dest="command", required=True)
    for add in (_add_train, _add_reproduce, _add_report, _add_eval, _add_baselines, _add_robustness,
                _add_cycle, _add_render, _add_picture, _add_view):
        add(sub)
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = _parser()
    args, extra = parser.parse_known_args(argv)
    if extra:
        sub = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction))
        valid = sorted(o for a in sub.choices[args.command]._actions for o in a.option_strings)
        print(f"error: unrecognized argument(s) {' '.join(extra)} for {args.command!r}; "
              f"valid options: {', '.join(valid)}", file=sys.stderr)
        return BAD_INPUT
    if args.command == "reproduce":  # before JAX starts: the card is shared with the runs
        from textile_mjx.reproduce import SHARED_CARD

        os.environ.setdefault(*SHARED_CARD)
    if args.command not in NO_JAX:
        from textile_mjx.compile_cache import enable_compile_cache

        where = enable_compile_cache()
        print(f"compile cache: {where if where else 'off'}", file=sys.stderr)
    return args.func(args)


if __name__ == "__main__":
    sys.exit(main())
