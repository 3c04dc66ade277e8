"""One interface over two kinematics backends for the IK loop: the serial chain and MJX.

``make_kinematics(model, site_id, backend)`` returns a function ``q -> (pose, jac)`` with the
contract of :func:`textile_mjx.ik.chain.chain_kinematics`: the site pose in the world and its
world-aligned (6, n) Jacobian (rows linear then angular, as ``mj_jacSite``). Model arrays are
closed over, so the function jits into a program with the model as constants.

- ``"chain"`` (default, the hot path): :mod:`textile_mjx.ik.chain`, built once from the model.
- ``"mjx"`` (the reference): ``mjx.kinematics`` + ``mjx.com_pos`` + ``mjx.jac`` on the full model.
  Every joint of the model must be an arm joint (``nq == nv == n``), as in the cell.

``benchmarks`` (``python -m textile_mjx.bench --only ik``) measure both; the chain is faster on
CPU and GPU (see BENCHMARKS.md), hence the default.

Example:
    >>> import jax.numpy as jnp
    >>> from textile_mjx import scene
    >>> from textile_mjx.ik.kinematics import make_kinematics
    >>> cell = scene.load_scene()
    >>> kin = make_kinematics(cell.model, cell.ids.tcp_site)
    >>> pose, jac = kin(jnp.asarray(cell.task.home_qpos))
    >>> pose.pos.shape, jac.shape
    ((3,), (6, 6))
"""

from __future__ import annotations

from collections.abc import Callable

import jax
import jax.numpy as jnp
import mujoco

from textile_mjx.ik.chain import Chain, ChainError, build_chain, chain_kinematics
from textile_mjx.ik.lie import Pose, quat_mul

__all__ = ["BACKENDS", "KinematicsFn", "UnknownBackendError", "make_kinematics"]

KinematicsFn = Callable[[jax.Array], tuple[Pose, jax.Array]]
BACKENDS = ("chain", "mjx")


class UnknownBackendError(ValueError):
    """The kinematics backend name is not one of :data:`BACKENDS`."""


def _chain_backend(chain: Chain) -> KinematicsFn:
    def kin(q: jax.Array) -> tuple[Pose, jax.Array]:
        return chain_kinematics(chain, q)

    return kin


def _mjx_backend(model: mujoco.MjModel, site_id: int, chain: Chain) -> KinematicsFn:
    from mujoco import mjx

    if not (model.nq == model.nv == chain.n):
        raise ChainError(
            f"the mjx backend needs every joint on the chain (nq={model.nq}, nv={model.nv}, "
            f"chain joints={chain.n})"
        )
    mx = mjx.put_model(model)
    d0 = mjx.make_data(mx)
    body = int(model.site_bodyid[site_id])
    site_quat = model.site_quat[site_id].copy()

    def kin(q: jax.Array) -> tuple[Pose, jax.Array]:
        d = mjx.com_pos(mx, mjx.kinematics(mx, d0.replace(qpos=q)))
        pos = d.site_xpos[site_id]
        quat = quat_mul(d.xquat[body], jnp.asarray(site_quat, q.dtype))
        jacp, jacr = mjx.jac(mx, d, pos, body)
        return Pose(quat, pos), jnp.concatenate([jacp.T, jacr.T], axis=0)[:, chain.dof_adr]

    return kin


def make_kinematics(model: mujoco.MjModel, site_id: int, backend: str = "chain") -> KinematicsFn:
    """Build ``q (n,) [rad] -> (site pose, (6, n) world-aligned Jacobian)`` for ``site_id``.

    Raises:
        UnknownBackendError: ``backend`` is not ``"chain"`` or ``"mjx"``.
        ChainError: the site does not end a serial hinge chain (see :func:`build_chain`).
    """
    if backend not in BACKENDS:
        raise UnknownBackendError(f"unknown kinematics backend {backend!r}; choose from {BACKENDS}")
    chain = build_chain(model, site_id)
    if backend == "chain":
        return _chain_backend(chain)
    return _mjx_backend(model, site_id, chain)
