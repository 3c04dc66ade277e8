"""Benchmarks (``python -m textile_mjx.bench``): registered sections written to BENCHMARKS.md.

A benchmark is a function ``fn(quick: bool) -> Section`` registered with :func:`register`. Each
run writes one block per (benchmark, device kind) between markers, so a GPU run replaces its own
block and leaves the CPU block (and other benchmarks) alone.

Example:
    >>> from textile_mjx import bench
    >>> text = bench.merge("", "ik", "cpu", "## ik\\n")
    >>> "<!-- bench:ik:cpu -->" in text
    True
"""

from __future__ import annotations

import datetime
import os
import platform
import re
import sys
from collections.abc import Callable
from dataclasses import dataclass, field

__all__ = [
    "REGISTRY",
    "Section",
    "best_time",
    "device_kind",
    "machine_lines",
    "merge",
    "register",
    "render",
    "time_compiled",
]


@dataclass
class Section:
    """A benchmark's result: a markdown table (``header`` + ``rows``) and free-form notes."""

    title: str
    header: list[str]
    rows: list[list[str]]
    notes: list[str] = field(default_factory=list)


REGISTRY: dict[str, Callable[[bool], Section]] = {}


def register(name: str):
    """Decorator registering ``fn(quick) -> Section`` under ``name``."""

    def deco(fn):
        REGISTRY[name] = fn
        return fn

    return deco


def time_compiled(fn, args, repeats: int) -> tuple[float, float]:
    """(best seconds per call, XLA compile seconds) of ``jax.jit(fn)(*args)``, after a warm-up."""
    import time

    import jax

    t0 = time.perf_counter()
    compiled = jax.jit(fn).lower(*args).compile()
    compile_s = time.perf_counter() - t0
    return best_time(compiled, args, repeats), compile_s


def best_time(fn, args, repeats: int) -> float:
    """Best seconds per call of an already compiled ``fn(*args)``, after one warm-up call."""
    import time

    import jax

    jax.block_until_ready(fn(*args))
    best = float("inf")
    for _ in range(repeats):
        t0 = time.perf_counter()
        jax.block_until_ready(fn(*args))
        best = min(best, time.perf_counter() - t0)
    return best


def device_kind() -> str:
    """``"cpu"`` or the accelerator's kind, e.g. ``"gpu-nvidia-h100-80gb-hbm3"`` (a marker key)."""
    import jax

    d = jax.devices()[0]
    if d.platform == "cpu":
        return "cpu"
    return re.sub(r"[^a-z0-9]+", "-", f"{d.platform} {d.device_kind}".lower()).strip("-")


def _cpu_model() -> str:
    try:
        with open("/proc/cpuinfo") as f:
            for line in f:
                if line.startswith("model name"):
                    return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or "unknown CPU"


def machine_lines() -> list[str]:
    """Machine, date, command and versions, as markdown bullet lines."""
    import jax

    devs = ", ".join(sorted({f"{d.platform}:{d.device_kind}" for d in jax.devices()}))
    spec = getattr(sys.modules.get("__main__"), "__spec__", None)  # the module run with -m
    prog = spec.name.removesuffix(".__main__") if spec else "textile_mjx.bench"
    return [
        f"- machine: {_cpu_model()}, {os.cpu_count()} cores; devices: {devs}",
        f"- date: {datetime.datetime.now(datetime.UTC).strftime('%Y-%m-%d %H:%M UTC')}",
        f"- command: `python -m {prog} {' '.join(sys.argv[1:])}`".replace("  ", " "),
        f"- python {platform.python_version()}, jax {jax.__version__}",
        "- load average at start (1/5/15 min): " + " / ".join(f"{x:.1f}" for x in os.getloadavg()),
    ]


def render(section: Section) -> str:
    """Markdown of one section (title, machine lines, table, notes)."""
    lines = [f"## {section.title}", "", *machine_lines(), ""]
    lines.append("| " + " | ".join(section.header) + " |")
    lines.append("|" + "---|" * len(section.header))
    lines += ["| " + " | ".join(r) + " |" for r in section.rows]
    if section.notes:
        lines += ["", *[f"- {n}" for n in section.notes]]
    return "\n".join(lines) + "\n"


def merge(document: str, name: str, kind: str, block: str) -> str:
    """Insert or replace the ``name``/``kind`` block of ``document`` (BENCHMARKS.md text)."""
    start, end = f"<!-- bench:{name}:{kind} -->", f"<!-- /bench:{name}:{kind} -->"
    wrapped = f"{start}\n{block}{end}\n"
    pattern = re.compile(re.escape(start) + r".*?" + re.escape(end) + r"\n?", re.S)
    if pattern.search(document):
        return pattern.sub(lambda _: wrapped, document)
    if not document.strip():
        document = "# Benchmarks\n\nWritten by `make bench` (`python -m textile_mjx.bench`).\n"
    return document.rstrip("\n") + "\n\n" + wrapped
