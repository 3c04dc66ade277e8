"""Environment benchmark: env steps per second vs batch size, kinematic and physics mode.

The kinematic step is also split into its parts, each timed alone at the same batch: the IK
(``ik_steps`` differential steps, :mod:`textile_mjx.ik`), the kinematics of the 7 arm bodies
(chain FK) and the clearance d_min (:mod:`textile_mjx.collision`), so the next bottleneck is
visible. The EA variant is timed (its step is the base step plus the stability term); XLA
compile time is reported separately.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from textile_mjx import collision, envs
from textile_mjx.bench import Section, register, time_compiled
from textile_mjx.ik import solve as ik

BATCHES = (1, 64, 1024, 4096, 16384)
GPU_EXTRA = (65536,)


def _states(env, n):
    return jax.jit(jax.vmap(env.reset))(jax.random.split(jax.random.PRNGKey(0), n))


def _actions(n):
    return jax.random.uniform(jax.random.PRNGKey(1), (n, 3), minval=-1.0, maxval=1.0)


def _parts(env, states, actions):
    """The kinematic step's parts as separate functions of the batch."""
    arm, cm, spec, cfg = env.arm, env.clearance_model, env.ik_spec, env.cfg
    q = states.info["qpos"]
    home = jnp.asarray(env.cell.task.home_qpos, q.dtype)

    def ik_part(q, tcp, a):
        target = env._target(tcp + envs.reach.scale_action(a, cfg.max_step))
        return ik.solve_to_target(arm.tcp_kinematics, spec, q, target, home,
                                  horizon=cfg.control_dt, steps=cfg.ik_steps).q

    fn = collision.clearance_certified if cfg.clearance == "certified" else collision.clearance

    def clear_part(q, spool):
        xpos, xmat, _, _ = arm.body_poses(q)
        return fn(cm, xpos, xmat, spool).d_min

    return {
        "IK": (jax.vmap(ik_part), (q, states.info["tcp"], actions)),
        "kinematics": (jax.vmap(lambda q: arm.body_poses(q)[0]), (q,)),
        "kinematics + clearance": (jax.vmap(clear_part), (q, states.info["spool_pos"])),
    }


def _row(mode, part, n, seconds, compile_s):
    return [mode, part, str(n), f"{n / seconds:,.0f}", f"{seconds * 1e3:.3f}", f"{compile_s:.1f}"]


@register("env")
def env_bench(quick: bool = False) -> Section:
    """Env steps/s of ``reach_ea`` per batch, kinematic (with its parts) and physics mode."""
    on_cpu = jax.devices()[0].platform == "cpu"
    batches = BATCHES[:3] if quick else BATCHES + (() if on_cpu else GPU_EXTRA)
    physics_batches = batches if on_cpu else batches[:-1]
    repeats = 2 if quick else 5
    physics_repeats = 2 if on_cpu else repeats  # a CPU physics call at 16384 takes about a minute
    rows = []

    def add(row):  # printed as it goes: a run cut short keeps its rows
        rows.append(row)
        print(" | ".join(row), flush=True)

    for mode, sizes in (("kinematic", batches), ("physics", physics_batches)):
        env = envs.make("reach_ea", mode=mode)
        reps = repeats if mode == "kinematic" else physics_repeats
        for n in sizes:
            states, actions = _states(env, n), _actions(n)
            add(_row(mode, "step", n, *time_compiled(jax.vmap(env.step), (states, actions),
                                                     reps)))
            if mode == "kinematic":
                for part, (fn, args) in _parts(env, states, actions).items():
                    add(_row(mode, part, n, *time_compiled(fn, args, repeats)))
    cfg = envs.default_config("reach_ea")
    notes = [
        f"reach_ea, float32, random actions; IK = {cfg.ik_steps} differential steps per env step; "
        f"physics = {cfg.physics_substeps} mjx.step substeps per env step (control_dt "
        f"{cfg.control_dt} s); best of {repeats} calls ({physics_repeats} in physics mode), "
        "compile excluded (own column).",
        "parts are timed alone (their sum exceeds the fused step, which XLA overlaps); "
        "`kinematics + clearance` includes the body poses it needs.",
    ]
    if on_cpu:
        notes.append("on the CPU the physics step runs env by env (textile_mjx.batching: "
                     "jaxlib's batched CPU Cholesky inside mjx.step can deadlock).")
    header = ["mode", "part", "batch", "per s", "ms/call", "compile s"]
    return Section(f"Environment step ({jax.devices()[0].device_kind})", header, rows, notes)
