"""``python -m textile_mjx.bench [--only NAME ...] [--out BENCHMARKS.md] [--quick]``."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from textile_mjx import bench
from textile_mjx.bench import accuracy as _accuracy  # noqa: F401  (registers "accuracy")
from textile_mjx.bench import compile as _compile  # noqa: F401  (registers "compile")
from textile_mjx.bench import env as _env  # noqa: F401  (registers "env")
from textile_mjx.bench import ik as _ik  # noqa: F401  (registers "ik")
from textile_mjx.bench import kfac as _kfac  # noqa: F401  (registers "kfac")
from textile_mjx.bench import step_bytes as _step_bytes  # noqa: F401  (registers "step_bytes")
from textile_mjx.bench import training as _training  # noqa: F401  (registers "training")
from textile_mjx.compile_cache import enable_compile_cache

#: benchmarks that run only when named with --only (full training runs take long)
OPT_IN = ("training", "compile", "kfac")


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m textile_mjx.bench", description=__doc__)
    parser.add_argument("--only", nargs="*", default=None,
                        help="benchmarks to run (default: all but the opt-in training runs)")
    parser.add_argument("--out", default="BENCHMARKS.md", help="markdown file to update")
    parser.add_argument("--quick", action="store_true", help="fewer sizes and repeats")
    args = parser.parse_args(argv)
    names = args.only or sorted(n for n in bench.REGISTRY if n not in OPT_IN)
    unknown = [n for n in names if n not in bench.REGISTRY]
    if unknown:
        parser.error(f"unknown benchmark(s) {unknown}; registered: {sorted(bench.REGISTRY)}")
    print(f"compile cache: {enable_compile_cache() or 'off'}", file=sys.stderr)
    out = Path(args.out)
    doc = out.read_text() if out.exists() else ""
    kind = bench.device_kind()
    for name in names:
        section = bench.REGISTRY[name](args.quick)
        block = bench.render(section)
        doc = bench.merge(doc, name, kind, block)
        out.write_text(doc)
        print(block)
    return 0


if __name__ == "__main__":
    sys.exit(main())
