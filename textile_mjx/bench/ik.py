"""IK benchmark: differential-IK solves per second vs batch size, chain and MJX backends, mink.

A "solve" is one ``solve_ik`` step (kinematics + QP) followed by integration; each timed call
runs 20 scanned steps (``solve_to_target``) for the whole batch, after an untimed warm-up call.
XLA compile time is reported separately. mink (+daqp, float64, one arm at a time on the CPU)
is timed on the same tasks when it is importable.
"""

from __future__ import annotations

import time

import jax
import jax.numpy as jnp
import numpy as np

from textile_mjx import scene
from textile_mjx.bench import Section, register, time_compiled
from textile_mjx.ik import lie, qp, solve

STEPS = 20
BATCHES = (1, 64, 1024, 4096, 16384)


def _problem(cell, n: int):
    rng = np.random.default_rng(0)
    home = np.asarray(cell.task.home_qpos, np.float32)
    q = np.clip(home + rng.normal(0, 0.2, (n, 6)), cell.task.joint_lower, cell.task.joint_upper)
    p = np.asarray(cell.task.region_1.uniform(jax.random.PRNGKey(0), (n,)), np.float32)
    t = jax.vmap(lambda x: solve.tool_down_pose(x, cell))(jnp.asarray(p))
    return jnp.asarray(q, jnp.float32), t.quat, t.pos


def _time_backend(cell, backend: str, n: int, repeats: int) -> tuple[float, float]:
    kin, spec = solve.cell_kinematics(cell, backend), solve.default_spec(cell)
    fn = jax.vmap(lambda q, quat, pos: solve.solve_to_target(
        kin, spec, q, lie.Pose(quat, pos), q, horizon=0.2, steps=STEPS).q)
    best, compile_s = time_compiled(fn, _problem(cell, n), repeats)
    return n * STEPS / best, compile_s


def _mink_us(cell, n: int = 300) -> float | None:
    try:
        import mink
    except ImportError:
        return None
    m = cell.model
    conf = mink.Configuration(m)
    frame = mink.FrameTask("er10_tcp", "site", position_cost=1.0, orientation_cost=1.0,
                           lm_damping=1e-2)
    posture = mink.PostureTask(m, cost=1e-2)
    pairs = zip(cell.ids.arm_joints, cell.task.max_joint_speed, strict=True)
    speeds = {m.joint(j).name: v for j, v in pairs}
    lims = [mink.ConfigurationLimit(m), mink.VelocityLimit(m, speeds)]
    q, quat, pos = (np.asarray(a, np.float64) for a in _problem(cell, n))
    start = time.perf_counter()
    for i in range(n):
        conf.update(q[i])
        frame.set_target(mink.SE3(np.concatenate([quat[i], pos[i]])))
        posture.set_target(q[i])
        v = mink.solve_ik(conf, [frame, posture], 0.01, "daqp", damping=1e-6, limits=lims)
        conf.integrate_inplace(v, 0.01)
    return (time.perf_counter() - start) / n * 1e6


@register("ik")
def ik_bench(quick: bool = False) -> Section:
    """Solves/s of the jitted, vmapped IK step per batch size and backend."""
    cell = scene.load_scene()
    on_cpu = jax.devices()[0].platform == "cpu"
    batches = BATCHES[:3] if quick else BATCHES
    mjx_batches = (1, 64) if on_cpu else batches[:4]
    mink_us = _mink_us(cell) if on_cpu else None
    rows = []
    for backend, sizes in (("chain", batches), ("mjx", mjx_batches)):
        for n in sizes:
            rate, comp = _time_backend(cell, backend, n, 2 if quick else 5)
            ratio = f"{rate * mink_us * 1e-6:.1f}x" if mink_us else "n/a"
            rows.append([backend, str(n), f"{rate:,.0f}", f"{1e6 / rate:.2f}", f"{comp:.1f}",
                         f"{mink_us:.0f}" if mink_us else "n/a", ratio])
    notes = [f"{STEPS} scanned IK steps per call (FK + QP with {qp.DEFAULT_ITERATIONS} "
             "active-set iterations + integration), float32, best of repeats; compile excluded.",
             "ratio = JAX solves/s x mink s/solve (mink: float64, daqp, one arm at a time, "
             "this CPU); n/a where mink is not installed."]
    header = ["backend", "batch", "solves/s", "us/solve", "compile s", "mink us/solve", "ratio"]
    return Section(f"IK differential step ({jax.devices()[0].device_kind})", header, rows, notes)
