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

from textile_mjx import cli_options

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
            baselines=not args.no_baselines, overrides=experiments.parse_overrides(args.set),
            workers=args.workers,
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
        beside = dict(_protocol_dir(spec) for spec in args.beside)
        build_report(args.runs_dir, args.out, evaluate=not args.no_eval, episodes=args.episodes,
                     protocol=args.protocol, beside=beside)
    except (ReportError, ValueError) as err:
        return _error(err)
    return 0


def _protocol_dir(spec: str) -> tuple[str, str]:
    """``"ours=runs/gpu"`` -> ``("ours", "runs/gpu")``; ValueError without ``=`` or a folder."""
    protocol, sep, folder = spec.partition("=")
    if not sep or not protocol or not folder:
        raise ValueError(f"--beside takes PROTOCOL=DIR, got {spec!r}")
    if not Path(folder).is_dir():
        raise ValueError(f"--beside {spec}: {folder} is not a directory")
    return protocol, folder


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
    from textile_mjx import evaluate, experiments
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
        env, overrides = args.env, None
        if args.experiment is not None:
            exp = experiments.load(args.experiment)
            env, overrides = exp.env, exp.env_overrides
        result = compare.compare(env, args.episodes, planners, env_overrides=overrides,
                                 native_check=not args.no_native, trajopt_cfg=cfg,
                                 rrt_time_limit=args.rrt_time_limit, log=print)
        if args.policies:
            result["policies"] = compare.time_policies(args.policies, args.episodes)
        compare.write(result, args.out)
    except (BaselineInputError, evaluate.EvaluationError, experiments.ExperimentError,
            experiments.UnknownExperimentError) as err:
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


#: each command's function, by the name the parser gives it (``textile_mjx.cli_options``)
COMMANDS = {"train": _train, "reproduce": _reproduce, "report": _report, "eval": _eval,
            "baselines": _baselines, "robustness": _robustness, "cycle": _cycle,
            "render": _render, "picture": _picture, "view": _view}


def main(argv: list[str] | None = None) -> int:
    parser = cli_options.build_parser(__doc__.splitlines()[0])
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
    return COMMANDS[args.command](args)


if __name__ == "__main__":
    sys.exit(main())
