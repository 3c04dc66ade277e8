"""Saved programs: a second program object (as in a new process) loads the exported module
instead of tracing, with the same outputs; another key, signature or switched-off cache traces."""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from textile_mjx import compile_cache
from textile_mjx.saved_programs import SavedProgram


class Pair(NamedTuple):
    a: jax.Array
    b: jax.Array


TRACES = []


def step(state: Pair, scale):
    TRACES.append(1)  # runs only while tracing
    return Pair(state.b, state.a * scale["s"] + jnp.sin(state.b)), {"sum": jnp.sum(state.a)}


@pytest.fixture
def folder(tmp_path, monkeypatch):
    monkeypatch.setattr(compile_cache, "folder", lambda: tmp_path)
    TRACES.clear()
    return tmp_path


def _args(n=3):
    return Pair(jnp.arange(n, dtype=jnp.float32), jnp.ones(n)), {"s": jnp.float32(2.0)}


def test_a_new_program_object_loads_instead_of_tracing(folder):
    want = jax.jit(step)(*_args())
    TRACES.clear()
    first = SavedProgram(step, "step", "k1")(*_args())
    assert len(TRACES) == 1 and len(list((folder / "programs").glob("step-*.jaxexport"))) == 1
    second = SavedProgram(step, "step", "k1")(*_args())
    assert len(TRACES) == 1  # loaded from the file: not traced
    for got in (first, second):
        assert isinstance(got[0], Pair)
        jax.tree_util.tree_map(np.testing.assert_array_equal, got, want)


def test_another_key_or_signature_traces_and_writes_its_own_file(folder):
    SavedProgram(step, "step", "k1")(*_args())
    SavedProgram(step, "step", "k2")(*_args())
    SavedProgram(step, "step", "k1")(*_args(4))
    assert len(TRACES) == 3
    assert len(list((folder / "programs").glob("step-*.jaxexport"))) == 3


def test_donated_state_and_unsaved_modes(folder, monkeypatch):
    prog = SavedProgram(step, "step", "k1", donate_argnums=(0,))
    state, scale = jax.device_put(_args(), jax.devices()[0])  # committed, as its outputs are
    out, _ = prog(state, scale)
    a, b = np.asarray(out.a), np.asarray(out.b)
    out2, _ = prog(out, scale)  # the compiled program runs again on its own (donated) output
    assert prog._cache_size() == 1 and state.a.is_deleted()
    np.testing.assert_allclose(out2.b, a * 2 + np.sin(b), rtol=1e-6)
    want = jax.jit(step)(*_args())
    got = [SavedProgram(step, "step", None)(*_args())]  # no key: plain jit, nothing written
    monkeypatch.setattr(compile_cache, "folder", lambda: None)
    got.append(SavedProgram(step, "step", "k9")(*_args()))  # cache off: plain jit
    assert len(list((folder / "programs").glob("step-*.jaxexport"))) == 1
    for g in got:
        jax.tree_util.tree_map(np.testing.assert_array_equal, g, want)


def test_an_unreadable_file_is_a_named_error(folder):
    SavedProgram(step, "step", "k1")(*_args())
    (path,) = (folder / "programs").glob("step-*.jaxexport")
    path.write_bytes(b"not a program")
    with pytest.raises(RuntimeError, match="delete the file"):
        SavedProgram(step, "step", "k1")(*_args())
