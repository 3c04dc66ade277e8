"""Command line: ``python -m textile_mjx {train,picture,view} ...``.

``train`` validates the experiment name; the trainers are not part of the package yet, so it says
so and exits with status 2 instead of pretending to train.
"""

from __future__ import annotations

import argparse
import os
import sys

__all__ = ["EXPERIMENTS", "main"]

#: The paper's twelve experiments (Section 6.3): base, EA and EM variants of four algorithms.
EXPERIMENTS = tuple(
    f"{variant}{algo}" for variant in ("", "ea_", "em_") for algo in ("ppo", "sac", "ddpg", "td3")
)
NOT_AVAILABLE = 2


def _train(args: argparse.Namespace) -> int:
    if args.exp not in EXPERIMENTS:
        print(f"unknown experiment {args.exp!r}; valid: {', '.join(EXPERIMENTS)}", file=sys.stderr)
        return 1
    print(
        f"training is not available yet: experiment {args.exp!r} is defined by the paper, but the "
        "environment and trainers are not implemented in this version of textile_mjx.",
        file=sys.stderr,
    )
    return NOT_AVAILABLE


def _picture(args: argparse.Namespace) -> int:
    from textile_mjx import render, scene

    try:
        path = render.picture(scene.load_scene(), args.out)
    except render.RenderError as err:
        print(err, file=sys.stderr)
        return 1
    print(f"wrote {path}")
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


def _parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="textile_mjx", description=__doc__.splitlines()[0])
    sub = parser.add_subparsers(dest="command", required=True)
    train = sub.add_parser("train", help="train one of the paper's experiments")
    train.add_argument("exp", help=f"one of: {', '.join(EXPERIMENTS)}")
    train.add_argument("--seeds", type=int, default=1)
    train.add_argument("--steps", type=int, default=None)
    train.set_defaults(func=_train)
    pic = sub.add_parser("picture", help="offscreen render of the cell to a PNG")
    pic.add_argument("--out", default="docs/cell.png")
    pic.set_defaults(func=_picture)
    view = sub.add_parser("view", help="open the MuJoCo viewer on the cell (needs a display)")
    view.set_defaults(func=_view)
    return parser


def main(argv: list[str] | None = None) -> int:
    args = _parser().parse_args(argv)
    return args.func(args)


if __name__ == "__main__":
    sys.exit(main())
