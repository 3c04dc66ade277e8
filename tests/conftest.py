"""Fixtures shared by the test modules; the persistent compile cache switched on.

The suite uses the per-user compile cache of every entry point (:mod:`textile_mjx.compile_cache`;
``JAX_COMPILATION_CACHE_DIR`` or ``TEXTILE_MJX_COMPILE_CACHE=0`` as anywhere else), one folder
for all the workers and the subprocesses they start: a program compiled once (a resumed training
run, the subprocess of the kill -9 test, another worker's env step) is loaded, not compiled again.

The tests compile at XLA's default optimisation level. ``--xla_backend_optimization_level=0``
compiles faster (the whole suite on two cores: 2092 s -> 1461 s), but at that level the CPU
backend gives NaN for the vmapped gradient of ``collision.clearance`` on about a third of random
arm configurations (its unbatched gradient, and the vmapped one at the default level, are
finite), and test_clearance.py fails.
"""

import os

import pytest

from textile_mjx import scene
from textile_mjx.compile_cache import enable_compile_cache

_FOLDER = enable_compile_cache()  # before any test compiles
if _FOLDER is not None:  # the subprocesses that tests start (scripts too) share it
    os.environ["JAX_COMPILATION_CACHE_DIR"] = str(_FOLDER)


@pytest.fixture(scope="session")
def cell():
    """The loaded textile cell (``scene.load_scene`` is cached, so this is one object)."""
    return scene.load_scene()
