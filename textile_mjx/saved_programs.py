"""Traced programs kept on disk (``jax.export``), so that a process that runs a program again
neither traces nor compiles it: the StableHLO comes from disk, the executable from the
persistent compile cache (:mod:`textile_mjx.compile_cache`).

:class:`SavedProgram` wraps a function of pytrees. Called, it flattens its arguments; for each
new signature (tree structure, shapes and dtypes) it loads ``<name>-<key>.jaxexport`` from
``<compile cache folder>/programs/``, or traces the function, exports it and writes the file;
then it runs the exported module under ``jax.jit`` and rebuilds the output pytree. The key
hashes the program's own key (e.g. the experiment's configs), the signature, this package's
source and MJCF files, the versions of jax, jaxlib, brax, flax, optax and mujoco, the device
kind and JAX's numerics flags: a change to any of them traces anew.

With the compile cache off there is no folder, and a :class:`SavedProgram` is plain ``jax.jit``.

Example:
    >>> import jax.numpy as jnp
    >>> from textile_mjx.saved_programs import SavedProgram
    >>> double = SavedProgram(lambda t: {"y": 2 * t["x"]}, "double", "doctest")
    >>> float(double({"x": jnp.ones(())})["y"])
    2.0
"""

from __future__ import annotations

import functools
import hashlib
import importlib.metadata
import os
import pickle
import tempfile
from pathlib import Path

import jax

from textile_mjx import compile_cache

__all__ = ["FORMAT", "KEEP", "SavedProgram", "source_hash"]

#: Bumped when the file layout changes (old files are then never read).
FORMAT = 1
#: Saved programs kept per folder (the least recently written go first; a few hundred kB each).
KEEP = 256
_PACKAGES = ("jax", "jaxlib", "brax", "flax", "optax", "mujoco", "mujoco-mjx")
_ROOT = Path(__file__).resolve().parent


@functools.cache
def source_hash() -> str:
    """SHA-256 over this package's ``.py`` files and the MJCF files beside it."""
    h = hashlib.sha256()
    files = sorted(_ROOT.rglob("*.py")) + sorted((_ROOT.parent / "mjcf").glob("*.xml"))
    for path in files:
        h.update(str(path.relative_to(_ROOT.parent)).encode())
        h.update(path.read_bytes())
    return h.hexdigest()


@functools.cache
def _stack() -> str:
    versions = []
    for name in _PACKAGES:
        try:
            versions.append(f"{name}={importlib.metadata.version(name)}")
        except importlib.metadata.PackageNotFoundError:
            versions.append(f"{name}=-")
    return ";".join(versions)


def _flags() -> str:
    c = jax.config
    return (f"x64={c.jax_enable_x64};matmul={c.jax_default_matmul_precision};"
            f"device={jax.devices()[0].device_kind}")


class SavedProgram:
    """``fn(*args) -> out`` (pytrees of arrays) as a saved, exported program (module docstring).

    Args:
        fn: the function, traceable by ``jax.jit``.
        name: the program's name (the file name's start and the jitted function's name).
        key: everything else the program depends on (a string: e.g. the experiment's
            configs); ``None``: not saved, plain ``jax.jit``.
        donate_argnums: the arguments whose buffers the program may reuse (as ``jax.jit``'s).
    """

    def __init__(self, fn, name: str, key: str | None, donate_argnums: tuple[int, ...] = ()):
        self.fn, self.name, self.key, self.donate_argnums = fn, name, key, donate_argnums
        self._runs: dict = {}  # signature -> (jitted call, output tree)
        self._plain = jax.jit(fn, donate_argnums=donate_argnums)

    def __call__(self, *args):
        folder = compile_cache.folder()
        if folder is None or self.key is None:
            return self._plain(*args)
        leaves, in_tree = jax.tree_util.tree_flatten(args)
        avals = tuple(jax.ShapeDtypeStruct(x.shape, x.dtype) for x in leaves)
        signature = (in_tree, avals)
        if signature not in self._runs:
            donated = self._donated_leaves(args)
            self._runs[signature] = self._load_or_export(folder / "programs", in_tree, avals,
                                                         donated)
        call, out_tree = self._runs[signature]
        return jax.tree_util.tree_unflatten(out_tree, call(*leaves))

    def lower(self, *args):
        """``jax.jit(fn).lower(*args)``: the program as traced now (for its size)."""
        return jax.jit(self.fn).lower(*args)

    def _cache_size(self) -> int:
        """How many executables the program compiled (or loaded) in this process."""
        if compile_cache.folder() is None or self.key is None:
            return self._plain._cache_size()
        return sum(call._cache_size() for call, _ in self._runs.values())

    def _path(self, folder: Path, in_tree, avals) -> Path:
        text = "\n".join([str(FORMAT), self.name, self.key, str(in_tree),
                          ";".join(f"{a.shape}{a.dtype}" for a in avals), source_hash(),
                          _stack(), _flags()])
        return folder / f"{self.name}-{hashlib.sha256(text.encode()).hexdigest()[:32]}.jaxexport"

    def _donated_leaves(self, args) -> tuple[int, ...]:
        """The flat indices of the leaves of the donated arguments."""
        out, start = [], 0
        for i, arg in enumerate(args):
            n = len(jax.tree_util.tree_leaves(arg))
            if i in self.donate_argnums:
                out += range(start, start + n)
            start += n
        return tuple(out)

    def _load_or_export(self, folder: Path, in_tree, avals, donated: tuple[int, ...]):
        path = self._path(folder, in_tree, avals)
        try:
            saved = pickle.loads(path.read_bytes())
        except FileNotFoundError:
            exported, out_tree = self._export(in_tree, avals)
            _write(path, pickle.dumps({"exported": exported.serialize(), "out_tree": out_tree}))
        except Exception as err:  # noqa: BLE001  (named, with the way out)
            raise RuntimeError(f"unreadable saved program {path} ({err}); delete the file and "
                               "run again") from err
        else:
            exported, out_tree = jax.export.deserialize(saved["exported"]), saved["out_tree"]

        def run(*leaves):
            return exported.call(*leaves)

        run.__name__ = run.__qualname__ = self.name
        return jax.jit(run, donate_argnums=donated), out_tree

    def _export(self, in_tree, avals):
        out_tree = []

        def flat(*leaves):
            out = self.fn(*jax.tree_util.tree_unflatten(in_tree, leaves))
            out_leaves, tree = jax.tree_util.tree_flatten(out)
            out_tree.append(tree)
            return out_leaves

        flat.__name__ = flat.__qualname__ = self.name
        exported = jax.export.export(jax.jit(flat))(*avals)
        return exported, out_tree[0]


def _write(path: Path, data: bytes) -> None:
    """Write ``data`` to ``path`` whole or not at all (another process may read it meanwhile),
    then delete the oldest saved programs beyond :data:`KEEP`."""
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.")
    with os.fdopen(fd, "wb") as fh:
        fh.write(data)
    os.replace(tmp, path)
    saved = sorted(path.parent.glob("*.jaxexport"), key=_mtime)
    for old in saved[:-KEEP]:
        old.unlink(missing_ok=True)


def _mtime(path: Path) -> float:
    try:
        return path.stat().st_mtime
    except FileNotFoundError:  # deleted by another process meanwhile
        return 0.0
