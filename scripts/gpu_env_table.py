"""The kinematic env step, every pair exact vs the certified clearance, and the batched QP IK.

    python scripts/gpu_env_table.py [--batches 4096 16384 65536 131072 262144] [--steps 16]
                                    [--ik-batches 4096 65536 262144] [--quick]

1. ``reach_em`` in kinematic mode, random actions, ``--steps`` env steps in one jitted
   ``lax.scan`` (as a trainer runs them), best of 3 calls after a warm-up, compile apart: env
   steps/s with ``clearance="exact"`` and ``"certified"`` side by side in this process, and XLA's
   bytes per env of one step (the scan's body, counted once) for each. One markdown row per
   batch, printed as soon as it is measured, so a run cut short keeps its rows; a batch that
   does not fit in memory gets "OOM" in its cells.
2. The batched QP IK (``textile_mjx.bench.ik``: 20 scanned ``solve_ik`` steps per call, chain
   kinematics): solves/s per batch.

``--quick`` (batches 8 and 16, 2 steps, IK at 16) runs in a minute on a CPU: the smoke test.
"""

from __future__ import annotations

import argparse
import time

import jax

from textile_mjx import envs, scene
from textile_mjx.bench import best_time
from textile_mjx.bench import ik as ik_bench

CLEARANCES = ("exact", "certified")


def rollout(env):
    def run(states, actions):
        def body(s, a):
            s = jax.vmap(env.step)(s, a)
            return s, s.reward

        return jax.lax.scan(body, states, actions)[1].sum()

    return jax.jit(run)


def measure(env, states, actions, repeats):
    """(env steps/s, KB per env of one step, compile s) of ``actions.shape[0]`` scanned steps."""
    steps, n = actions.shape[:2]
    t0 = time.perf_counter()
    compiled = rollout(env).lower(states, actions).compile()
    compile_s = time.perf_counter() - t0
    c = compiled.cost_analysis()
    c = c[0] if isinstance(c, list | tuple) else c
    seconds = best_time(compiled, (states, actions), repeats) / steps
    return n / seconds, float(c.get("bytes accessed", 0.0)) / n / 1e3, compile_s


def env_rows(batches, steps, repeats):
    made = {name: envs.make("reach_em", clearance=name) for name in CLEARANCES}
    print("| batch | exact env steps/s | certified env steps/s | speed-up | exact KB/env | "
          "certified KB/env | compile s (exact, certified) |")
    print("|---|---|---|---|---|---|---|", flush=True)
    # one reset program, at the largest batch (the same states for both clearances)
    keys = jax.random.split(jax.random.PRNGKey(0), max(batches))
    every = jax.jit(jax.vmap(made["certified"].reset))(keys)
    for n in batches:
        cells = {}
        for name, env in made.items():
            try:
                states = jax.tree.map(lambda x, n=n: x[:n], every)
                actions = jax.random.uniform(jax.random.PRNGKey(1), (steps, n, 3),
                                             minval=-1.0, maxval=1.0)
                cells[name] = measure(env, states, actions, repeats)
                del states, actions
            except Exception as e:  # noqa: BLE001  (out of memory: the row says so and goes on)
                if "RESOURCE_EXHAUSTED" not in str(e) and "out of memory" not in str(e).lower():
                    raise
                cells[name] = None
        ex, ce = cells["exact"], cells["certified"]
        rate = [f"{c[0]:,.0f}" if c else "OOM" for c in (ex, ce)]
        kb = [f"{c[1]:.1f}" if c else "OOM" for c in (ex, ce)]
        speed = f"{ce[0] / ex[0]:.2f}x" if ex and ce else "-"
        comp = ", ".join(f"{c[2]:.1f}" if c else "-" for c in (ex, ce))
        print(f"| {n} | {rate[0]} | {rate[1]} | {speed} | {kb[0]} | {kb[1]} | {comp} |",
              flush=True)


def ik_rows(batches, repeats):
    cell = scene.load_scene()
    print("\n| IK batch | QP IK solves/s | compile s |")
    print("|---|---|---|", flush=True)
    for n in batches:
        rate, compile_s = ik_bench._time_backend(cell, "chain", n, repeats)
        print(f"| {n} | {rate:,.0f} | {compile_s:.1f} |", flush=True)


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--batches", type=int, nargs="+",
                   default=[4096, 16384, 65536, 131072, 262144])
    p.add_argument("--steps", type=int, default=16)
    p.add_argument("--ik-batches", type=int, nargs="+", default=[4096, 65536, 262144])
    p.add_argument("--quick", action="store_true", help="tiny batches: a smoke test")
    args = p.parse_args(argv)
    if args.quick:
        args.batches, args.steps, args.ik_batches = [8, 16], 2, [16]
    print(f"device: {jax.devices()[0].device_kind}; jax {jax.__version__}; reach_em, "
          f"{args.steps} env steps per call, float32", flush=True)
    env_rows(args.batches, args.steps, 2 if args.quick else 3)
    ik_rows(args.ik_batches, 2 if args.quick else 3)


if __name__ == "__main__":
    main()
