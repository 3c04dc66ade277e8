"""Where physics mode's time goes, per ``mjx.step`` stage, and what 1M env steps/s would take.

    python scripts/physics_profile.py [--batches 4096 16384 65536] [--repeats 5] [--quick]

For ``reach_ea`` in physics mode (``physics_substeps`` = 50 ``mjx.step`` calls per env step,
MJX contacts off, the default), states from ``env.reset`` and random actions, per batch:

1. the env step (``jax.vmap(env.step)``: IK, 50 substeps, clearance, reward) and its physics
   alone (the 50-substep ``lax.scan`` of ``envs.physics.Physics``, towards the set points the
   step's IK gives for the same states and actions);
2. one substep (``mjx.step``) and, each timed alone on the same data (the reset state with
   the step's own servo set points, after one ``mjx.forward``), its stages in ``mjx.step``'s
   order: ``fwd_position`` (kinematics, inertia, its factorisation, the constraint rows),
   ``fwd_velocity``, ``fwd_actuation``, ``fwd_acceleration`` (the smooth acceleration),
   ``solve`` (the Newton constraint solver: with contacts off the 6 joint-limit rows remain,
   so it runs every substep) and ``implicit`` (the implicitfast integrator);
3. one substep with the joint limits off (``DisableBit.LIMIT``: no constraint rows, so
   ``mjx.forward`` skips the solver) and with the solver capped at one iteration: what-ifs, not
   the env's physics;

with XLA's cost analysis (bytes, FLOPs per env; a loop body counted once) of one substep. Best
of ``--repeats`` calls after a warm-up, compile apart. Rows print as they are measured, so a run
cut short keeps them. ``--quick`` (batch 8, 2 repeats) is the CPU smoke run.
"""

from __future__ import annotations

import argparse

import jax
from mujoco import mjx

from textile_mjx import envs
from textile_mjx.bench import best_time
from textile_mjx.bench.env import _actions, _parts, _states


def _cost(compiled, n):
    c = compiled.cost_analysis()
    c = c[0] if isinstance(c, list | tuple) else c
    return float(c.get("bytes accessed", 0.0)) / n / 1e3, float(c.get("flops", 0.0)) / n / 1e3


def measure(fn, args, repeats, n):
    """(seconds per call, KB per env, kFLOP per env) of ``jax.jit(fn)(*args)``."""
    compiled = jax.jit(fn).lower(*args).compile()
    return (best_time(compiled, args, repeats), *_cost(compiled, n))


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--batches", type=int, nargs="+", default=[4096, 16384, 65536])
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--quick", action="store_true")
    a = ap.parse_args(argv)
    batches, repeats = ([8], 2) if a.quick else (a.batches, a.repeats)
    env = envs.make("reach_ea", mode="physics")
    phys = env._physics
    m, sub = phys.model, phys.substeps
    print(f"device: {jax.devices()[0].device_kind}; jax {jax.__version__}; {sub} substeps per "
          f"env step; integrator {int(m.opt.integrator)}, solver {int(m.opt.solver)}, "
          f"iterations {int(m.opt.iterations)}, ls_iterations {int(m.opt.ls_iterations)}",
          flush=True)
    no_limit = m.replace(opt=m.opt.replace(disableflags=m.opt.disableflags
                                            | mjx.DisableBit.LIMIT))
    one_iter = m.replace(opt=m.opt.replace(iterations=1, ls_iterations=1))
    print("| batch | what | ms per call | per s | KB per env | kFLOP per env |")
    print("|---|---|---|---|---|---|", flush=True)

    def row(n, what, seconds, kb, kflop, unit):
        print(f"| {n} | {what} | {seconds * 1e3:.3f} | {n / seconds * unit:,.0f} | {kb:.1f} | "
              f"{kflop:.1f} |", flush=True)
        return seconds

    for n in batches:
        states, actions = _states(env, n), _actions(n)
        try:
            t_env = row(n, "env step (per s: env steps)",
                        *measure(jax.vmap(env.step), (states, actions), repeats, n), 1)
            ik_fn, ik_args = _parts(env, states, actions)["IK"]
            q_set = jax.jit(ik_fn)(*ik_args)  # the step's own servo set points
            t_phys = row(n, f"its {sub} substeps alone (per s: env steps)",
                         *measure(jax.vmap(phys._step), (states.pipeline_state, q_set),
                                  repeats, n), 1)
            d = jax.jit(jax.vmap(lambda x, q: mjx.forward(m, x.replace(
                ctrl=x.ctrl.at[phys._ctrl_adr].set(q)))))(states.pipeline_state, q_set)
            t_one = row(n, "one mjx.step (per s: substeps)",
                        *measure(jax.vmap(lambda x: mjx.step(m, x)), (d,), repeats, n), 1)
            stages = [("fwd_position", mjx.fwd_position), ("fwd_velocity", mjx.fwd_velocity),
                      ("fwd_actuation", mjx.fwd_actuation),
                      ("fwd_acceleration", mjx.fwd_acceleration), ("solve", mjx.solve),
                      ("implicit", mjx.implicit)]
            total = 0.0
            for name, fn in stages:
                total += row(n, f"  stage {name}", *measure(
                    jax.vmap(lambda x, fn=fn: fn(m, x)), (d,), repeats, n), 1)
            print(f"| {n} | stages summed | {total * 1e3:.3f} | {n / total:,.0f} | - | - |",
                  flush=True)
            row(n, "one mjx.step, joint limits off (what-if)",
                *measure(jax.vmap(lambda x: mjx.step(no_limit, x)), (d,), repeats, n), 1)
            row(n, "one mjx.step, solver 1 iteration (what-if)",
                *measure(jax.vmap(lambda x: mjx.step(one_iter, x)), (d,), repeats, n), 1)
            print(f"<!-- batch {n}: env step {t_env * 1e3:.2f} ms, physics {t_phys * 1e3:.2f} ms "
                  f"({100 * t_phys / t_env:.0f}%), one substep {t_one * 1e3:.3f} ms "
                  f"(x{sub} = {t_one * sub * 1e3:.2f} ms); 1M env steps/s is "
                  f"{1e6 * t_env / n:.1f}x the measured rate -->", flush=True)
        except Exception as e:  # noqa: BLE001 - a batch that does not fit ends the table
            if "RESOURCE_EXHAUSTED" not in str(e) and "out of memory" not in str(e).lower():
                raise
            print(f"| {n} | OOM | - | - | - | - |", flush=True)
            break


if __name__ == "__main__":
    main()
