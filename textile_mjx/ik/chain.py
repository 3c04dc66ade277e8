"""Serial-chain forward kinematics and geometric Jacobian, built from an ``MjModel`` at load time.

The hot path of the differential IK. :func:`build_chain` walks from a site up to the world and
reads every offset from the compiled model (``body_pos``, ``body_quat``, ``jnt_pos``,
``jnt_axis``, ``qpos0``, ``site_pos``, ``site_quat``): no number is typed here. Fixed bodies
between joints are folded into the preceding offset. :func:`chain_kinematics` repeats MuJoCo's
``mj_kinematics`` for the chain (a hinge turns its body by ``q - qpos0`` about an axis through
its anchor) and returns the site pose with its world-aligned Jacobian (the layout of
``mj_jacSite``: rows ``(linear, angular)``, linear about the site point).

A :class:`Chain` is a pytree of numpy arrays; close over it in jitted functions (it becomes
constants of the compiled program) rather than passing it as an argument.

Example:
    >>> import jax.numpy as jnp
    >>> from textile_mjx import scene
    >>> from textile_mjx.ik import chain
    >>> cell = scene.load_scene()
    >>> ch = chain.build_chain(cell.model, cell.ids.tcp_site)
    >>> pose, jac = chain.chain_kinematics(ch, jnp.asarray(cell.task.home_qpos))
    >>> bool(jnp.allclose(pose.pos, cell.task.A, atol=1e-5)), jac.shape
    (True, (6, 6))
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
import mujoco
import numpy as np

from textile_mjx.ik.lie import Pose, mat_to_quat
from textile_mjx.precision import highest

__all__ = ["Chain", "ChainError", "LinkFrames", "build_chain", "chain_kinematics", "link_frames"]


class ChainError(ValueError):
    """The site is not at the end of a serial chain of hinge joints."""


class Chain(NamedTuple):
    """Serial chain of ``n`` hinges ending at a site; all arrays float64, read from the model.

    Attributes:
        offset_pos: (n, 3) [m] origin of joint ``i``'s body in the frame of body ``i-1`` after its
            joint turned (for ``i = 0``: in the world).
        offset_rot: (n, 3, 3) matching orientations (rotation matrices).
        axis: (n, 3) hinge axes in their bodies' frames (unit); ``axis_skew`` (n, 3, 3) their
            cross-product matrices (Rodrigues: ``R(t) = I + sin t K + (1 - cos t) K^2``).
        anchor: (n, 3) [m] hinge anchors (``jnt_pos``) in their bodies' frames.
        qpos0: (n,) [rad] joint angle at which the offsets hold (``qpos0``).
        tip_pos: (3,) [m] the site in the last joint's body frame; ``tip_rot`` (3, 3) its
            orientation.
        qpos_adr: (n,) int, qpos addresses of the joints; ``dof_adr`` (n,) their dof addresses.
    """

    offset_pos: np.ndarray
    offset_rot: np.ndarray
    axis: np.ndarray
    axis_skew: np.ndarray
    anchor: np.ndarray
    qpos0: np.ndarray
    tip_pos: np.ndarray
    tip_rot: np.ndarray
    qpos_adr: np.ndarray
    dof_adr: np.ndarray

    @property
    def n(self) -> int:
        """Number of joints."""
        return int(self.axis.shape[0])


def _fold(acc: tuple[np.ndarray, np.ndarray], pos: np.ndarray, quat: np.ndarray):
    """Compose a fixed offset (pos, quat) after ``acc`` with MuJoCo's own routines (float64)."""
    p0, q0 = acc
    rotated = np.empty(3)
    mujoco.mju_rotVecQuat(rotated, pos, q0)
    q = np.empty(4)
    mujoco.mju_mulQuat(q, q0, quat)
    return p0 + rotated, q


def _quat2mat(quat: np.ndarray) -> np.ndarray:
    out = np.empty(9)
    mujoco.mju_quat2Mat(out, quat)
    return out.reshape(3, 3)


def build_chain(model: mujoco.MjModel, site_id: int) -> Chain:
    """Extract the serial chain from the world to site ``site_id`` of ``model``.

    Args:
        model: the compiled native model.
        site_id: id of the end site (e.g. ``cell.ids.tcp_site``).

    Returns:
        A :class:`Chain` with one entry per hinge from the root outwards.

    Raises:
        ChainError: ``site_id`` is out of range, a body of the chain has a non-hinge joint or
            more than one joint, or the chain has no joint.
    """
    if not 0 <= site_id < model.nsite:
        raise ChainError(f"site id {site_id} out of range (model has {model.nsite} sites)")
    bodies = []
    b = int(model.site_bodyid[site_id])
    while b != 0:
        bodies.append(b)
        b = int(model.body_parentid[b])
    bodies.reverse()
    acc = (np.zeros(3), np.array([1.0, 0.0, 0.0, 0.0]))
    rows: dict[str, list] = {k: [] for k in ("pos", "quat", "axis", "anchor", "q0", "qadr", "dadr")}
    for b in bodies:
        acc = _fold(acc, model.body_pos[b], model.body_quat[b])
        nj = int(model.body_jntnum[b])
        if nj == 0:
            continue
        name = model.body(b).name
        j = int(model.body_jntadr[b])
        if nj > 1 or model.jnt_type[j] != mujoco.mjtJoint.mjJNT_HINGE:
            raise ChainError(f"body {name!r}: the chain supports exactly one hinge joint per body")
        for key, val in (
            ("pos", acc[0]),
            ("quat", acc[1]),
            ("axis", model.jnt_axis[j]),
            ("anchor", model.jnt_pos[j]),
            ("q0", model.qpos0[model.jnt_qposadr[j]]),
            ("qadr", model.jnt_qposadr[j]),
            ("dadr", model.jnt_dofadr[j]),
        ):
            rows[key].append(np.array(val, copy=True))
        acc = (np.zeros(3), np.array([1.0, 0.0, 0.0, 0.0]))
    if not rows["axis"]:
        raise ChainError(f"site {model.site(site_id).name!r} is not moved by any joint")
    tip = _fold(acc, model.site_pos[site_id], model.site_quat[site_id])
    return Chain(
        offset_pos=np.stack(rows["pos"]),
        offset_rot=np.stack([_quat2mat(x) for x in rows["quat"]]),
        axis=np.stack(rows["axis"]),
        axis_skew=np.stack([np.cross(np.eye(3), a) for a in rows["axis"]]),
        anchor=np.stack(rows["anchor"]),
        qpos0=np.array(rows["q0"], dtype=np.float64),
        tip_pos=tip[0],
        tip_rot=_quat2mat(tip[1]),
        qpos_adr=np.array(rows["qadr"], dtype=np.int64),
        dof_adr=np.array(rows["dadr"], dtype=np.int64),
    )


@highest
def chain_kinematics(chain: Chain, q: jax.Array) -> tuple[Pose, jax.Array]:
    """Site pose and world-aligned geometric Jacobian at joint angles ``q``.

    Args:
        chain: from :func:`build_chain` (closed over).
        q: (n,) joint angles [rad] in chain order (for the cell: the model's qpos).

    Returns:
        ``(pose, jac)``: the site :class:`~textile_mjx.ik.lie.Pose` in the world and ``jac``
        (6, n): rows 0-2 the site point's linear velocity [m/rad], rows 3-5 the angular
        velocity [rad/rad], in world axes, column ``i`` = ``(a_i x (p_site - p_i), a_i)``.
    """
    frames = link_frames(chain, q)
    lin = jnp.cross(frames.axis, frames.site_pos - frames.anchor)
    jac = jnp.concatenate([lin.T, frames.axis.T], axis=0)
    return Pose(mat_to_quat(frames.site_rot), frames.site_pos), jac


class LinkFrames(NamedTuple):
    """World frames along the chain at one ``q`` (see :func:`link_frames`)."""

    rot: jax.Array  # (n, 3, 3) body frames of the joint bodies (MuJoCo's xmat)
    pos: jax.Array  # (n, 3) their origins (MuJoCo's xpos) [m]
    axis: jax.Array  # (n, 3) hinge axes in the world
    anchor: jax.Array  # (n, 3) hinge anchors in the world [m]
    site_rot: jax.Array  # (3, 3) the end site's orientation
    site_pos: jax.Array  # (3,) the end site's position [m]


@highest
def link_frames(chain: Chain, q: jax.Array) -> LinkFrames:
    """World frames of the chain's joint bodies, hinge axes/anchors and the end site at ``q`` (n,).

    The body frames equal MuJoCo's ``xmat``/``xpos`` of the bodies that carry the hinges.
    """
    # Rotation matrices and matrix products (not quaternion element algebra): XLA keeps the
    # products as separate ops, whereas fused element-wise chains got re-computed in every
    # consumer (a 10x larger program, 2x the compile time, and slower).
    dt = q.dtype
    cast = lambda x: jnp.asarray(x, dtype=dt)  # noqa: E731
    rot, pos = jnp.eye(3, dtype=dt), jnp.zeros(3, dt)
    out: dict[str, list] = {"rot": [], "pos": [], "axis": [], "anchor": []}
    for i in range(chain.n):
        pos = pos + rot @ cast(chain.offset_pos[i])
        rot = rot @ cast(chain.offset_rot[i])
        anchor = cast(chain.anchor[i])
        world_anchor = pos + rot @ anchor
        out["axis"].append(rot @ cast(chain.axis[i]))
        out["anchor"].append(world_anchor)
        theta = q[i] - cast(chain.qpos0[i])
        k = cast(chain.axis_skew[i])
        rot = rot @ (jnp.eye(3, dtype=dt) + jnp.sin(theta) * k + (1.0 - jnp.cos(theta)) * (k @ k))
        pos = world_anchor - rot @ anchor
        out["rot"].append(rot)
        out["pos"].append(pos)
    stacked = {k: jnp.stack(v) for k, v in out.items()}
    return LinkFrames(**stacked, site_rot=rot @ cast(chain.tip_rot),
                      site_pos=pos + rot @ cast(chain.tip_pos))
