"""JAX's persistent compilation cache, on by default: compiled programs kept on disk.

A second process that builds the same program (same HLO, compile options, jax/jaxlib and
device) loads the executable from disk instead of compiling it again.

Where it lives, first match wins:

1. ``$JAX_COMPILATION_CACHE_DIR`` when set (JAX's own variable; the folder as given);
2. ``$XDG_CACHE_HOME/textile_mjx/xla/<key>``, else ``~/.cache/textile_mjx/xla/<key>``, where
   ``<key>`` names the jax and jaxlib versions and the device kind (``jax-0.10.2_jaxlib-0.10.2_
   cpu``, ``..._NVIDIA_H100_80GB_HBM3``), so caches of different stacks never mix.

``TEXTILE_MJX_COMPILE_CACHE=0`` (or ``off``/``false``/``no``) switches it off. Processes share
the folder safely: reads and writes go through a file lock (JAX's LRU cache with a size cap,
:data:`MAX_BYTES`, the least recently used entries going first; a process outside this package
that writes to the folder needs ``JAX_COMPILATION_CACHE_MAX_SIZE`` set too, as children of
this one inherit). Clearing it is deleting the
folder. :func:`stats` counts this process's requests, hits and writes (JAX's monitoring events).

Example:
    >>> from textile_mjx import compile_cache
    >>> folder = compile_cache.enable_compile_cache()
    >>> folder is None or folder.is_dir()
    True
    >>> compile_cache.stats()._fields
    ('requests', 'hits', 'written')
"""

from __future__ import annotations

import os
import re
import threading
from pathlib import Path
from typing import NamedTuple

import jax

__all__ = ["MAX_BYTES", "OFF_VARIABLE", "CacheStats", "cache_key", "default_folder",
           "enable_compile_cache", "folder", "stats"]

#: The environment variable that switches the cache off (``0``, ``off``, ``false``, ``no``).
OFF_VARIABLE = "TEXTILE_MJX_COMPILE_CACHE"
#: Size cap of the cache folder [bytes]; past it the least recently used entries are deleted.
MAX_BYTES = 8 * 2**30
#: Programs that compile faster than this [s] are not written (their disk entry would cost
#: about what compiling them does; ``$JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS`` overrides).
MIN_COMPILE_S = 0.2

_EVENTS = {"/jax/compilation_cache/compile_requests_use_cache": "requests",
           "/jax/compilation_cache/cache_hits": "hits",
           "/jax/compilation_cache/cache_misses": "written"}
_lock = threading.Lock()
_counts = dict.fromkeys(_EVENTS.values(), 0)
_state: dict = {"listening": False, "folder": None}


class CacheStats(NamedTuple):
    """This process's compilations that used the persistent cache."""

    requests: int  # programs looked up in the cache (every program compiled or loaded)
    hits: int  # loaded from the cache instead of compiled
    written: int  # compiled and written to it (those that took at least MIN_COMPILE_S)


def _off() -> bool:
    return os.environ.get(OFF_VARIABLE, "").strip().lower() in ("0", "off", "false", "no")


def cache_key() -> str:
    """``jax-<v>_jaxlib-<v>_<device kind>`` of the default backend (initialises it)."""
    import jaxlib

    kind = jax.devices()[0].device_kind
    return re.sub(r"[^A-Za-z0-9.+-]+", "_",
                  f"jax-{jax.__version__}_jaxlib-{jaxlib.__version__}_{kind}")


def default_folder() -> Path:
    """The per-user folder (XDG cache convention) for this jax, jaxlib and device kind."""
    base = os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache"
    return Path(base) / "textile_mjx" / "xla" / cache_key()


def _count(event: str, **_kwargs) -> None:
    name = _EVENTS.get(event)
    if name is not None:
        with _lock:
            _counts[name] += 1


def enable_compile_cache(path: str | os.PathLike | None = None) -> Path | None:
    """Switch the persistent compilation cache on for this process; returns its folder, or
    ``None`` when :data:`OFF_VARIABLE` switches it off (the cache is then disabled).

    ``path`` overrides :func:`default_folder`; ``$JAX_COMPILATION_CACHE_DIR`` overrides both.
    Call it before the first compilation: JAX opens the cache once, at the first program it
    compiles, and keeps that folder for the life of the process. Safe to call again.
    """
    if _off():
        jax.config.update("jax_enable_compilation_cache", False)
        _state["folder"] = None
        return None
    chosen = Path(os.environ.get("JAX_COMPILATION_CACHE_DIR") or path or default_folder())
    chosen = chosen.expanduser().resolve()
    chosen.mkdir(parents=True, exist_ok=True)
    jax.config.update("jax_enable_compilation_cache", True)
    jax.config.update("jax_compilation_cache_dir", str(chosen))
    jax.config.update("jax_compilation_cache_max_size", MAX_BYTES)
    # processes started from this one (scripts, workers) keep the cap, and with it the lock
    # and the access times that the eviction of every sharing process reads
    os.environ.setdefault("JAX_COMPILATION_CACHE_MAX_SIZE", str(MAX_BYTES))
    if "JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS" not in os.environ:  # JAX's own wins
        jax.config.update("jax_persistent_cache_min_compile_time_secs", MIN_COMPILE_S)
    if not _state["listening"]:
        jax.monitoring.register_event_listener(_count)
        _state["listening"] = True
    _state["folder"] = chosen
    return chosen


def folder() -> Path | None:
    """The folder :func:`enable_compile_cache` chose (``None``: not enabled, or off)."""
    return _state["folder"]


def stats() -> CacheStats:
    """Requests, hits and writes of this process since the cache was enabled."""
    with _lock:
        return CacheStats(_counts["requests"], _counts["hits"], _counts["written"])
