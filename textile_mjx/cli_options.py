"""The command line's options: one sub-parser per command of :mod:`textile_mjx.cli`.

:func:`build_parser` gives the whole parser; ``args.command`` is the command's name (the
functions that run them are ``textile_mjx.cli.COMMANDS``). What each option does:
``docs/usage.md``.
"""

from __future__ import annotations

import argparse

from textile_mjx.experiments import EXPERIMENTS

__all__ = ["build_parser", "devices"]


def devices(text: str) -> int | str:
    """``--devices``: an integer, or any other word as given (``all``; ``run.devices`` names
    the valid values of a wrong one)."""
    return int(text) if text.lstrip("-").isdigit() else text


def _add_train(sub) -> None:
    train = sub.add_parser("train", help="train one of the paper's experiments")
    train.add_argument("exp", help=f"one of: {', '.join(EXPERIMENTS)}")
    train.add_argument("--seeds", type=int, default=None, help="seeds trained together (vmap)")
    train.add_argument("--steps", type=int, default=None, help="env steps per seed")
    train.add_argument("--devices", type=devices, default=None,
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


def _add_reproduce(sub) -> None:
    rep = sub.add_parser("reproduce", help="the whole paper: train, evaluate, baselines, report")
    rep.add_argument("--seeds", type=int, default=5, help="seeds per experiment (vmapped)")
    rep.add_argument("--profile", default="auto",
                     help="experiments/profiles/<name>.toml: gpu, cpu, paper, none, auto "
                     "(the device's)")
    rep.add_argument("--out", default="reproduce",
                     help="the folder: the report, and the runs under OUT/runs")
    rep.add_argument("--set", action="append", default=[], metavar="SECTION.KEY=VALUE",
                     help="override a config value of every experiment (wins over the profile)")
    rep.add_argument("--experiments", default=",".join(EXPERIMENTS),
                     help="comma-separated experiments (default: the twelve)")
    rep.add_argument("--episodes", type=int, default=100,
                     help="held-out spools per seed and for the baselines")
    rep.add_argument("--no-native", action="store_true", help="skip the native-MuJoCo replay")
    rep.add_argument("--no-baselines", action="store_true", help="skip the baselines' planners "
                     "(they do not depend on the profile: one reproduce of them serves both)")
    rep.add_argument("--workers", type=int, default=None, help="processes of the native "
                     "replay and RRT-Connect (default: every core when more than two; 0: none)")
    rep.add_argument("--jobs", type=int, default=None, help="experiments training at once, "
                     "a process each (default: all on an accelerator, 1 on a CPU)")
    rep.add_argument("--no-progress", action="store_true", help="no progress bars")


def _add_report(sub) -> None:
    rep = sub.add_parser("report", help="figures, tables and claims of the trained runs")
    rep.add_argument("--runs-dir", default="runs", help="where the runs are")
    rep.add_argument("--out", default="report", help="the report folder to write")
    rep.add_argument("--episodes", type=int, default=100,
                     help="held-out episodes per seed when evaluating a run without eval.json")
    rep.add_argument("--no-eval", action="store_true",
                     help="do not evaluate runs that lack eval.json (they stay out of the "
                          "evaluation-based figures and tables)")
    rep.add_argument("--protocol", choices=("paper", "ours"), default="ours",
                     help="the protocol the runs were trained under: paper (--profile paper) or "
                          "ours (the experiment files); it names the claims' tally line")
    rep.add_argument("--beside", action="append", default=[], metavar="PROTOCOL=DIR",
                     help="evaluated runs of another protocol, whose claims are shown beside "
                          "these (e.g. --beside ours=runs/gpu); repeatable")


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


def _add_baselines(sub) -> None:
    bl = sub.add_parser("baselines", help="straight-line IK, trajectory optimisation and "
                        "RRT-Connect on the held-out spools")
    bl.add_argument("--episodes", type=int, default=100, help="held-out episodes")
    bl.add_argument("--planners", default="straight_line,via_point,trajopt,rrt_connect",
                    help="comma-separated: straight_line, via_point, trajopt, rrt_connect")
    bl.add_argument("--env", default="reach_em", help="env whose IK, rules and weights are used")
    bl.add_argument("--experiment", default=None, metavar="EXP",
                    help="plan in the env of this experiment instead (its env and env config: "
                    "e.g. layout_em_sac, every query in its own held-out layout)")
    bl.add_argument("--iterations", type=int, default=None,
                    help="trajectory optimisation iterations (default 150)")
    bl.add_argument("--rrt-time-limit", type=float, default=1.0,
                    help="RRT-Connect budget per query [s]")
    bl.add_argument("--no-native", action="store_true", help="skip the native-MuJoCo replay")
    bl.add_argument("--policies", nargs="*", default=[], metavar="RUN_DIR",
                    help="trained runs whose policies are timed the same way")
    bl.add_argument("--out", default="runs/baselines.json", help="the JSON file to write")


def _add_robustness(sub) -> None:
    rob = sub.add_parser("robustness", help="trained policies under sensing and actuation "
                         "noise, moved obstacles and spools outside Region 1")
    rob.add_argument("run_dirs", nargs="+", metavar="RUN_DIR", help="runs/<exp>/<run-id>")
    rob.add_argument("--episodes", type=int, default=50, help="held-out spools per level")
    rob.add_argument("--draws", type=int, default=4, help="moved-obstacle layouts per level")
    rob.add_argument("--seed-index", type=int, nargs="+", default=[0],
                     help="which of each run's seeds (policies) to test")
    rob.add_argument("--out", default="runs/robustness.json", help="the JSON file to write")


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


def _add_picture(sub) -> None:
    pic = sub.add_parser("picture", help="offscreen render of the cell to a PNG")
    pic.add_argument("--out", default="docs/cell.png")


def _add_view(sub) -> None:
    sub.add_parser("view", help="open the MuJoCo viewer on the cell (needs a display)")


def build_parser(description: str) -> argparse.ArgumentParser:
    """The parser of every command; ``args.command`` names the one given."""
    parser = argparse.ArgumentParser(prog="textile_mjx", description=description)
    sub = parser.add_subparsers(dest="command", required=True)
    for add in (_add_train, _add_reproduce, _add_report, _add_eval, _add_baselines, _add_robustness,
                _add_cycle, _add_render, _add_picture, _add_view):
        add(sub)
    return parser
