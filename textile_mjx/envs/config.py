"""Configuration of the reach task (trajectory segment 1 of Section 6.2): one frozen dataclass.

Every scale of the reward, the termination tolerances, the IK budget and the physics options
live here, with their units; :func:`default_config` gives the values for the three variants
(``base``, ``ea``, ``em``) and :func:`replace` changes fields with a named error for unknown keys.

Base reward per step (all terms in "steps of progress", so a full 0.03 m step straight toward B
earns about +1)::

    r_base = P(TCP_t) - P(TCP_{t-1})
             + reach_bonus * success - collision_penalty * collision
             - limit_penalty * at_joint_limit - time_penalty - distance_penalty * D(TCP_t)

    P(p) = -progress_scale * D(p) - log_progress * log(1 + D(p) / 0.01 m)
    D(p) = sqrt(|p_xy - B_xy|^2 + (vertical_weight * (p_z - B_z))^2)

P is a potential (Ng et al. 1999): it changes how fast agents learn, not which paths are optimal.
EA (Eq. 13): ``r = r_base - alpha * S`` with ``S = sigmoid(k (||theta_t - theta_{t-1}|| - d))``
(Eq. 12). EM (Eq. 25): ``r = r_EA - cost_scale * sum_i w_i * delta f_i`` with the per-step
increments of f1..f4 from :func:`textile_mjx.costs.step_costs`; the entropy term (f5) lives in
the agent. Why D weighs height, the log term and the penalties' sizes: ``docs/notes/reward.md``.

Example:
    >>> from textile_mjx.envs import config
    >>> cfg = config.default_config("ea")
    >>> cfg.variant, cfg.max_step, cfg.episode_length
    ('ea', 0.03, 120)
    >>> config.replace(cfg, alpha=0.2).alpha
    0.2
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import numpy as np

from textile_mjx.layouts import LayoutConfig, LayoutConfigError

__all__ = [
    "MODES",
    "SEGMENTS",
    "VARIANTS",
    "InvalidConfigError",
    "ReachConfig",
    "UnknownConfigKeyError",
    "default_config",
    "layout_config",
    "replace",
]

VARIANTS = ("base", "ea", "em")
CLEARANCES = ("certified", "exact")
MODES = ("kinematic", "physics")
SEGMENTS = (1, 2, 3)


class InvalidConfigError(ValueError):
    """A config value is out of its valid range."""


class UnknownConfigKeyError(KeyError):
    """A config key does not exist; the message lists the valid keys."""


@dataclass(frozen=True)
class ReachConfig:
    """Reach task A -> B (segment 1), SI units: angles in rad (``_deg``: degrees), time in s."""

    variant: str = "base"  # base | ea | em (observation and reward)
    mode: str = "kinematic"  # kinematic: qpos <- IK; physics: position servos + mjx.step
    # the cycle's trajectory segment (Section 6.2): 1 A -> B, the paper's task (B in Region 1,
    # the spool on the table below it); 2 B -> C with the spool held (grasped at B, see
    # scene.TaskConstants.grasp_*; C in Region 2); 3 C -> A, the spool placed on the platform
    # below C. The episode's point (reset_at's ``b``) is B in segment 1 and C in 2 and 3.
    segment: int = 1
    # observation extension "goal direction" (0 = off: the paper's Eq 7 / Eq 9 state exactly):
    # s > 0 appends g = delta / (|delta| + s) (3,), the direction to B, of length 0 at B and
    # -> 1 far from it, so the last centimetres are resolved on the scale s [m]
    goal_direction_scale: float = 0.0
    # training extension "exploring starts" (0 = off: every episode starts near A, as in the
    # paper): with this probability ``reset(rng)`` starts the TCP at a random point above B
    # instead (within +-explore_start_xy horizontally, explore_start_height above it), so that
    # the final descent is learnt before the route to it; ``reset_at`` (the held-out evaluation)
    # always starts near A
    explore_start_prob: float = 0.0
    explore_start_xy: float = 0.03  # [m]
    explore_start_height: tuple[float, float] = (0.02, 0.30)  # [m] above B
    # () above the goal as just said; or ((x0, y0, z0), (x1, y1, z1)) [m]: the exploring
    # starts uniform in this world box instead, a reverse curriculum over a whole route (e.g.
    # segment 2's way over the gantry, where the start's greedy direction hits the cross beam)
    explore_start_box: tuple = ()
    # extension "layouts" (layout_max_boxes = 0: off, the paper's one cell): per episode, the
    # table's obstacle boxes are drawn anew (textile_mjx.layouts.sample: layout_min_boxes to
    # layout_max_boxes boxes of half sizes within [layout_half_lo, layout_half_hi] [m], any
    # yaw, standing on the table; the spool at least layout_spool_gap [m] from each and each
    # at least layout_goal_gap [m] from the arm at its goal configuration (the env's IK there:
    # ReachEnv.goal_capsules), each box the first of layout_candidates draws that is), and the
    # observation lists them
    # (:func:`textile_mjx.envs.reach.layout_observation`). The gantry and platform stay.
    # (the ranges' defaults are LayoutConfig's)
    layout_max_boxes: int = 0
    layout_min_boxes: int = LayoutConfig.min_boxes
    layout_half_lo: tuple[float, float, float] = LayoutConfig.half_lo
    layout_half_hi: tuple[float, float, float] = LayoutConfig.half_hi
    layout_spool_gap: float = LayoutConfig.spool_gap
    layout_goal_gap: float = LayoutConfig.goal_gap
    layout_candidates: int = LayoutConfig.candidates
    # action: a in [-1, 1]^3 -> dTCP = max_step * a / max(1, |a|): the step's norm is <= max_step
    max_step: float = 0.03
    episode_length: int = 120  # time limit in steps (>= 2 x the 50-step minimum of |A - B|)
    start_noise: float = 0.01  # half width of the uniform perturbation of the start TCP around A
    control_dt: float = 0.1  # duration of one env step; joint motion <= Table 2 speed x control_dt
    # IK: K differential steps per env step (textile_mjx.ik.solve.solve_to_target)
    ik_steps: int = 4
    reset_ik_steps: int = 8  # from home to the perturbed start (|perturbation| <= 1.8 cm)
    ik_posture_cost: float = 1e-3
    ik_lm_damping: float = 1e-2
    # the step's clearance (textile_mjx.collision): "certified" (a broadphase, a few exact pairs
    # and a certificate that the skipped ones are farther: the same d_min, collision flag and
    # spool-excluded d_min for a sixth of the bytes) or "exact" (every pair's exact distance)
    clearance: str = "certified"
    # termination
    success_tolerance: float = 0.01  # TCP within this of B ...
    success_angle_deg: float = 5.0  # ... and the tool within this of vertical-down
    joint_limit_margin: float = float(np.deg2rad(0.5))  # "at a joint limit" within this margin
    # base reward
    progress_scale: float = 1.0 / 0.03  # per metre of progress toward B
    vertical_weight: float = 0.5  # weight of the height error in the progress distance D
    log_progress: float = 3.0  # weight of the log term of the progress potential (last cm)
    reach_bonus: float = 10.0
    collision_penalty: float = 10.0
    limit_penalty: float = 10.0
    time_penalty: float = 0.05
    distance_penalty: float = 0.0  # per metre of D, every step (> 0 invites early crashes)
    # EA (Eqs 12-13)
    alpha: float = 0.0
    stability_k: float = 20.0  # [1/rad]
    stability_d: float = 0.15  # [rad], centre of the sigmoid
    # EM (Eq 25): weights of f1..f4 increments, and the safety sub-cost parameters (Eq 16-20)
    cost_scale: float = 0.0
    w_time: float = 1.0  # f1 increment [s]
    w_energy: float = 1.0  # f2 increment [rad]
    w_safety: float = 0.1  # f3 increment
    w_smooth: float = 100.0  # f4 increment [m^2]
    safety_sigma: float = 0.3  # C_r width [rad]
    max_joint_acc_factor: float = 5.0  # a_max = factor x v_max [1/s]
    d_safe: float = 0.05  # C_d safe distance [m]
    d_delta: float = 0.01  # C_d slope [m]
    safety_weights: tuple[float, float, float, float] = (1.0, 1.0, 1.0, 1.0)
    # the safety cost (not the collision test) leaves the spool out while the TCP is within this
    # horizontal distance of the hole's axis: the fingers (0.028 m) fit the hole (0.035 m)
    insertion_radius: float = 0.005
    # physics mode
    physics_substeps: int = 50  # mjx.step calls per env step (control_dt / model timestep)
    gravity_compensation: bool = True  # feed qfrc_bias forward, as an industrial servo does
    physics_contacts: bool = False  # MJX contacts in physics mode (collision = clearance < 0)

    def __post_init__(self):
        _validate(self)


def _validate(cfg: ReachConfig) -> None:
    if cfg.variant not in VARIANTS:
        raise InvalidConfigError(f"variant {cfg.variant!r} is not one of {VARIANTS}")
    if cfg.mode not in MODES:
        raise InvalidConfigError(f"mode {cfg.mode!r} is not one of {MODES}")
    if cfg.clearance not in CLEARANCES:
        raise InvalidConfigError(f"clearance {cfg.clearance!r} is not one of {CLEARANCES}")
    if cfg.segment not in SEGMENTS:
        raise InvalidConfigError(f"segment {cfg.segment!r} is not one of {SEGMENTS}")
    if cfg.segment == 2 and cfg.mode == "physics":
        raise InvalidConfigError("segment 2 (the spool held) runs in kinematic mode only: the "
                                 "physics mode has no model of the held spool's load")
    positive = ("max_step", "control_dt", "success_tolerance", "success_angle_deg",
                "progress_scale", "stability_k", "safety_sigma", "max_joint_acc_factor",
                "d_delta")
    for name in positive:
        if not getattr(cfg, name) > 0:
            raise InvalidConfigError(f"{name} must be > 0, got {getattr(cfg, name)!r}")
    for name in ("episode_length", "ik_steps", "reset_ik_steps", "physics_substeps"):
        value = getattr(cfg, name)
        if not (isinstance(value, int) and value >= 1):
            raise InvalidConfigError(f"{name} must be an integer >= 1, got {value!r}")
    non_negative = ("start_noise", "reach_bonus", "collision_penalty", "limit_penalty",
                    "time_penalty", "distance_penalty", "vertical_weight", "log_progress",
                    "alpha", "cost_scale", "w_time", "w_energy", "w_safety", "w_smooth",
                    "joint_limit_margin", "insertion_radius", "goal_direction_scale",
                    "ik_posture_cost", "ik_lm_damping",
                    "d_safe")
    for name in non_negative:
        if not getattr(cfg, name) >= 0:
            raise InvalidConfigError(f"{name} must be >= 0, got {getattr(cfg, name)!r}")
    if not 0.0 <= cfg.explore_start_prob <= 1.0:
        raise InvalidConfigError(
            f"explore_start_prob must be in [0, 1], got {cfg.explore_start_prob!r}")
    if not cfg.explore_start_xy >= 0:
        raise InvalidConfigError(f"explore_start_xy must be >= 0, got {cfg.explore_start_xy!r}")
    if cfg.explore_start_box != ():
        try:
            box = np.asarray(cfg.explore_start_box, dtype=float)
        except (TypeError, ValueError):
            box = np.zeros(0)
        if box.shape != (2, 3) or not np.all(np.isfinite(box)) or np.any(box[0] > box[1]):
            raise InvalidConfigError("explore_start_box must be () or ((x0, y0, z0), (x1, y1, "
                                     f"z1)) with x0 <= x1 etc., got {cfg.explore_start_box!r}")
    lo_h, hi_h = cfg.explore_start_height
    if not cfg.success_tolerance < lo_h <= hi_h:
        raise InvalidConfigError(
            "explore_start_height must be (low, high) with success_tolerance < low <= high, "
            f"got {cfg.explore_start_height!r}")
    if len(cfg.safety_weights) != 4:
        raise InvalidConfigError("safety_weights must hold 4 weights (w1..w4 of Eq 16)")
    _validate_layouts(cfg)


def _validate_layouts(cfg: ReachConfig) -> None:
    if not (isinstance(cfg.layout_max_boxes, int) and cfg.layout_max_boxes >= 0):
        raise InvalidConfigError(
            f"layout_max_boxes must be an integer >= 0, got {cfg.layout_max_boxes!r}")
    if cfg.layout_max_boxes > 0:
        if cfg.segment != 1:
            raise InvalidConfigError("layouts (layout_max_boxes > 0) are drawn for segment 1 "
                                     f"only, got segment {cfg.segment}")
        try:
            layout_config(cfg)
        except LayoutConfigError as e:
            raise InvalidConfigError(f"layout ranges: {e}") from e


def layout_config(cfg: ReachConfig) -> LayoutConfig:
    """The :class:`textile_mjx.layouts.LayoutConfig` of ``cfg``'s ``layout_*`` fields."""
    return LayoutConfig(min_boxes=cfg.layout_min_boxes, max_boxes=cfg.layout_max_boxes,
                        half_lo=tuple(cfg.layout_half_lo), half_hi=tuple(cfg.layout_half_hi),
                        spool_gap=cfg.layout_spool_gap, goal_gap=cfg.layout_goal_gap,
                        candidates=cfg.layout_candidates)


_VARIANT_DEFAULTS = {
    "base": {},
    "ea": {"alpha": 0.5},
    "em": {"alpha": 0.5, "cost_scale": 1.0},
}


def default_config(variant: str = "base", **overrides) -> ReachConfig:
    """The default config of ``variant`` (``base``, ``ea`` or ``em``) with ``overrides`` applied."""
    if variant not in VARIANTS:
        raise InvalidConfigError(f"variant {variant!r} is not one of {VARIANTS}")
    return replace(ReachConfig(variant=variant, **_VARIANT_DEFAULTS[variant]), **overrides)


def replace(cfg: ReachConfig, **changes) -> ReachConfig:
    """A copy of ``cfg`` with ``changes``; an unknown key raises :class:`UnknownConfigKeyError`."""
    valid = {f.name for f in dataclasses.fields(ReachConfig)}
    unknown = sorted(set(changes) - valid)
    if unknown:
        raise UnknownConfigKeyError(
            f"unknown config key(s) {unknown}; valid keys: {', '.join(sorted(valid))}"
        )
    changes = {k: _tuples(v) for k, v in changes.items()}
    return dataclasses.replace(cfg, **changes)


def _tuples(value):
    """Lists (from TOML or JSON) as tuples, nested ones too: configs stay hashable."""
    return tuple(_tuples(v) for v in value) if isinstance(value, (list, tuple)) else value
