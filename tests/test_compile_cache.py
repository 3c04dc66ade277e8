"""The persistent compile cache: where it lives, the off switch, and a second process loading
what the first compiled (counted by JAX's cache events, not timed)."""

from __future__ import annotations

import json
import os
import subprocess
import sys

import jax
import pytest

from textile_mjx import compile_cache, train

# a program that takes a measurable compile (64 unrolled matmul + sine layers), then its stats
_PROGRAM = """
import json, sys
import jax, jax.numpy as jnp
from textile_mjx import compile_cache
folder = compile_cache.enable_compile_cache()

def f(x):
    for i in range(64):
        x = jnp.sin(x @ x.T + i)
    return x

jax.jit(f)(jnp.ones((8, 8))).block_until_ready()
print(json.dumps({"folder": str(folder) if folder else None,
                  **compile_cache.stats()._asdict()}))
"""


def _process(env: dict) -> dict:
    out = subprocess.run([sys.executable, "-c", _PROGRAM], capture_output=True, text=True,
                         env=env, timeout=300, check=True)
    return json.loads(out.stdout.strip().splitlines()[-1])


def _env(**extra) -> dict:
    env = {k: v for k, v in os.environ.items()
           if k not in ("JAX_COMPILATION_CACHE_DIR", compile_cache.OFF_VARIABLE)}
    return {**env, "JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS": "0", **extra}


def test_a_second_process_loads_what_the_first_compiled(tmp_path):
    env = _env(XDG_CACHE_HOME=str(tmp_path / "xdg"))
    first, second = _process(env), _process(env)
    assert first["folder"] == second["folder"]
    assert first["folder"].startswith(str(tmp_path / "xdg" / "textile_mjx" / "xla"))
    assert first["hits"] == 0 and first["written"] >= 1
    assert second["hits"] >= first["written"] and second["written"] == 0


def test_processes_writing_at_once_share_the_folder(tmp_path):
    env = _env(XDG_CACHE_HOME=str(tmp_path / "xdg"))
    procs = [subprocess.Popen([sys.executable, "-c", _PROGRAM], stdout=subprocess.PIPE,
                              stderr=subprocess.PIPE, text=True, env=env) for _ in range(2)]
    outs = [p.communicate(timeout=300) for p in procs]
    assert all(p.returncode == 0 for p in procs)
    assert not any("persistent compilation cache" in err for _, err in outs)  # no failed write
    third = _process(env)
    assert third["hits"] >= 1 and third["written"] == 0


def test_jax_folder_overrides_and_the_off_switch_disables(tmp_path):
    own = tmp_path / "own"
    env = _env(XDG_CACHE_HOME=str(tmp_path / "xdg"), JAX_COMPILATION_CACHE_DIR=str(own))
    assert _process(env)["folder"] == str(own.resolve())
    assert any(own.iterdir())  # the entry went where JAX's variable said
    assert not (tmp_path / "xdg").exists()
    off = _process({**env, compile_cache.OFF_VARIABLE: "0"})
    assert off == {"folder": None, "requests": 0, "hits": 0, "written": 0}


def test_default_folder_follows_xdg_and_names_the_stack(tmp_path, monkeypatch):
    import jaxlib

    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path))
    folder = compile_cache.default_folder()
    assert folder.parent == tmp_path / "textile_mjx" / "xla"
    assert jax.__version__ in folder.name and jaxlib.__version__ in folder.name
    kind = jax.devices()[0].device_kind
    assert folder.name.endswith(kind.replace(" ", "_"))
    monkeypatch.delenv("XDG_CACHE_HOME")
    monkeypatch.setenv("HOME", str(tmp_path / "home"))
    home = tmp_path / "home" / ".cache" / "textile_mjx" / "xla"
    assert compile_cache.default_folder().parent == home


def test_run_summary_counts_the_programs_loaded_from_the_cache():
    from textile_mjx import experiments

    exp = experiments.load("em_sac")
    result = train.RunResult(run_dir="runs/em_sac/x", updates=2, env_steps=12_800,
                             final_eval={}, wall_s=9.0,
                             cache=compile_cache.CacheStats(requests=7, hits=5, written=1))
    text = train.summary(exp, result)
    assert "programs: 7, 5 of them loaded from the compile cache, 2 compiled (1 written" in text
    bare = train.summary(exp, result._replace(cache=None))
    assert "compile cache" not in bare


@pytest.mark.skipif(compile_cache.folder() is None, reason="the compile cache is switched off")
def test_children_inherit_the_folder_and_the_size_cap():
    # (conftest enabled the cache: scripts that tests start write entries the eviction can read)
    assert os.environ["JAX_COMPILATION_CACHE_MAX_SIZE"] == str(compile_cache.MAX_BYTES)
    assert os.environ["JAX_COMPILATION_CACHE_DIR"] == str(compile_cache.folder())
