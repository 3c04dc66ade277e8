"""Profile the kinematic env step on the accelerator: ceilings, floors, kernels, variants.

    python scripts/gpu_profile.py [--out DIR] [--batches 1024 16384 65536] [--steps 16]

What it measures, in this order (each row printed as it is made, a table at the end):

1. The two ceilings of the card, measured: memory bandwidth (a 1 GiB float32 array read and
   written once, ``x * c``) and matrix rate (8192^2 float32 at ``highest`` precision, and bf16).
2. For ``reach_ea`` in kinematic mode, per batch and per variant, ``--steps`` env steps in one
   ``lax.scan`` (as a trainer runs them, so no per-call dispatch is timed): time per env step
   and env steps/s; XLA's cost analysis of one step (FLOPs, bytes accessed; XLA counts a loop
   body once, whatever its trip count, so this floor is a lower bound of the true one) and the
   floor those give with the measured ceilings; and the kernels one env step launches, counted
   in the optimised HLO (the instructions of the entry computation and of every while body and
   condition, times their known trip counts; fusions count once, their insides not; a loop
   whose trip count is decided at run time, like the QP's early exit, counts once and is
   reported in ``loops_unknown_trip``).
3. Variants: ``base`` (the code as it is); ``qp_all_steps`` (the IK's box QP runs all of its
   active-set steps instead of stopping once every problem of the batch is solved: the loop as
   it was before the early exit); ``qp_unrolled`` (all of them, unrolled); ``box_inside_all``
   (the clearance's interior search on all 154 capsule-box pairs, as before it ran on the 16
   deepest only); ``spool_rolled`` (the spool pairs' 60 golden-section and bisection steps as
   loops, as before they were unrolled on accelerators); ``warm_in_loop`` (the QP's warm start
   as its active-set loop's first trip, as on the CPU); ``unrolled`` (every ``fori_loop`` and
   ``scan`` inside the env step unrolled while tracing: no device-side loops, fewer and larger
   kernels; slow to compile); ``all_unrolled`` (both unrolled: only the clearance
   certificate's loop stays a loop).
4. A ``jax.profiler`` trace of the base variant at the middle batch (perfetto JSON), summarised
   here as total kernel time vs. wall time, and the optimised HLO of each variant, both written
   to ``--out`` (trace.tgz, hlo.tgz).
"""

from __future__ import annotations

import argparse
import contextlib
import glob
import gzip
import json
import os
import re
import tarfile
import time

import jax
import jax.numpy as jnp

from textile_mjx import envs
from textile_mjx.bench import best_time

SKIP = {"parameter", "constant", "get-tuple-element", "tuple", "bitcast", "after-all",
        "partition-id", "replica-id", "opt-barrier", "add-dependency"}
_COMP = re.compile(r"^(ENTRY )?%?([\w.\-]+) .*\{\s*$")
_INST = re.compile(r"=\s*[^=]*?\s([a-z][\w\-]*)\(")
_BODY = re.compile(r"body=%?([\w.\-]+)")
_COND = re.compile(r"condition=%?([\w.\-]+)")
_TRIP = re.compile(r'known_trip_count"?\s*[:=]\s*\{\s*"?n"?\s*[:=]\s*"?(\d+)')
_CALLS = re.compile(r"to_apply=%?([\w.\-]+)")
_BRANCH = re.compile(r"branch_computations=\{([^}]*)\}")


def kernel_count(hlo: str) -> tuple[int, int]:
    """(kernels launched per execution, while loops without a known trip count) of HLO text."""
    comps, entry, name = {}, None, None
    for line in hlo.splitlines():
        m = _COMP.match(line)
        if m:
            name = m.group(2)
            comps[name] = []
            entry = name if m.group(1) else entry
        elif name is not None and line.strip() == "}":
            name = None
        elif name is not None:
            comps[name].append(line)
    unknown = 0

    def count(comp: str, depth: int = 0) -> int:
        nonlocal unknown
        total = 0
        for line in comps.get(comp, []):
            m = _INST.search(line)
            if not m:
                continue
            op = m.group(1)
            if op == "while":
                trip = _TRIP.search(line)
                unknown += trip is None
                n = int(trip.group(1)) if trip else 1
                body, cond = _BODY.search(line).group(1), _COND.search(line).group(1)
                total += n * (count(body, depth + 1) + count(cond, depth + 1))
            elif op == "conditional":
                branches = _BRANCH.search(line)
                names = [b.strip().lstrip("%") for b in branches.group(1).split(",")] \
                    if branches else []
                total += 1 + max((count(b, depth + 1) for b in names), default=0)
            elif op == "call":
                callee = _CALLS.search(line)
                total += count(callee.group(1), depth + 1) if callee else 1
            elif op not in SKIP:
                total += 1
        return total

    return count(entry), unknown


def ceilings():
    x = jax.random.uniform(jax.random.PRNGKey(0), (1 << 28,), jnp.float32)  # 1 GiB
    scale = jax.jit(lambda x: x * 1.0001)
    bandwidth = 2 * x.nbytes / best_time(scale, (x,), 10)
    del x
    out = {"bandwidth_GBps": bandwidth / 1e9}
    n = 8192
    for dtype, prec in ((jnp.float32, jax.lax.Precision.HIGHEST), (jnp.bfloat16, None)):
        a = jax.random.normal(jax.random.PRNGKey(1), (n, n), dtype)
        b = jax.random.normal(jax.random.PRNGKey(2), (n, n), dtype)
        mm = jax.jit(lambda a, b, p=prec: jnp.matmul(a, b, precision=p))
        out[f"matmul_{jnp.dtype(dtype).name}_TFLOPs"] = 2 * n**3 / best_time(mm, (a, b), 10) / 1e12
    return out


@contextlib.contextmanager
def unrolled_loops():
    """While active, ``lax.fori_loop`` and ``lax.scan`` unroll fully (traced code only)."""
    fori, scan = jax.lax.fori_loop, jax.lax.scan

    def fori_unrolled(lo, hi, body, init, **kw):
        return fori(lo, hi, body, init, unroll=True)

    def scan_unrolled(f, init, xs=None, length=None, reverse=False, unroll=1, **kw):
        return scan(f, init, xs, length=length, reverse=reverse, unroll=True, **kw)

    jax.lax.fori_loop, jax.lax.scan = fori_unrolled, scan_unrolled
    try:
        yield
    finally:
        jax.lax.fori_loop, jax.lax.scan = fori, scan


@contextlib.contextmanager
def patched(module, name, value):
    """While active, ``module.name`` is ``value``; jit caches are cleared on entry and exit (a
    jitted function would otherwise keep the trace made before the patch)."""
    old = getattr(module, name)
    setattr(module, name, value)
    jax.clear_caches()
    try:
        yield
    finally:
        setattr(module, name, old)
        jax.clear_caches()


def qp_all_steps():
    """The IK's QP runs all its active-set steps (the loop without early exit)."""
    from textile_mjx.ik import qp

    def every_step(h, c, lo, hi, iterations):
        return jax.lax.fori_loop(0, iterations, lambda _, s: qp._step(h, c, lo, hi, s),
                                 qp._warm_start(h, c, lo, hi))

    return patched(qp, "_active_set_loop", every_step)


def qp_unrolled():
    """The IK's QP runs all its active-set steps unrolled (no device-side loop, no exit test)."""
    from textile_mjx.ik import qp

    def every_step(h, c, lo, hi, iterations):
        return jax.lax.fori_loop(0, iterations, lambda _, s: qp._step(h, c, lo, hi, s),
                                 qp._warm_start(h, c, lo, hi), unroll=True)

    return patched(qp, "_active_set_loop", every_step)


def box_inside_all():
    """The clearance searches the interior of every capsule-box pair (not the 16 deepest)."""
    from textile_mjx.collision import arm, sdf

    few = sdf.segment_box_distances
    return patched(arm, "segment_box_distances",
                   lambda a, b, half, inside: few(a, b, half, a.shape[0]))


def spool_rolled():
    """The spool pairs' search loops (``textile_mjx.collision.sdf``) stay loops (unrolled on an
    accelerator otherwise)."""
    from textile_mjx.collision import sdf

    return patched(sdf, "_UNROLL_SEARCH", 1)


def warm_in_loop():
    """The QP's warm start as the active-set loop's first trip (before the loop otherwise on an
    accelerator; ``textile_mjx.ik.qp._WARM_IN_LOOP``)."""
    from textile_mjx.ik import qp

    return patched(qp, "_WARM_IN_LOOP", True)


@contextlib.contextmanager
def all_unrolled():
    """``unrolled`` and ``qp_unrolled`` together: the only device-side loop left in the step is
    the clearance certificate's."""
    with unrolled_loops(), qp_unrolled():
        yield


VARIANTS = {"base": contextlib.nullcontext, "qp_all_steps": qp_all_steps,
            "qp_unrolled": qp_unrolled,
            "box_inside_all": box_inside_all, "spool_rolled": spool_rolled,
            "warm_in_loop": warm_in_loop,
            "unrolled": unrolled_loops, "all_unrolled": all_unrolled}


def rollout_fn(env, steps):
    outer_scan = jax.lax.scan  # the trainer's loop over env steps stays a loop

    def run(states, actions):
        def body(s, a):
            s = jax.vmap(env.step)(s, a)
            return s, s.reward

        return outer_scan(body, states, actions)[1].sum()

    return run


def measure(env, n, steps, variant, out_dir, ceil):
    states = jax.jit(jax.vmap(env.reset))(jax.random.split(jax.random.PRNGKey(0), n))
    actions = jax.random.uniform(jax.random.PRNGKey(1), (steps, n, 3), minval=-1.0, maxval=1.0)
    with VARIANTS[variant]():
        t0 = time.perf_counter()
        compiled = jax.jit(rollout_fn(env, steps)).lower(states, actions).compile()
        compile_s = time.perf_counter() - t0
        one = jax.jit(jax.vmap(env.step)).lower(states, actions[0]).compile()
    seconds = best_time(compiled, (states, actions), 5) / steps
    hlo = one.as_text()
    with open(os.path.join(out_dir, f"hlo_{variant}_{n}.txt"), "w") as f:
        f.write(hlo)
    kernels, unknown = kernel_count(hlo)
    cost = one.cost_analysis()
    cost = cost[0] if isinstance(cost, list | tuple) else cost
    flops, nbytes = float(cost.get("flops", 0.0)), float(cost.get("bytes accessed", 0.0))
    floor = max(flops / (ceil["matmul_float32_TFLOPs"] * 1e12),
                nbytes / (ceil["bandwidth_GBps"] * 1e9))
    row = {"variant": variant, "batch": n, "ms_per_step": seconds * 1e3,
           "env_steps_per_s": n / seconds, "compile_s": compile_s, "kernels_per_step": kernels,
           "loops_unknown_trip": unknown, "gflop_per_step": flops / 1e9,
           "mb_per_step": nbytes / 1e6, "floor_ms": floor * 1e3,
           "us_per_kernel": seconds * 1e6 / max(kernels, 1)}
    print(json.dumps(row), flush=True)
    return row, compiled, (states, actions)


def trace_summary(trace_dir):
    files = glob.glob(os.path.join(trace_dir, "**", "*.trace.json.gz"), recursive=True)
    if not files:
        return {}
    with gzip.open(files[0]) as f:
        events = json.load(f).get("traceEvents", [])
    pids = {e["pid"]: e.get("args", {}).get("name", "") for e in events
            if e.get("ph") == "M" and e.get("name") == "process_name"}
    gpu = [e for e in events if e.get("ph") == "X"
           and re.search(r"/device:GPU|GPU", pids.get(e.get("pid"), ""))]
    if not gpu:
        return {"events": len(events)}
    start = min(e["ts"] for e in gpu)
    end = max(e["ts"] + e.get("dur", 0) for e in gpu)
    busy = sum(e.get("dur", 0) for e in gpu)
    names = {}
    for e in gpu:
        names[e["name"]] = names.get(e["name"], 0) + e.get("dur", 0)
    top = sorted(names.items(), key=lambda kv: -kv[1])[:15]
    return {"kernels": len(gpu), "span_us": end - start, "kernel_us": busy,
            "busy_fraction": busy / max(end - start, 1), "top_us": top}


def main():
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--out", default="profile-out")
    p.add_argument("--batches", type=int, nargs="+", default=[1024, 16384, 65536])
    p.add_argument("--steps", type=int, default=16)
    p.add_argument("--variants", nargs="+", default=list(VARIANTS))
    p.add_argument("--no-ceilings", action="store_true")
    args = p.parse_args()
    os.makedirs(args.out, exist_ok=True)
    hlo_dir = os.path.join(args.out, "hlo")
    os.makedirs(hlo_dir, exist_ok=True)
    print(f"device: {jax.devices()[0].device_kind}; jax {jax.__version__}", flush=True)
    ceil = ({"bandwidth_GBps": 1.0, "matmul_float32_TFLOPs": 1.0, "matmul_bfloat16_TFLOPs": 1.0}
            if args.no_ceilings else ceilings())
    print(json.dumps({"ceilings": ceil}), flush=True)
    env = envs.make("reach_ea")
    rows, traced = [], None
    mid = args.batches[len(args.batches) // 2]
    for n in args.batches:
        for variant in args.variants:
            row, compiled, call_args = measure(env, n, args.steps, variant, hlo_dir, ceil)
            rows.append(row)
            if variant == "base" and n == mid:
                traced = (compiled, call_args)
    summary = {}
    if traced is not None:
        trace_dir = os.path.join(args.out, "trace")
        compiled, call_args = traced
        with jax.profiler.trace(trace_dir, create_perfetto_trace=True):
            for _ in range(3):
                jax.block_until_ready(compiled(*call_args))
        summary = trace_summary(trace_dir)
        print(json.dumps({"trace_batch": mid, **summary}), flush=True)
        with tarfile.open(os.path.join(args.out, "trace.tgz"), "w:gz") as tar:
            tar.add(trace_dir, arcname="trace")
    with tarfile.open(os.path.join(args.out, "hlo.tgz"), "w:gz") as tar:
        tar.add(hlo_dir, arcname="hlo")
    with open(os.path.join(args.out, "profile.json"), "w") as f:
        json.dump({"device": jax.devices()[0].device_kind, "jax": jax.__version__,
                   "ceilings": ceil, "rows": rows, "trace": summary}, f, indent=1)
    keys = ["variant", "batch", "ms_per_step", "env_steps_per_s", "kernels_per_step",
            "us_per_kernel", "gflop_per_step", "mb_per_step", "floor_ms", "compile_s"]
    print("| " + " | ".join(keys) + " |")
    for r in rows:
        print("| " + " | ".join(f"{r[k]:,.3g}" if isinstance(r[k], float) else str(r[k])
                                for k in keys) + " |")


if __name__ == "__main__":
    main()
