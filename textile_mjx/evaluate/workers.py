"""Worker processes for the CPU parts of an evaluation: the native-MuJoCo replay of episodes.

The native replay (:func:`textile_mjx.evaluate.replay.native_replay`) is plain MuJoCo on one
core per episode, independent across episodes, while the rollouts run on the accelerator; so
on a machine with more than :data:`SERIAL_CORES` cores the episodes of each seed are replayed
in a pool of ``spawn`` processes (each loads the cell once and keeps one ``MjData``; JAX, if
a worker imports it, is held to the CPU), the next seed's rollout running meanwhile. The
results are gathered in episode order, so ``eval.json`` is the one the serial replay writes.

:func:`pool` makes the executor (None: replay in this process); :func:`replay_chunks` is what
a worker runs.
"""

from __future__ import annotations

import multiprocessing
import os
from concurrent.futures import Executor, ProcessPoolExecutor

__all__ = ["CHUNK", "SERIAL_CORES", "chunks", "default_workers", "pool", "replay_chunks"]

#: at most this many cores: the replay stays in the evaluating process (the cores are busy
#: with JAX already and a pool's start-up would cost more than it saves)
SERIAL_CORES = 2

#: episodes per task sent to a worker
CHUNK = 4

_CELLS: dict = {}  # per worker process: cell path -> (Scene, MjData)


def default_workers() -> int:
    """Worker processes for this machine: every core when more than :data:`SERIAL_CORES`,
    else 0 (in-process)."""
    cores = os.cpu_count() or 1
    return cores if cores > SERIAL_CORES else 0


def _cpu_only() -> None:
    os.environ["JAX_PLATFORMS"] = "cpu"  # a worker never takes the accelerator


def pool(workers: int | None = None) -> Executor | None:
    """A process pool of ``workers`` processes (None: :func:`default_workers`); None for 0 or
    1 (the replay then runs in the calling process). The caller shuts it down."""
    workers = default_workers() if workers is None else int(workers)
    if workers <= 1:
        return None
    return ProcessPoolExecutor(workers, mp_context=multiprocessing.get_context("spawn"),
                               initializer=_cpu_only)


def chunks(n: int, size: int | None = None) -> list[range]:
    """``range(n)`` cut into consecutive ranges of ``size`` (default :data:`CHUNK`; the last
    one shorter).

    Example:
        >>> chunks(10, 4)
        [range(0, 4), range(4, 8), range(8, 10)]
    """
    size = CHUNK if size is None else size
    return [range(a, min(a + size, n)) for a in range(0, n, size)]


def replay_chunks(cell_path: str, ro, collisions: list[bool], indices: range,
                  resolution: float, tol: float, seed_index: int,
                  obstacle_geoms: list[int]) -> list[tuple[dict, list[dict]]]:
    """The native replay (:func:`textile_mjx.evaluate.replay._native_episode`) of episodes
    ``indices`` of rollouts ``ro`` (JAX collision flags ``collisions``, one per episode):
    ``[(native record, disagreements), ...]`` in order."""
    import mujoco

    from textile_mjx import scene
    from textile_mjx.evaluate.replay import _native_episode

    if cell_path not in _CELLS:
        cell = scene.load_scene(cell_path)
        _CELLS[cell_path] = (cell, mujoco.MjData(cell.model))
    cell, data = _CELLS[cell_path]
    return [_native_episode(cell, {"collision": collisions[i]}, ro, i, resolution, tol, data,
                            seed_index, obstacle_geoms) for i in indices]
