"""Accuracy on the device that runs the benchmarks: float32 kinematics vs MuJoCo, batch invariance.

Accelerators may compute float32 matrix products at reduced precision (e.g. TF32) and XLA
compiles different kernels for different batch sizes, so this section measures on the device
itself: the chain forward kinematics of the 7 arm bodies and the TCP against native MuJoCo
(float64, CPU), and the IK result of the same problems solved at batch 1 and inside a batch of
4096 (one differential step, and 20 scanned steps from random starts to Region 1 targets).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import mujoco
import numpy as np

from textile_mjx import scene
from textile_mjx.bench import Section, register
from textile_mjx.envs.kinematics import ArmKinematics
from textile_mjx.ik import lie, solve

N_FK, N_BATCH, N_SINGLE = 1024, 4096, 64


def _fk_error(cell) -> float:
    arm = ArmKinematics(cell)
    rng = np.random.default_rng(0)
    qs = rng.uniform(cell.task.joint_lower, cell.task.joint_upper, (N_FK, 6))
    xpos, _, tcp, _ = jax.jit(jax.vmap(arm.body_poses))(jnp.asarray(qs, jnp.float32))
    data, err = mujoco.MjData(cell.model), 0.0
    for i, q in enumerate(qs):
        data.qpos[cell.ids.arm_qpos] = q
        mujoco.mj_kinematics(cell.model, data)
        err = max(err, np.abs(np.asarray(xpos[i]) - data.xpos[cell.ids.arm_bodies]).max(),
                  np.abs(np.asarray(tcp[i]) - data.site_xpos[cell.ids.tcp_site]).max())
    return float(err)


def _batch_gap(cell, steps: int) -> float:
    kin, spec = solve.cell_kinematics(cell), solve.default_spec(cell)
    rng = np.random.default_rng(1)
    q = jnp.asarray(rng.uniform(cell.task.joint_lower, cell.task.joint_upper, (N_BATCH, 6)),
                    jnp.float32)
    p = cell.task.region_1.uniform(jax.random.PRNGKey(1), (N_BATCH,))
    t = jax.vmap(lambda x: solve.tool_down_pose(x, cell))(p)
    f = jax.jit(jax.vmap(lambda q, quat, pos: solve.solve_to_target(
        kin, spec, q, lie.Pose(quat, pos), q, horizon=0.05 * steps, steps=steps).q))
    big = np.asarray(f(q, t.quat, t.pos))[:N_SINGLE]
    one = np.concatenate([np.asarray(f(q[i:i + 1], t.quat[i:i + 1], t.pos[i:i + 1]))
                          for i in range(N_SINGLE)])
    return float(np.abs(one - big).max())


@register("accuracy")
def accuracy_bench(quick: bool = False) -> Section:
    """Float32 kinematics error vs MuJoCo and batch-1 vs batch-4096 IK differences, on device."""
    cell = scene.load_scene()
    rows = [["chain FK (7 bodies + TCP) vs MuJoCo float64", f"{N_FK} configurations",
             f"{_fk_error(cell):.2e} m"]]
    for steps in (1, 20):
        rows.append([f"IK q, batch 1 vs inside batch {N_BATCH}",
                     f"{N_SINGLE} problems, {steps} step(s)", f"{_batch_gap(cell, steps):.2e} rad"])
    notes = ["float32 on the device; max absolute differences. 20 steps start from random "
             "in-limit postures toward Region 1 targets, where rounding differences can grow."]
    header = ["quantity", "sample", "max difference"]
    return Section(f"Numerical accuracy ({jax.devices()[0].device_kind})", header, rows, notes)
