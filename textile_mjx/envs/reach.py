"""The reach tasks of the yarn cycle (Section 6.2) as batched, jit-able environments.

Segment 1 is the paper's task, A -> B (``ReachConfig.segment``), the spool on the table below
B. Segment 2 carries the spool from B to C (Region 2), held at the gripper's ``grasp`` site and
colliding with the cell (:func:`textile_mjx.collision.held.clearance_holding`); segment 3
returns from C to A with the spool placed below C. The grasp and the placing between them are
the straight vertical moves of :mod:`textile_mjx.cycle`.

The API is Brax's (``brax.envs.base.Env``): ``reset(rng) -> State`` and ``step(state, action)
-> State`` with ``State(pipeline_state, obs, reward, done, metrics, info)``, so Brax's wrappers
and training pieces apply. One step (kinematic mode, the default)::

    a in [-1, 1]^3 -> dTCP = max_step * a / max(1, |a|)      (norm <= max_step = 0.03 m)
    target = TCP + dTCP, tool vertical-down, yaw following the target's azimuth
    q' = K differential IK steps (QP, joint range and Table 2 speed x control_dt)
    link poses from the chain kinematics -> clearance d_min (analytic, differentiable)
    obs, reward (base / EA / EM), done (success | collision | joint limit | time limit)

In physics mode q' is the servos' set point and ``mjx.step`` runs ``physics_substeps`` times
(gravity fed forward). ``pipeline_state`` is :class:`ArmState` (qpos, mocap_pos) in kinematic
mode, the full ``mjx.Data`` in physics mode; :func:`mjx_data` turns either into ``mjx.Data``.

Example:
    >>> import jax, jax.numpy as jnp
    >>> from textile_mjx import envs
    >>> env = envs.make("reach_ea")
    >>> state = jax.jit(env.reset)(jax.random.PRNGKey(0))
    >>> state.obs.shape, env.action_size
    ((13,), 3)
    >>> state = jax.jit(env.step)(state, jnp.array([-1.0, 0.0, 0.0]))
    >>> bool(state.metrics["d_min"] > 0), bool(state.done)
    (True, False)
"""

from __future__ import annotations

import functools
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from brax.envs.base import Env, State

from textile_mjx import collision, costs, layouts, scene
from textile_mjx.costs._util import safe_norm
from textile_mjx.envs import reward
from textile_mjx.envs.config import InvalidConfigError, ReachConfig, default_config, layout_config
from textile_mjx.envs.kinematics import ArmKinematics
from textile_mjx.envs.starts import EpisodeStarts
from textile_mjx.ik import lie
from textile_mjx.ik import solve as ik

__all__ = ["LAYOUT_FEATURES", "ArmState", "ReachEnv", "layout_observation", "mjx_data",
           "observation", "scale_action", "tool_tilt"]

#: numbers per box in :func:`layout_observation`
LAYOUT_FEATURES = 9


class ArmState(NamedTuple):
    """Kinematic-mode MuJoCo state: ``qpos`` (6,) [rad], ``mocap_pos`` (1, 3) spool origin [m]."""

    qpos: jax.Array
    mocap_pos: jax.Array


def scale_action(action: jax.Array, max_step: float) -> jax.Array:
    """TCP translation (3,) [m] of action ``a`` (3,): ``max_step * a / max(1, |a|)``."""
    return max_step * action / jnp.maximum(1.0, safe_norm(action))  # gradient 0, not NaN, at 0


def tool_tilt(tcp_rot: jax.Array) -> jax.Array:
    """Angle [rad] between the tool axis (TCP z, from ``tcp_rot`` (3, 3)) and world -z.

    As ``atan2`` of the axis' horizontal and downward parts: finite gradient at tilt 0, where
    ``arccos(-z_z)`` has an infinite one (and gradients through a step would be NaN)."""
    return jnp.arctan2(safe_norm(tcp_rot[:2, 2]), -tcp_rot[2, 2])


def observation(variant: str, tcp, theta, delta, done, goal_scale: float = 0.0) -> jax.Array:
    """Base (Eq. 7): ``[TCP, delta, Done]`` (7,); EA/EM (Eq. 9): ``[TCP, theta, delta, Done]``.

    ``goal_scale`` > 0 appends the named extension "goal direction",
    ``delta / (|delta| + goal_scale)`` (3,) (``ReachConfig.goal_direction_scale``).
    """
    done = jnp.asarray(done, tcp.dtype)[None]
    parts = [tcp, delta, done] if variant == "base" else [tcp, theta, delta, done]
    if goal_scale > 0:
        parts.append(delta / (safe_norm(delta) + goal_scale))
    return jnp.concatenate(parts)


def layout_observation(layout: layouts.Layout, boxes: int) -> jax.Array:
    """The first ``boxes`` boxes of ``layout`` as a padded list, (boxes * 9,) flattened.

    Per box: its centre (3,) [m] (world), half sizes (3,) [m], ``cos 2 yaw``, ``sin 2 yaw``
    (a box turned by pi is the same box) and 1; a box left out of the layout is all zeros (its
    last number, the mask, 0), so the list's length does not depend on the count.

    Example:
        >>> import jax.numpy as jnp
        >>> from textile_mjx import layouts
        >>> lay = layouts.Layout(jnp.array([[0.7, -1.0, 0.9], [0.0, 0.0, -10.0]]),
        ...                      jnp.full((2, 3), 0.05), jnp.zeros(2), jnp.array([True, False]))
        >>> layout_observation(lay, 2).reshape(2, 9)[:, -1].tolist()
        [1.0, 0.0]
    """
    on = layout.active[:boxes, None]
    yaw = 2.0 * layout.yaw[:boxes, None]
    feats = jnp.concatenate([layout.center[:boxes], layout.half[:boxes], jnp.cos(yaw),
                             jnp.sin(yaw), jnp.ones_like(yaw)], axis=-1)
    return jnp.where(on, feats, 0.0).reshape(-1)


def mjx_data(env: ReachEnv, pipeline_state):
    """``mjx.Data`` (after kinematics) of a ``pipeline_state``, for viewers and renderers."""
    from mujoco import mjx

    if not isinstance(pipeline_state, ArmState):
        return pipeline_state
    mx = env.cell.mjx_model
    d = mjx.make_data(mx).replace(qpos=pipeline_state.qpos, mocap_pos=pipeline_state.mocap_pos)
    if env.holding:  # the held spool turns with the gripper
        if jnp.ndim(pipeline_state.qpos) != 1:
            raise ValueError("mjx_data takes one state (vmap for a batch)")
        rot = env.held_spool_pose(pipeline_state.qpos)[1]
        d = d.replace(mocap_quat=lie.mat_to_quat(rot)[None].astype(d.mocap_quat.dtype))
    return mjx.kinematics(mx, d)



class _Frame(NamedTuple):
    """Everything a step derives from the arm's joint angles."""

    tcp: jax.Array  # (3,)
    spool: jax.Array  # (3,) the spool's origin (moves with the gripper while held)
    tilt: jax.Array  # ()
    clear: collision.Clearance  # every obstacle, the spool included: the collision test
    d_cost: jax.Array  # () the clearance the safety cost sees (no spool while inserting)


class ReachEnv(EpisodeStarts, Env):
    """Reach a goal with the tool vertical-down (see the module docstring and ``config``)."""

    def __init__(self, cfg: ReachConfig | None = None, cell: scene.Scene | None = None):
        self.cfg = cfg = default_config() if cfg is None else cfg
        self.cell = cell = scene.load_scene() if cell is None else cell
        self.arm = ArmKinematics(cell)
        self.clearance_model = collision.build(cell)
        self.ik_spec = ik.default_spec(cell, posture_cost=cfg.ik_posture_cost,
                                       lm_damping=cfg.ik_lm_damping)
        t = cell.task
        self._lower, self._upper = np.asarray(t.joint_lower), np.asarray(t.joint_upper)
        self._home = np.asarray(t.home_qpos)
        self._yaw0 = float(np.arctan2(t.A[1], t.A[0]))
        self.holding = cfg.segment == 2
        self._grasp = (np.asarray(t.grasp_pos, np.float32), np.asarray(t.grasp_rot, np.float32))
        self.safety = costs.SafetyParams(
            lower=t.joint_lower, upper=t.joint_upper, vmax=t.max_joint_speed,
            amax=cfg.max_joint_acc_factor * t.max_joint_speed, sigma=cfg.safety_sigma,
            d_safe=cfg.d_safe, delta=cfg.d_delta, w=cfg.safety_weights)
        # IK seeds, solved once here (outside any trace): above the goal for the exploring
        # starts, above the start region for segments 2 and 3
        self._q_above = None
        if cfg.explore_start_prob > 0:
            self._q_above = self._seed_above(self._goal_centre())
        self._q_start = None
        if cfg.segment != 1:
            region = t.region_1 if cfg.segment == 2 else t.region_2
            self._q_start = self._seed_above(np.asarray(region.center), height=0.0)
        self.layout_config = None
        if cfg.layout_max_boxes > 0:
            slots = len(layouts.slots(self.clearance_model))
            if cfg.layout_max_boxes > slots:
                raise InvalidConfigError(f"layout_max_boxes {cfg.layout_max_boxes} > the cell's "
                                         f"{slots} obstacle boxes")
            self.layout_config = layout_config(cfg)
            self._table, self._slots = layouts.table(self.clearance_model), slots
        self._physics = None
        if cfg.mode == "physics":
            from textile_mjx.envs.physics import Physics

            self._physics = Physics(cell, cfg)

    @functools.cached_property
    def jit_reset(self):
        """``jax.jit(self.reset)``, compiled once per environment object."""
        return jax.jit(self.reset)

    @functools.cached_property
    def jit_step(self):
        """``jax.jit(self.step)``, compiled once per environment object."""
        return jax.jit(self.step)

    # ------------------------------------------------------------------ Brax Env interface
    @property
    def observation_size(self) -> int:
        extra = 3 if self.cfg.goal_direction_scale > 0 else 0
        extra += LAYOUT_FEATURES * self.cfg.layout_max_boxes
        return (7 if self.cfg.variant == "base" else 13) + extra

    @property
    def action_size(self) -> int:
        return 3

    @property
    def backend(self) -> str:
        return "mjx"

    def held_spool_pose(self, q: jax.Array) -> tuple[jax.Array, jax.Array]:
        """The pose of a spool held at the grasp site with the arm at ``q`` (6,): its origin
        (3,) [m] and rotation (3, 3)."""
        xpos, xmat, _, _ = self.arm.body_poses(q)
        return self._held_pose(xpos, xmat)

    def _held_pose(self, xpos, xmat):
        pos, rot = (jnp.asarray(x, xpos.dtype) for x in self._grasp)
        return xpos[-1] + xmat[-1] @ pos, xmat[-1] @ rot

    def _start_state(self, q, b, spool, layout=None) -> State:
        cfg = self.cfg
        frame = self._frame(q, spool, layout)
        spool = frame.spool
        carry, _ = costs.step_costs(costs.empty_carry(3), frame.tcp, q, 1.0, cfg.control_dt,
                                    frame.d_cost, self.safety)
        zero = jnp.zeros((), jnp.float32)
        info = {"target": b, "spool_pos": spool, "tcp": frame.tcp, "qpos": q, "carry": carry,
                "elapsed": jnp.zeros((), jnp.int32), "truncation": zero,
                "explore_start": zero}  # 1: an exploring start above B (training resets only)
        if layout is not None:
            info["layout"] = layout
        metrics = self._metrics(frame, zero, zero, zero, jnp.zeros((), bool),
                                costs.PathCosts(zero, zero, zero, zero), zero)
        obs = self._observation(frame.tcp, q, b, 0.0, layout)
        return State(self._pipeline_init(q, spool), obs, zero, zero, metrics, info)

    def step(self, state: State, action: jax.Array) -> State:
        cfg, info = self.cfg, state.info
        if jnp.shape(action) != (3,):
            raise ValueError(
                f"action must have shape (3,) (vmap for a batch), got {jnp.shape(action)}")
        bad_action = ~jnp.all(jnp.isfinite(action))
        action = jnp.where(bad_action, 0.0, action)
        q_prev, tcp_prev = info["qpos"], info["tcp"]
        target = tcp_prev + scale_action(action, cfg.max_step)
        q_set = ik.solve_to_target(self.arm.tcp_kinematics, self.ik_spec, q_prev,
                                   self._target(target), jnp.asarray(self._home, q_prev.dtype),
                                   horizon=cfg.control_dt, steps=cfg.ik_steps).q
        pipeline, q = self._pipeline_step(state.pipeline_state, q_set)
        frame = self._frame(q, info["spool_pos"], info.get("layout"))
        if self.holding:
            pipeline = pipeline._replace(mocap_pos=frame.spool[None])
        new = self._transition(state, pipeline, q, frame, bad_action)
        new.metrics["tracking_error"] = jnp.max(jnp.abs(q_set - q))
        return new

    def step_from(self, state: State, q: jax.Array, tcp: jax.Array, tcp_rot: jax.Array,
                  per_obstacle: jax.Array) -> State:
        """The rest of a kinematic-mode step, from geometry computed elsewhere.

        For a step whose IK and geometry come from another backend (the native MuJoCo + mink
        step of :mod:`textile_mjx.envs.native_gym`): ``q`` (6,) the arm's new joint angles
        [rad], ``tcp`` (3,) [m] and ``tcp_rot`` (3, 3) the TCP site's pose there, and
        ``per_obstacle`` (n_obstacles,) [m] the clearance to each obstacle of the clearance
        model (its ``obstacle_names`` order). Flags, costs, reward, observation and
        termination are those of :meth:`step`.
        """
        if self._physics is not None:
            raise ValueError("step_from is a kinematic-mode step (this env is in physics mode)")
        if self.holding:
            raise ValueError("step_from takes the arm's clearance only: not for segment 2, "
                             "where the held spool collides too")
        n_obstacles = self.clearance_model.n_obstacles
        if jnp.shape(q) != (6,) or jnp.shape(tcp) != (3,) or jnp.shape(tcp_rot) != (3, 3) or (
                jnp.shape(per_obstacle) != (n_obstacles,)):
            raise ValueError(
                f"need q (6,), tcp (3,), tcp_rot (3, 3), per_obstacle ({n_obstacles},); got "
                f"{jnp.shape(q)}, {jnp.shape(tcp)}, {jnp.shape(tcp_rot)}, "
                f"{jnp.shape(per_obstacle)}")
        k = jnp.argmin(per_obstacle)
        clear = collision.Clearance(per_obstacle[k], per_obstacle, jnp.asarray(-1), k)
        frame = self._frame_of(tcp, tcp_rot, clear, state.info["spool_pos"])
        pipeline = ArmState(q, state.pipeline_state.mocap_pos)
        return self._transition(state, pipeline, q, frame, jnp.zeros((), bool))

    # ------------------------------------------------------------------ pieces of a step
    def _target(self, pos: jax.Array):
        yaw = jnp.arctan2(pos[1], pos[0]) - self._yaw0
        return ik.tool_down_pose(pos, self.cell, yaw)

    def clearance_at(self, q: jax.Array, spool_pos: jax.Array,
                     layout: layouts.Layout | None = None) -> collision.Clearance:
        """The collision clearance at joint angles ``q`` (6,) with the spool at ``spool_pos``
        (3,) (ignored while held: the grasp site places it, and it collides too) and the table
        boxes of ``layout`` (None: the cell's own); every ``per_obstacle`` value exact,
        whatever ``cfg.clearance`` the step uses."""
        return self._clearance(*self.arm.body_poses(q)[:2], spool_pos, False, layout)[0]

    def clearance_model_of(self, layout: layouts.Layout | None) -> collision.ClearanceModel:
        """The clearance model of the cell with ``layout``'s table boxes (None: the cell's)."""
        if layout is None:
            return self.clearance_model
        return layouts.clearance_model(self.clearance_model, layout)

    def _clearance(self, xpos, xmat, spool, certified: bool, layout=None):
        cm = self.clearance_model_of(layout)
        if self.holding:
            spool, spool_rot = self._held_pose(xpos, xmat)
            return collision.clearance_holding(cm, xpos, xmat, spool, spool_rot,
                                               certified=certified), spool
        fn = collision.clearance_certified if certified else collision.clearance
        return fn(cm, xpos, xmat, spool), spool

    def _frame(self, q, spool, layout=None) -> _Frame:
        xpos, xmat, tcp, tcp_rot = self.arm.body_poses(q)
        clear, spool = self._clearance(xpos, xmat, spool, self.cfg.clearance == "certified",
                                       layout)
        return self._frame_of(tcp, tcp_rot, clear, spool)

    def _frame_of(self, tcp, tcp_rot, clear: collision.Clearance, spool) -> _Frame:
        # over the hole (the spool's axis), the safety cost leaves the spool out; a held spool
        # hangs under the tool, and its column is the arm's links against it: kept
        if self.holding:
            return _Frame(tcp, spool, tool_tilt(tcp_rot), clear, clear.d_min)
        inserting = jnp.linalg.norm(tcp[:2] - spool[:2]) < self.cfg.insertion_radius
        others = jnp.min(clear.per_obstacle.at[self.clearance_model.spool_obstacle].set(jnp.inf))
        return _Frame(tcp, spool, tool_tilt(tcp_rot), clear,
                      jnp.where(inserting, others, clear.d_min))

    def _flags(self, q, frame: _Frame, b):
        cfg, margin = self.cfg, self.cfg.joint_limit_margin
        at_limit = jnp.any((q <= self._lower + margin) | (q >= self._upper - margin))
        dist = safe_norm(frame.tcp - b)
        tilt_ok = frame.tilt <= np.deg2rad(cfg.success_angle_deg)
        collision = frame.clear.d_min < 0.0  # reaching B touching an obstacle: not a success
        success = (dist <= cfg.success_tolerance) & tilt_ok & ~collision
        return dist, success, collision, at_limit

    def _transition(self, state, pipeline, q, frame: _Frame, bad_action) -> State:
        cfg, info = self.cfg, state.info
        b, q_prev = info["target"], info["qpos"]
        dist, success, collision, at_limit = self._flags(q, frame, b)
        d_prev, d_now = (reward.progress_distance(cfg, p, b) for p in (info["tcp"], frame.tcp))
        # Eq 14 with the step's speed at Table 2's limits: f1 increment = its execution time.
        # A step that leaves the TCP where it was (a zero action, or a non-finite one zeroed
        # above) has path length 0 and speed 0: give it speed 1 so that f1 adds 0 / 1 = 0
        # instead of 0 / 0 = NaN in the reward.
        step_time = jnp.max(jnp.abs(q - q_prev) / jnp.asarray(self.cell.task.max_joint_speed))
        step_len = safe_norm(frame.tcp - info["tcp"])
        moved = step_len > 0
        speed = jnp.where(moved, jnp.where(moved, step_len, 1.0) / jnp.maximum(step_time, 1e-6),
                          1.0)
        carry, inc = costs.step_costs(info["carry"], frame.tcp, q, speed, cfg.control_dt,
                                      frame.d_cost, self.safety)
        s = costs.stability(q_prev, q, cfg.stability_k, cfg.stability_d)
        r_base = reward.base_reward(cfg, d_prev, d_now, success, collision, at_limit)
        r = reward.total_reward(cfg, r_base, s, inc)
        elapsed = info["elapsed"] + 1
        terminal = success | collision | at_limit
        timeout = elapsed >= cfg.episode_length
        done = terminal | timeout
        new_info = {**info, "tcp": frame.tcp, "spool_pos": frame.spool, "qpos": q,
                    "carry": carry, "elapsed": elapsed,
                    "truncation": (timeout & ~terminal).astype(jnp.float32)}
        joint_speed = jnp.abs(q - q_prev) / cfg.control_dt
        metrics = self._metrics(frame, s, jnp.max(joint_speed), r_base, bad_action, inc,
                                success.astype(jnp.float32))
        metrics.update(collision=collision.astype(jnp.float32),
                       at_limit=at_limit.astype(jnp.float32), distance=dist)
        obs = self._observation(frame.tcp, q, b, success, info.get("layout"))
        return state.replace(pipeline_state=pipeline, obs=obs, reward=r,
                             done=done.astype(jnp.float32), metrics=metrics, info=new_info)

    def _observation(self, tcp, q, b, done, layout):
        cfg = self.cfg
        obs = observation(cfg.variant, tcp, q, b - tcp, done, cfg.goal_direction_scale)
        if cfg.layout_max_boxes == 0:
            return obs
        return jnp.concatenate([obs, layout_observation(layout, cfg.layout_max_boxes)])

    def _metrics(self, frame, s, joint_speed, r_base, bad_action, inc, success):
        zero = jnp.zeros((), jnp.float32)
        return {"success": success, "collision": zero, "at_limit": zero, "distance": zero,
                "d_min": frame.clear.d_min, "stability": s, "joint_speed": joint_speed,
                "tilt": frame.tilt, "r_base": r_base, "bad_action": bad_action.astype(jnp.float32),
                "f1": inc.time, "f2": inc.energy, "f3": inc.safety, "f4": inc.smoothness,
                "tracking_error": zero}

    # ------------------------------------------------------------------ kinematic / physics
    def _pipeline_init(self, q, spool):
        if self._physics is None:
            return ArmState(q, spool[None])
        return self._physics.init(q, spool)

    def _pipeline_step(self, pipeline, q_set):
        if self._physics is None:
            return ArmState(q_set, pipeline.mocap_pos), q_set
        data = self._physics.step(pipeline, q_set)
        return data, self._physics.arm_qpos(data)
