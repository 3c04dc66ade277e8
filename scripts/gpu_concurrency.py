"""Processes sharing one GPU: aggregate throughput of P copies of an off-policy-sized update.

Each copy jits the kind of program the off-policy trainers run between env steps: ``inner``
Adam steps (one ``lax.scan``) of a twin-critic regression, 5 seeds vmapped, minibatch 256,
two hidden layers of 256, float32; it runs it for ``--seconds`` after a warm-up and prints its
calls per second. The parent starts P copies at once (``--procs``, a list) and prints one JSON
row per P: each copy's rate, their sum and the sum over P x the rate of one copy alone. On a
card without the CUDA Multi-Process Service the processes' kernels take turns (time slices);
with it (``nvidia-cuda-mps-control -d``) kernels of different processes run at once.

    python3 scripts/gpu_concurrency.py --procs 1 4 12 --seconds 20
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time


def child(seconds: float, inner: int) -> None:
    import jax
    import jax.numpy as jnp

    seeds, batch, width, obs = 5, 256, 256, 40

    def init(key):
        k = jax.random.split(key, 6)
        shapes = [(obs, width), (width, width), (width, 1)] * 2
        return [jax.random.normal(kk, s) / jnp.sqrt(s[0]) for kk, s in zip(k, shapes, strict=True)]

    def loss(params, x, y):
        out = 0.0
        for q in (params[:3], params[3:]):
            h = x
            for w in q[:-1]:
                h = jax.nn.relu(h @ w)
            out = out + jnp.mean((h @ q[-1] - y) ** 2)
        return out

    def step(carry, key):
        params, m, v = carry
        x = jax.random.normal(key, (batch, obs))
        y = jnp.sin(x[:, :1])
        g = jax.grad(loss)(params, x, y)
        m = [0.9 * a + 0.1 * b for a, b in zip(m, g, strict=True)]
        v = [0.999 * a + 0.001 * b * b for a, b in zip(v, g, strict=True)]
        params = [p - 1e-3 * a / (jnp.sqrt(b) + 1e-8) for p, a, b in zip(params, m, v, strict=True)]
        return (params, m, v), None

    def many(params, m, v, key):
        (params, m, v), _ = jax.lax.scan(step, (params, m, v), jax.random.split(key, inner))
        return params, m, v

    run = jax.jit(jax.vmap(many))
    keys = jax.random.split(jax.random.PRNGKey(0), seeds)
    params = jax.vmap(init)(keys)
    m = [jnp.zeros_like(p) for p in params]
    v = [jnp.zeros_like(p) for p in params]
    state = run(params, m, v, keys)
    jax.block_until_ready(state)
    print("ready", flush=True)
    sys.stdin.readline()  # the parent starts every copy's clock at once
    t0, calls = time.perf_counter(), 0
    while time.perf_counter() - t0 < seconds:
        state = run(*state, keys)
        jax.block_until_ready(state)
        calls += 1
    print(json.dumps({"calls_per_s": calls / (time.perf_counter() - t0)}), flush=True)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--procs", type=int, nargs="+", default=[1, 4, 12])
    ap.add_argument("--seconds", type=float, default=20.0)
    ap.add_argument("--inner", type=int, default=50)
    ap.add_argument("--label", default="")
    ap.add_argument("--child", action="store_true", help=argparse.SUPPRESS)
    a = ap.parse_args()
    if a.child:
        child(a.seconds, a.inner)
        return
    env = {**os.environ, "XLA_PYTHON_CLIENT_PREALLOCATE": "false"}
    alone = None
    for p in a.procs:
        kids = [subprocess.Popen([sys.executable, __file__, "--child", "--seconds",
                                  str(a.seconds), "--inner", str(a.inner)], env=env,
                                 stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True)
                for _ in range(p)]
        for k in kids:
            assert k.stdout.readline().strip() == "ready"
        for k in kids:
            k.stdin.write("go\n")
            k.stdin.flush()
        rates = [json.loads(k.stdout.readline())["calls_per_s"] for k in kids]
        for k in kids:
            k.wait()
        alone = rates[0] if p == 1 else alone
        row = {"label": a.label, "procs": p, "inner": a.inner,
               "rates": [round(r, 2) for r in rates], "sum": round(sum(rates), 2)}
        if alone:
            row["sum_over_p_alone"] = round(sum(rates) / (p * alone), 3)
        print(json.dumps(row), flush=True)


if __name__ == "__main__":
    main()
