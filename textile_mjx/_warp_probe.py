"""Quiet MJX's probe for its optional Warp backend, and nothing else.

On its first import, ``mujoco.mjx.warp`` (mujoco-mjx 3.17, imported by ``mujoco.mjx`` itself)
tries ``import warp`` and, where Warp is not installed, prints
``Failed to import warp: No module named 'warp'`` and
``Failed to import mujoco_warp: No module named 'warp'`` to stdout. :func:`install` (called by
``textile_mjx/__init__``, so it costs nothing until MJX loads) puts a finder on ``sys.meta_path``
that runs that one module with stdout captured and writes back every line but those two.
Exceptions pass through unchanged, and a Warp that is installed but fails to load still says so.

Example:
    >>> from textile_mjx import _warp_probe
    >>> _warp_probe.drop_probe_lines("Failed to import warp: No module named 'warp'\\nother\\n")
    'other\\n'
"""

from __future__ import annotations

import contextlib
import importlib.abc
import importlib.machinery
import io
import re
import sys

__all__ = ["MODULE", "drop_probe_lines", "install"]

#: The module whose import prints the probe's lines.
MODULE = "mujoco.mjx.warp"
_PROBE = re.compile(r"Failed to import (warp|mujoco_warp): No module named 'warp'\n?")


def drop_probe_lines(text: str) -> str:
    """``text`` without the lines of the Warp probe (a Warp that is absent); the rest as is."""
    return "".join(line for line in text.splitlines(keepends=True) if not _PROBE.fullmatch(line))


class _QuietLoader(importlib.abc.Loader):
    """``loader``, with the module's stdout filtered by :func:`drop_probe_lines`."""

    def __init__(self, loader):
        self._loader = loader

    def __getattr__(self, name):
        return getattr(self._loader, name)

    def create_module(self, spec):
        return self._loader.create_module(spec)

    def exec_module(self, module):
        out = io.StringIO()
        try:
            with contextlib.redirect_stdout(out):
                self._loader.exec_module(module)
        finally:
            sys.stdout.write(drop_probe_lines(out.getvalue()))


class _ProbeFinder(importlib.abc.MetaPathFinder):
    """Finds :data:`MODULE` as the path finder does, with a :class:`_QuietLoader`; once."""

    def find_spec(self, name, path, target=None):
        if name != MODULE:
            return None
        sys.meta_path.remove(self)
        spec = importlib.machinery.PathFinder.find_spec(name, path, target)
        if spec is not None and spec.loader is not None:
            spec.loader = _QuietLoader(spec.loader)
        return spec


def install() -> None:
    """Quiet the probe when :data:`MODULE` is first imported (nothing if it already was)."""
    if MODULE not in sys.modules and not any(isinstance(f, _ProbeFinder) for f in sys.meta_path):
        sys.meta_path.insert(0, _ProbeFinder())
