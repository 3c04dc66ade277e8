"""Gymnasium adapter: one environment on the CPU, NumPy in and out, the very same task.

It wraps the jitted ``reset``/``step`` of a :class:`~textile_mjx.envs.reach.ReachEnv`, so
stable-baselines3 and other Gymnasium users train on exactly the dynamics, rewards and
terminations of the JAX agents. ``terminated`` is success, collision or a joint limit;
``truncated`` is the time limit. ``info`` carries the step's metrics as Python floats.

Example:
    >>> import numpy as np
    >>> from textile_mjx.envs.gym_adapter import TextileReachGym
    >>> env = TextileReachGym("reach_ea")
    >>> obs, info = env.reset(seed=0)
    >>> obs.shape, obs.dtype
    ((13,), dtype('float32'))
    >>> obs, r, terminated, truncated, info = env.step(np.array([-1.0, 0.0, 0.0], np.float32))
    >>> bool(terminated or truncated), round(info["d_min"], 2) > 0
    (False, True)
"""

from __future__ import annotations

import functools

import gymnasium as gym
import jax
import numpy as np

from textile_mjx import envs

__all__ = ["NonFiniteActionError", "TextileReachGym", "observation_bounds"]


class NonFiniteActionError(ValueError):
    """An action with NaN or inf entries was given to the Gymnasium adapter."""


#: Bound on |TCP| coordinates [m]: the arm (2.2 m from the shoulder at z = 1.0 m) stays inside.
TCP_BOUND = 4.0


def observation_bounds(env) -> tuple[np.ndarray, np.ndarray]:
    """Finite (low, high) of the observation: TCP, [theta within the joint range], delta, Done,
    [goal direction, each entry in [-1, 1]], [per layout box: centre within the TCP bound,
    half sizes within [0, the largest drawn], cos and sin in [-1, 1], the mask in [0, 1]]."""
    tcp, delta = np.full(3, TCP_BOUND), np.full(3, 2 * TCP_BOUND)
    parts_lo, parts_hi = [-tcp], [tcp]
    if env.cfg.variant != "base":
        parts_lo.append(env.cell.task.joint_lower)
        parts_hi.append(env.cell.task.joint_upper)
    parts_lo += [-delta, [0.0]]
    parts_hi += [delta, [1.0]]
    if env.cfg.goal_direction_scale > 0:
        parts_lo.append(-np.ones(3))
        parts_hi.append(np.ones(3))
    for _ in range(env.cfg.layout_max_boxes):
        parts_lo += [-tcp, np.zeros(3), -np.ones(2), [0.0]]
        parts_hi += [tcp, np.asarray(env.cfg.layout_half_hi), np.ones(2), [1.0]]
    return (np.concatenate(parts_lo).astype(np.float32),
            np.concatenate(parts_hi).astype(np.float32))


class TextileReachGym(gym.Env):
    """Gymnasium view of a registered reach environment (``envs.names()``)."""

    metadata = {"render_modes": ["rgb_array"]}

    def __init__(self, name: str = "reach", render_mode: str | None = None, env=None,
                 **overrides):
        self.env = envs.make(name, **overrides) if env is None else env
        self.render_mode = render_mode
        low, high = observation_bounds(self.env)
        self.observation_space = gym.spaces.Box(low, high, dtype=np.float32)
        self.action_space = gym.spaces.Box(-1.0, 1.0, (self.env.action_size,), np.float32)
        self._reset, self._step = self.env.jit_reset, self.env.jit_step
        self._state = None
        self._key = jax.random.PRNGKey(0)

    def reset(self, *, seed: int | None = None, options=None):
        """A new episode; ``options={"target": b}`` places B at ``b`` (3,) [m] (held-out
        evaluation: :meth:`~textile_mjx.envs.reach.ReachEnv.reset_at`) instead of sampling it."""
        super().reset(seed=seed)
        if seed is not None:
            self._key = jax.random.PRNGKey(seed)
        self._key, key = jax.random.split(self._key)
        options = dict(options or {})
        target = options.pop("target", None)
        if options:
            raise ValueError(f"unknown reset options {sorted(options)}; valid: ['target']")
        if target is None:
            self._state = self._reset(key)
        else:
            target = np.asarray(target, np.float32)
            if target.shape != (3,) or not np.all(np.isfinite(target)):
                raise ValueError(f"options['target'] must be a finite (3,) point, got {target}")
            self._state = self._reset_at(key, target)
        return np.asarray(self._state.obs, np.float32), self._info()

    @functools.cached_property
    def _reset_at(self):
        return jax.jit(self.env.reset_at)

    def step(self, action):
        self._state = self._step(self._state, self._checked(action))
        return self._outcome()

    def _checked(self, action) -> np.ndarray:
        """``action`` as float32 (3,), after the checks of the Gymnasium boundary."""
        if self._state is None:
            raise RuntimeError("call reset() before step()")
        action = np.asarray(action, np.float32)
        if action.shape != self.action_space.shape:
            raise ValueError(
                f"action must have shape {self.action_space.shape}, got {action.shape}")
        if not np.all(np.isfinite(action)):
            raise NonFiniteActionError(f"action has non-finite entries: {action}")
        return action

    def _outcome(self):
        """``(obs, reward, terminated, truncated, info)`` of the current state."""
        m = self._state.metrics
        terminated = bool(m["success"] or m["collision"] or m["at_limit"])
        truncated = bool(self._state.done) and not terminated
        obs = np.asarray(self._state.obs, np.float32)
        return obs, float(self._state.reward), terminated, truncated, self._info()

    def _info(self) -> dict:
        return {k: float(v) for k, v in self._state.metrics.items()}

    def render(self):
        if self.render_mode != "rgb_array":
            return None
        from textile_mjx import render

        st = self._state
        return render.render_frame(self.env.cell, qpos=np.asarray(st.info["qpos"]),
                                   spool_pos=np.asarray(st.info["spool_pos"]), size=(480, 640))
