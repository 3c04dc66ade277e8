"""Per-step rewards of the reach task: base, EA (Eq. 13) and EM (Eq. 25), as pure functions.

The formulas and scales are documented in :mod:`textile_mjx.envs.config`.

Example:
    >>> import jax.numpy as jnp
    >>> from textile_mjx.envs import config, reward
    >>> cfg = config.default_config("base")
    >>> r = reward.base_reward(cfg, dist_prev=0.50, dist=0.47, success=False,
    ...                        collision=False, at_limit=False)
    >>> round(float(r), 4)
    1.1319
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from textile_mjx import costs
from textile_mjx.costs import PathCosts
from textile_mjx.envs.config import ReachConfig

__all__ = ["base_reward", "em_penalty", "progress_distance", "total_reward"]


def progress_distance(cfg: ReachConfig, tcp, b) -> jax.Array:
    """``D = sqrt(|tcp_xy - b_xy|^2 + (vertical_weight (tcp_z - b_z))^2)`` [m] (see config)."""
    d = tcp - b
    sq = jnp.sum(d[..., :2] ** 2, -1) + (cfg.vertical_weight * d[..., 2]) ** 2
    return jnp.where(sq > 0, jnp.sqrt(jnp.where(sq > 0, sq, 1.0)), 0.0)  # gradient 0 at B


def base_reward(cfg: ReachConfig, dist_prev, dist, success, collision, at_limit) -> jax.Array:
    """Base reward: progress toward B, reach bonus, collision/limit, time and distance penalties.

    Args:
        cfg: the task config (scales). dist_prev, dist: progress distances D (see
            :func:`progress_distance`) before and after the step [m]. success, collision,
            at_limit: the step's flags (bool).
    """
    return (
        cfg.progress_scale * (dist_prev - dist)
        + cfg.log_progress * (jnp.log1p(dist_prev / 0.01) - jnp.log1p(dist / 0.01))
        + cfg.reach_bonus * jnp.asarray(success, jnp.float32)
        - cfg.collision_penalty * jnp.asarray(collision, jnp.float32)
        - cfg.limit_penalty * jnp.asarray(at_limit, jnp.float32)
        - cfg.time_penalty
        - cfg.distance_penalty * dist
    )


def em_penalty(cfg: ReachConfig, increments: PathCosts) -> jax.Array:
    """``cost_scale * (w1 df1 + w2 df2 + w3 df3 + w4 df4)``: one step's MIEGO shaping (Eq. 25)."""
    w = jnp.array([cfg.w_time, cfg.w_energy, cfg.w_safety, cfg.w_smooth])
    return cfg.cost_scale * jnp.dot(w, increments.as_array())


def total_reward(cfg: ReachConfig, r_base, stability, increments: PathCosts) -> jax.Array:
    """The variant's reward: base; EA = base - alpha S (Eq. 13); EM = EA - MIEGO increments."""
    if cfg.variant == "base":
        return r_base
    r_ea = costs.ea_reward(r_base, stability, cfg.alpha)
    if cfg.variant == "ea":
        return r_ea
    return r_ea - em_penalty(cfg, increments)
