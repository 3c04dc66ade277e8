"""textile_mjx: MuJoCo/JAX deep-RL path planning for a 6-DOF textile robotic arm.

Public modules:
    scene   the MJCF cell, named ids and task constants (A, B, C, regions, Table 2 limits)
    native  native-MuJoCo references: collision queries, a mink IK path follower
    render  offscreen pictures of the cell
    envs, ik, costs, collision   the batched environment and its pieces
    agents, optim, experiments, train   trainers, optimizers, the twelve experiments, the runner

``textile_mjx.load_policy(path)`` loads a trained policy (:func:`textile_mjx.train.load_policy`);
``textile_mjx.enable_compile_cache()`` keeps compiled programs on disk for the next process
(:mod:`textile_mjx.compile_cache`; the command line and the tests switch it on themselves).
"""

import os as _os

from textile_mjx import _warp_probe

__version__ = "0.1.0"

# On the CPU, jaxlib's eigh and Cholesky call LAPACK from scipy's OpenBLAS, whose worker threads
# busy-wait. On K-FAC's small factors (a few hundred rows) one thread is faster, and much faster
# when other processes share the cores (BENCHMARKS.md, "OpenBLAS threads"). It must be set before
# OpenBLAS loads (the first import of scipy); an OPENBLAS_NUM_THREADS already set wins.
_os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

# MJX prints a line per missing optional Warp backend when it loads; see textile_mjx._warp_probe.
_warp_probe.install()


def __getattr__(name):
    if name == "load_policy":
        from textile_mjx.train import load_policy

        return load_policy
    if name == "enable_compile_cache":
        from textile_mjx.compile_cache import enable_compile_cache

        return enable_compile_cache
    raise AttributeError(f"module 'textile_mjx' has no attribute {name!r}")
