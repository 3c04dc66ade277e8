"""Straight-line IK, the paper's "traditional" planner, and its via-point variant.

``straight_line_policy(env)`` steps the TCP straight at B, ``max_step`` per step (the last step
short), the IK of the env turning each target TCP (tool vertical-down) into joint angles: the
method the paper compares against, which ignores the obstacles. ``via_point_plan`` is what a
roboticist does by hand instead: lift by ``height``, traverse above B, descend, as open-loop
env actions along that polyline; it is also the initial guess of :mod:`.trajopt`.
"""

from __future__ import annotations

from collections.abc import Callable

import jax
import jax.numpy as jnp
import numpy as np

__all__ = ["BaselineInputError", "delta_of", "start_states", "straight_line_policy",
           "via_point_plan", "via_point_plans"]


class BaselineInputError(ValueError):
    """Bad input to a baseline planner (shape, finiteness, range)."""


def delta_of(env, obs: jax.Array) -> jax.Array:
    """``delta = B - TCP`` (3,) [m] from an observation of ``env`` (Eq 7 / Eq 9 layouts)."""
    start = 3 if env.cfg.variant == "base" else 9
    return obs[start:start + 3]


def straight_line_policy(env) -> Callable:
    """``policy(obs, key) -> action``: the step toward B, ``min(|delta|, max_step)`` long."""
    max_step = env.cfg.max_step

    def policy(obs, key):
        del key
        return delta_of(env, obs) / max_step  # |a| > 1 is scaled to a max_step step by the env

    return policy


def via_point_plan(start_tcp, target, height: float, horizon: int, max_step: float,
                   spacing: float = 0.9) -> np.ndarray:
    """Open-loop actions ``(horizon, 3)`` along the polyline start -> start + h -> B + h -> B.

    Args:
        start_tcp, target: (3,) TCP start and B [m].
        height: lift above the higher of the two [m] (0: the straight line).
        horizon: number of actions; a polyline longer than ``horizon`` steps is cut short, a
            shorter one is padded with zero actions (stay at B).
        max_step: the env's step length [m] (action 1 = ``max_step``).
        spacing: step length as a fraction of ``max_step`` (< 1 leaves the IK headroom).
    """
    p0, b = np.asarray(start_tcp, float), np.asarray(target, float)
    if p0.shape != (3,) or b.shape != (3,) or not (np.isfinite(p0).all() and np.isfinite(b).all()):
        raise BaselineInputError(f"start_tcp and target must be finite (3,) arrays, got "
                                 f"{p0.shape} and {b.shape}")
    if height < 0 or horizon < 1 or not 0 < spacing <= 1:
        raise BaselineInputError(f"need height >= 0, horizon >= 1, 0 < spacing <= 1; got "
                                 f"{height}, {horizon}, {spacing}")
    top = max(p0[2], b[2]) + height
    corners = [p0] if height == 0 else [p0, np.r_[p0[:2], top], np.r_[b[:2], top]]
    corners.append(b)
    pts = [corners[0]]
    step = spacing * max_step
    for a, c in zip(corners[:-1], corners[1:], strict=True):
        n = max(1, int(np.ceil(np.linalg.norm(c - a) / step)))
        pts.extend(a + (c - a) * (i / n) for i in range(1, n + 1))
    actions = np.diff(np.asarray(pts), axis=0) / max_step
    out = np.zeros((horizon, 3))
    out[:min(horizon, len(actions))] = actions[:horizon]
    return out


def via_point_plans(start_tcp, targets, heights, horizon: int, max_step: float) -> np.ndarray:
    """:func:`via_point_plan` for every start/target pair and height: ``(N, len(heights),
    horizon, 3)``."""
    start_tcp, targets = np.asarray(start_tcp, float), np.asarray(targets, float)
    return np.stack([np.stack([via_point_plan(s, b, h, horizon, max_step) for h in heights])
                     for s, b in zip(start_tcp, targets, strict=True)])


def start_states(env, targets, key):
    """The start states (a batched ``State``) of the held-out episodes of ``targets`` (N, 3)
    under ``key``: the starts :func:`textile_mjx.evaluate.rollout` uses."""
    from textile_mjx.agents import evaluation

    k_reset, _ = jax.random.split(key)
    return jax.jit(lambda t: evaluation.episode_starts(env, t, k_reset))(
        jnp.asarray(targets, jnp.float32))
