"""``batching.unbatched_on_cpu``: same values as vmap, and no batched LAPACK call on the CPU."""

import re

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from textile_mjx import envs
from textile_mjx.batching import unbatched_on_cpu

ON_CPU = jax.default_backend() == "cpu"


def _lapack_batch_dims(hlo: str, kernel: str) -> list[list[str]]:
    """Operand dims of every ``kernel`` custom call of a compiled HLO text."""
    calls = [line for line in hlo.splitlines() if kernel in line and "custom-call(" in line]
    return [re.search(r"= \(\w+\[([\d,]*)\]", line).group(1).split(",") for line in calls]


def _spd(key, shape):
    a = jax.random.normal(key, (*shape, 4, 4))
    return a @ jnp.swapaxes(a, -1, -2) + 4.0 * jnp.eye(4)


def test_values_equal_vmap_nested_and_with_unbatched_arguments():
    def solve(m, b):  # Cholesky factor and a solve: two outputs, two arguments
        l = jnp.linalg.cholesky(m)
        return l, jax.scipy.linalg.cho_solve((l, True), b)

    f = unbatched_on_cpu(solve)
    m = _spd(jax.random.PRNGKey(0), (2, 3))
    b = jax.random.normal(jax.random.PRNGKey(1), (4,))  # shared by every member
    got = jax.jit(jax.vmap(jax.vmap(f, in_axes=(0, None)), in_axes=(0, None)))(m, b)
    want = jax.vmap(jax.vmap(solve, in_axes=(0, None)), in_axes=(0, None))(m, b)
    for g, w in zip(got, want, strict=True):
        np.testing.assert_allclose(g, w, rtol=1e-5, atol=1e-6)
    np.testing.assert_allclose(f(m[0, 0], b)[1], solve(m[0, 0], b)[1], rtol=1e-6)


@pytest.mark.skipif(not ON_CPU, reason="the CPU LAPACK lowering")
def test_vmapped_cholesky_lowers_to_unbatched_calls_on_cpu():
    m = _spd(jax.random.PRNGKey(0), (3,))
    plain = jax.jit(jax.vmap(jnp.linalg.cholesky)).lower(m).compile().as_text()
    assert [len(d) for d in _lapack_batch_dims(plain, "potrf")] == [3]  # the pattern that hangs
    ours = jax.jit(jax.vmap(unbatched_on_cpu(jnp.linalg.cholesky))).lower(m).compile().as_text()
    dims = _lapack_batch_dims(ours, "potrf")
    assert dims and all(len(d) == 2 for d in dims), dims


@pytest.mark.skipif(not ON_CPU, reason="the CPU LAPACK lowering")
def test_physics_env_batched_step_equals_env_by_env_and_has_no_batched_lapack_call():
    env = envs.make("reach", mode="physics")
    keys = jax.random.split(jax.random.PRNGKey(3), 2)
    actions = jnp.asarray([[1.0, -0.5, 0.2], [-0.3, 0.8, -1.0]])
    vreset, vstep = jax.jit(jax.vmap(env.reset)), jax.jit(jax.vmap(env.step))
    states = vstep(vreset(keys), actions)
    hlo = vstep.lower(vreset(keys), actions).compile().as_text()
    dims = _lapack_batch_dims(hlo, "potrf")
    assert dims and all(len(d) == 2 for d in dims), dims
    one_reset, one_step = jax.jit(env.reset), jax.jit(env.step)
    for i in range(2):
        s = one_step(one_reset(keys[i]), actions[i])
        np.testing.assert_allclose(states.pipeline_state.qpos[i], s.pipeline_state.qpos,
                                   atol=1e-5)
        np.testing.assert_allclose(states.obs[i], s.obs, atol=1e-5)
