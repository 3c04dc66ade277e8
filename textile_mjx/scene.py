"""The textile cell: loading the MJCF and the task constants, from one place.

Everything that later code needs to know about the cell -- named ids, the task points A, B and C,
the sampling regions, joint limits and Table 2's joint speed limits -- is read here from the
compiled MJCF (``mjcf/textile_cell.xml``, which attaches ``mjcf/er10_2000.xml``), never typed a
second time.

Example:
    >>> from textile_mjx import scene
    >>> cell = scene.load_scene()
    >>> cell.task.A.round(4).tolist()
    [1.3019, 0.0319, 1.5801]
    >>> cell.task.joint_upper.shape, cell.ids.tcp_site == cell.model.site("er10_tcp").id
    ((6,), True)
"""

from __future__ import annotations

import functools
import os
from dataclasses import dataclass
from pathlib import Path
from typing import NamedTuple

import mujoco
import numpy as np

__all__ = [
    "ARM_PREFIX",
    "CELL_XML",
    "ARM_XML",
    "MJCF_DIR",
    "MJCFNotFoundError",
    "MJCFParseError",
    "MissingNameError",
    "Region",
    "Scene",
    "SceneError",
    "SceneIds",
    "TaskConstants",
    "load_model",
    "load_scene",
]

#: Folder holding the MJCF files; ``TEXTILE_MJX_MJCF_DIR`` overrides it.
_REPO_MJCF = Path(__file__).resolve().parent.parent / "mjcf"
MJCF_DIR = Path(os.environ.get("TEXTILE_MJX_MJCF_DIR", _REPO_MJCF))
CELL_XML = MJCF_DIR / "textile_cell.xml"
ARM_XML = MJCF_DIR / "er10_2000.xml"
#: Prefix the cell gives every element of the attached arm.
ARM_PREFIX = "er10_"
ARM_JOINTS = tuple(f"{ARM_PREFIX}joint{i}" for i in range(1, 7))
HOME_KEY = "home"
#: Region sites thinner than this (half size, m) are flat: that coordinate is fixed.
FLAT_REGION_HALF_SIZE = 1e-3


class SceneError(Exception):
    """Base class of the errors raised while loading the cell."""


class MJCFNotFoundError(SceneError, FileNotFoundError):
    """The MJCF file does not exist."""


class MJCFParseError(SceneError, ValueError):
    """MuJoCo could not parse or compile the MJCF file."""


class MissingNameError(SceneError, KeyError):
    """An element the code looks up by name is absent from the model."""


class Region(NamedTuple):
    """Axis-aligned box of TCP target positions [m], from a box site (centre +- half size)."""

    lo: np.ndarray  # (3,)
    hi: np.ndarray  # (3,)

    @property
    def center(self) -> np.ndarray:
        return 0.5 * (self.lo + self.hi)

    def contains(self, p: np.ndarray, tol: float = 1e-9) -> np.ndarray:
        """Whether points ``p`` (..., 3) lie inside the region (boundary included)."""
        p = np.asarray(p)
        return np.all((p >= self.lo - tol) & (p <= self.hi + tol), axis=-1)

    def uniform(self, key, shape=()):
        """JAX sample(s) uniform in the region: ``shape + (3,)`` positions [m] (jit-able)."""
        import jax

        return jax.random.uniform(key, (*shape, 3), minval=self.lo, maxval=self.hi)


@dataclass(frozen=True)
class SceneIds:
    """Ids of the named elements code looks up (all ints or int arrays of the native model)."""

    arm_joints: np.ndarray  # (6,) joint ids, J1..J6
    arm_qpos: np.ndarray  # (6,) qpos addresses
    arm_dofs: np.ndarray  # (6,) dof addresses
    arm_bodies: np.ndarray  # (7,) link1..link6 + gripper body ids
    arm_actuators: np.ndarray  # (6,) position actuators
    tcp_site: int
    flange_site: int
    grasp_site: int  # on the gripper: a held spool's frame (its bottom centre, z up)
    site_A: int
    site_B: int
    site_C: int
    spool_body: int
    spool_mocap: int
    arm_collision_geoms: np.ndarray  # geoms of the arm that collide (contype 1)
    env_geoms: np.ndarray  # every geom the arm can touch (conaffinity 1)
    beam_geoms: np.ndarray
    obstacle_geoms: np.ndarray
    table_geoms: np.ndarray
    spool_geoms: np.ndarray


@dataclass(frozen=True)
class TaskConstants:
    """Task constants of Section 6.2 and Table 2, in SI units (m, rad, rad/s)."""

    A: np.ndarray  # (3,) start of the TCP
    B: np.ndarray  # (3,) default preparation point above the spool
    C: np.ndarray  # (3,) default placement point
    region_1: Region  # where B may be sampled
    region_2: Region  # where C may be sampled
    spool_to_B: np.ndarray  # (3,) B minus the spool body's origin (bottom centre)
    joint_lower: np.ndarray  # (6,) [rad]
    joint_upper: np.ndarray  # (6,) [rad]
    max_joint_speed: np.ndarray  # (6,) [rad/s], Table 2
    payload_kg: float
    home_qpos: np.ndarray  # (6,) arm joints with the TCP at A, tool vertical-down
    home_tcp_rot: np.ndarray  # (3, 3) TCP orientation at home; its z axis is world -z (tool down)
    # the grasp (site ``grasp`` of the gripper): a held spool's frame in the gripper body frame
    grasp_pos: np.ndarray  # (3,) [m]
    grasp_rot: np.ndarray  # (3, 3) gripper-from-spool rotation
    grasp_depth: float  # [m] how far the TCP sits below B when grasping (fingers in the hole)


@dataclass(frozen=True)
class Scene:
    """The loaded cell: native model, ids and task constants; ``mjx_model`` on demand."""

    path: Path
    model: mujoco.MjModel
    ids: SceneIds
    task: TaskConstants

    @functools.cached_property
    def mjx_model(self):
        """The cell as an ``mjx.Model`` (placed on the default JAX device)."""
        from mujoco import mjx

        return mjx.put_model(self.model)

    def make_data(self, qpos: np.ndarray | None = None) -> mujoco.MjData:
        """Native ``MjData`` at ``qpos`` (arm joints, default: home), after ``mj_forward``."""
        data = mujoco.MjData(self.model)
        data.qpos[self.ids.arm_qpos] = self.task.home_qpos if qpos is None else qpos
        mujoco.mj_forward(self.model, data)
        return data


def load_model(path: str | os.PathLike | None = None) -> mujoco.MjModel:
    """Compile an MJCF file (default: the cell) into a native ``mujoco.MjModel``.

    Raises:
        MJCFNotFoundError: the file does not exist.
        MJCFParseError: MuJoCo rejects the file (the message names the file and MuJoCo's reason).
    """
    path = Path(CELL_XML if path is None else path)
    if not path.is_file():
        raise MJCFNotFoundError(f"MJCF file not found: {path}")
    try:
        return mujoco.MjModel.from_xml_path(str(path))
    except ValueError as err:
        raise MJCFParseError(f"cannot compile MJCF {path}: {err}") from err


@functools.lru_cache(maxsize=4)
def load_scene(path: str | os.PathLike | None = None) -> Scene:
    """Load the cell and gather its ids and task constants (cached per path).

    Raises:
        MJCFNotFoundError, MJCFParseError: see :func:`load_model`.
        MissingNameError: a joint, site, body or geom that the code needs is absent.
    """
    path = Path(CELL_XML if path is None else path).resolve()
    model = load_model(path)
    ids = _gather_ids(model)
    return Scene(path=path, model=model, ids=ids, task=_task_constants(model, ids))


def _id(model: mujoco.MjModel, objtype: mujoco.mjtObj, name: str) -> int:
    i = mujoco.mj_name2id(model, objtype, name)
    if i < 0:
        kind = objtype.name.removeprefix("mjOBJ_").lower()
        raise MissingNameError(f"the cell has no {kind} named {name!r}")
    return i


def _geoms_named(model: mujoco.MjModel, prefix: str) -> np.ndarray:
    found = [i for i in range(model.ngeom) if model.geom(i).name.startswith(prefix)]
    if not found:
        raise MissingNameError(f"the cell has no geom whose name starts with {prefix!r}")
    return np.array(found)


def _gather_ids(model: mujoco.MjModel) -> SceneIds:
    obj = mujoco.mjtObj
    joints = np.array([_id(model, obj.mjOBJ_JOINT, n) for n in ARM_JOINTS])
    bodies = [f"{ARM_PREFIX}link{i}" for i in range(1, 7)] + [f"{ARM_PREFIX}gripper"]
    actuators = [f"{ARM_PREFIX}act_joint{i}" for i in range(1, 7)]
    spool = _id(model, obj.mjOBJ_BODY, "spool")
    if model.body_mocapid[spool] < 0:
        raise MissingNameError("body 'spool' must be a mocap body")
    arm_bodies = np.array([_id(model, obj.mjOBJ_BODY, n) for n in bodies])
    in_arm = np.isin(model.geom_bodyid, arm_bodies)
    return SceneIds(
        arm_joints=joints,
        arm_qpos=model.jnt_qposadr[joints].copy(),
        arm_dofs=model.jnt_dofadr[joints].copy(),
        arm_bodies=arm_bodies,
        arm_actuators=np.array([_id(model, obj.mjOBJ_ACTUATOR, n) for n in actuators]),
        tcp_site=_id(model, obj.mjOBJ_SITE, f"{ARM_PREFIX}tcp"),
        flange_site=_id(model, obj.mjOBJ_SITE, f"{ARM_PREFIX}flange"),
        grasp_site=_id(model, obj.mjOBJ_SITE, f"{ARM_PREFIX}grasp"),
        site_A=_id(model, obj.mjOBJ_SITE, "A"),
        site_B=_id(model, obj.mjOBJ_SITE, "B"),
        site_C=_id(model, obj.mjOBJ_SITE, "C"),
        spool_body=spool,
        spool_mocap=int(model.body_mocapid[spool]),
        arm_collision_geoms=np.flatnonzero(in_arm & (model.geom_contype > 0)),
        env_geoms=np.flatnonzero(~in_arm & (model.geom_conaffinity > 0)),
        beam_geoms=_geoms_named(model, "beam_"),
        obstacle_geoms=_geoms_named(model, "obstacle_"),
        table_geoms=_geoms_named(model, "table_"),
        spool_geoms=_geoms_named(model, "spool_"),
    )


def _region(model: mujoco.MjModel, name: str) -> Region:
    site = model.site(_id(model, mujoco.mjtObj.mjOBJ_SITE, name))
    if site.type[0] != mujoco.mjtGeom.mjGEOM_BOX:
        raise MissingNameError(f"site {name!r} must be a box site giving the region's bounds")
    center, half = model.site_pos[site.id].copy(), model.site_size[site.id].copy()
    half[half < FLAT_REGION_HALF_SIZE] = 0.0  # a sub-millimetre half size marks a flat region
    return Region(lo=center - half, hi=center + half)


def _numeric(model: mujoco.MjModel, name: str) -> np.ndarray:
    return np.array(model.numeric(_id(model, mujoco.mjtObj.mjOBJ_NUMERIC, name)).data)


def _task_constants(model: mujoco.MjModel, ids: SceneIds) -> TaskConstants:
    data = mujoco.MjData(model)
    key = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_KEY, HOME_KEY)
    if key < 0:
        raise MissingNameError(f"the cell has no keyframe named {HOME_KEY!r}")
    mujoco.mj_resetDataKeyframe(model, data, key)
    mujoco.mj_kinematics(model, data)
    speeds = _numeric(model, f"{ARM_PREFIX}max_joint_speed")
    if speeds.shape != (6,):
        raise MissingNameError("numeric 'er10_max_joint_speed' must hold 6 speeds [deg/s]")
    spool_pos = data.xpos[ids.spool_body].copy()
    b = data.site_xpos[ids.site_B].copy()
    grasp_pos, grasp_rot, grasp_depth = _grasp(model, ids, b - spool_pos)
    return TaskConstants(
        A=data.site_xpos[ids.site_A].copy(),
        B=b,
        C=data.site_xpos[ids.site_C].copy(),
        region_1=_region(model, "region_1"),
        region_2=_region(model, "region_2"),
        spool_to_B=b - spool_pos,
        joint_lower=model.jnt_range[ids.arm_joints, 0].copy(),
        joint_upper=model.jnt_range[ids.arm_joints, 1].copy(),
        max_joint_speed=np.deg2rad(speeds),
        payload_kg=float(_numeric(model, f"{ARM_PREFIX}payload_kg")[0]),
        home_qpos=data.qpos[ids.arm_qpos].copy(),
        home_tcp_rot=data.site_xmat[ids.tcp_site].reshape(3, 3).copy(),
        grasp_pos=grasp_pos,
        grasp_rot=grasp_rot,
        grasp_depth=grasp_depth,
    )


def _grasp(model: mujoco.MjModel, ids: SceneIds, spool_to_b: np.ndarray):
    """The grasp site's pose in the gripper frame and the grasp depth; checks that the site
    holds the spool upright on the tool axis with the TCP inside the hole, below B."""
    gripper = int(ids.arm_bodies[-1])
    for site in (ids.grasp_site, ids.tcp_site):
        if model.site_bodyid[site] != gripper:
            raise MissingNameError(f"site {model.site(site).name!r} must be on the gripper body")
    rot = np.empty(9)
    mujoco.mju_quat2Mat(rot, model.site_quat[ids.grasp_site])
    rot = rot.reshape(3, 3)
    pos, tcp = model.site_pos[ids.grasp_site].copy(), model.site_pos[ids.tcp_site]
    tcp_rot = np.empty(9)
    mujoco.mju_quat2Mat(tcp_rot, model.site_quat[ids.tcp_site])
    axis = tcp_rot.reshape(3, 3)[:, 2]  # the tool axis in the gripper frame
    offset = pos - tcp
    depth = float(spool_to_b[2] - offset @ axis)
    if (np.linalg.norm(np.cross(offset, axis)) > 1e-9 or rot[:, 2] @ axis > -1 + 1e-9
            or not 0 < depth < spool_to_b[2]):
        raise MissingNameError(
            "site 'grasp' must lie on the tool axis beyond the TCP, its z axis against the tool "
            f"axis, with the TCP inside the held spool below B (depth {depth:.3f} m)")
    return pos, rot, depth
