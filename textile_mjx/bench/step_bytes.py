"""Bytes per env step: XLA's cost analysis of the kinematic step, every pair exact vs certified.

The step is memory-bound on its own intermediates (BENCHMARKS.md, "Profiling the env step on the
H100"), so the portable measure of its cost is the bytes XLA's cost analysis says one vmapped
step accesses, per env: it does not depend on the load of the machine (wall-clock on a shared
CPU does). For ``reach_em`` at one batch, both clearances of ``ReachConfig.clearance`` side by
side: the step (``jax.jit(jax.vmap(env.step))``), its IK and its kinematics + clearance alone,
and the step's wall-clock (best of a few calls, the same process). XLA counts a loop body once,
whatever its trip count: the IK's scan of ``ik_steps`` QPs and the QP's active-set loop, the
spool search's loops and the certificate's fallback loop (which most steps skip).
"""

from __future__ import annotations

import jax

from textile_mjx import envs
from textile_mjx.bench import Section, best_time, register
from textile_mjx.bench.env import _actions, _parts, _states

CLEARANCES = ("exact", "certified")


def cost(fn, args) -> tuple[float, float, object]:
    """(bytes accessed, FLOPs, compiled) of ``jax.jit(fn)(*args)`` from XLA's cost analysis."""
    compiled = jax.jit(fn).lower(*args).compile()
    c = compiled.cost_analysis()
    c = c[0] if isinstance(c, list | tuple) else c
    return float(c.get("bytes accessed", 0.0)), float(c.get("flops", 0.0)), compiled


@register("step_bytes")
def step_bytes_bench(quick: bool = False) -> Section:
    """KB accessed per env of the reach_em step and its parts, both clearances, and env steps/s."""
    n = 64 if quick else 1024
    timed = (n,) if quick else (1024, 4096)
    rows = []
    for name in CLEARANCES:
        env = envs.make("reach_em", clearance=name)
        states, actions = _states(env, n), _actions(n)
        nbytes, flops, compiled = cost(jax.vmap(env.step), (states, actions))
        rate = n / best_time(compiled, (states, actions), 2 if quick else 5)
        rows.append([name, "step", str(n), f"{nbytes / n / 1e3:.1f}", f"{flops / n / 1e3:.1f}",
                     f"{rate:,.0f}"])
        for part, (fn, args) in ({} if quick else _parts(env, states, actions)).items():
            if part != "kinematics":
                b, f, _ = cost(fn, args)
                rows.append([name, part, str(n), f"{b / n / 1e3:.1f}", f"{f / n / 1e3:.1f}", "-"])
        for m in timed[1:]:
            states, actions = _states(env, m), _actions(m)
            compiled = jax.jit(jax.vmap(env.step)).lower(states, actions).compile()
            rows.append([name, "step", str(m), "-", "-",
                         f"{m / best_time(compiled, (states, actions), 5):,.0f}"])
        print(" | ".join(rows[-1]), flush=True)
    notes = [
        "KB / kFLOP per env: XLA's cost analysis of the compiled vmapped function at this batch, "
        "divided by the batch; a loop body counts once (see the module docstring).",
        "`kinematics + clearance`: `collision.clearance` (exact) or `collision."
        "clearance_certified` with the body poses they need; `IK`: the step's IK alone.",
        "env steps/s: best of a few calls of the compiled step, random actions; on a shared CPU "
        "the load of other processes changes it, the bytes not.",
    ]
    header = ["clearance", "part", "batch", "KB per env", "kFLOP per env", "env steps/s"]
    return Section(f"Env step bytes ({jax.devices()[0].device_kind})", header, rows, notes)
