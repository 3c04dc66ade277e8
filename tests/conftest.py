"""Fixtures shared by the test modules, and a session-wide on-disk cache of compiled programs.

Runs that rebuild a program already compiled in this session (a resumed training run, the
subprocess of the kill -9 test) load it from the cache instead of recompiling.

The tests compile at XLA's default optimisation level. ``--xla_backend_optimization_level=0``
compiles faster (the whole suite on two cores: 2092 s -> 1461 s), but at that level the CPU
backend gives NaN for the vmapped gradient of ``collision.clearance`` on about a third of random
arm configurations (its unbatched gradient, and the vmapped one at the default level, are
finite), and test_clearance.py fails.
"""

import os
import tempfile

import jax
import pytest

_CACHE = os.environ.setdefault("JAX_COMPILATION_CACHE_DIR",
                               tempfile.mkdtemp(prefix="textile_mjx_xla_"))
os.environ.setdefault("JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS", "0.5")
jax.config.update("jax_compilation_cache_dir", _CACHE)
jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.5)

from textile_mjx import scene  # noqa: E402  (after the cache is configured)


@pytest.fixture(scope="session")
def cell():
    """The loaded textile cell (``scene.load_scene`` is cached, so this is one object)."""
    return scene.load_scene()
