"""Where the reach tasks' episodes start: the segment's start, exploring starts, chained
starts. A mixin of :class:`textile_mjx.envs.reach.ReachEnv` (its ``cfg``, ``cell``, ``arm``,
``ik_spec``, ``_target`` and ``_start_state``), kept apart from the step.
"""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp
import numpy as np
from brax.envs.base import State

from textile_mjx import scene
from textile_mjx.ik import solve as ik

__all__ = ["EpisodeStarts"]

#: IK seeds of the starts, per (scene, IK settings, point): solved once per process
_Q_ABOVE: dict = {}


class EpisodeStarts:
    """``reset``, ``reset_at``, ``reset_from`` and the IK seeds they start from."""

    @property
    def episode_region(self) -> scene.Region:
        """Where an episode's point (``reset_at``'s ``b``) is sampled: Region 1 (B) in
        segment 1, Region 2 (C) in segments 2 and 3."""
        t = self.cell.task
        return t.region_1 if self.cfg.segment == 1 else t.region_2

    def goal(self, b: jax.Array) -> jax.Array:
        """The TCP goal (3,) of an episode with point ``b``: B, C, or A in segment 3."""
        if self.cfg.segment == 3:
            return jnp.asarray(self.cell.task.A, jnp.float32)
        return jnp.asarray(b, jnp.float32)

    def reset(self, rng: jax.Array) -> State:
        """A training episode: its point uniform in :attr:`episode_region`, the TCP near the
        segment's start (or, with probability ``explore_start_prob``, above the goal: the
        "exploring starts" extension, see config)."""
        k_b, k_a = jax.random.split(rng)
        b = self.episode_region.uniform(k_b)
        state = self.reset_at(k_a, b)
        if self.cfg.explore_start_prob == 0:
            return state
        k_use, k_start = jax.random.split(jax.random.fold_in(rng, 1))
        near, ok = self._reset_above(k_start, b)
        use = ok & jax.random.bernoulli(k_use, self.cfg.explore_start_prob)
        near.info["explore_start"] = jnp.ones((), jnp.float32)
        return jax.tree_util.tree_map(lambda x, y: jnp.where(use, x, y), near, state)

    def reset_at(self, rng: jax.Array, b: jax.Array) -> State:
        """Reset with the episode's point given (3,) [m] (held-out evaluation): B in segment 1,
        C in segments 2 and 3; ``rng`` perturbs the start (at A, at a B it samples in Region 1,
        at C) by up to ``start_noise`` per axis."""
        cfg, task = self.cfg, self.cell.task
        b = jnp.asarray(b, jnp.float32)
        if jnp.shape(b) != (3,):
            raise ValueError(f"b must have shape (3,) (vmap for a batch), got {jnp.shape(b)}")
        noise = jax.random.uniform(rng, (3,), minval=-1.0, maxval=1.0) * cfg.start_noise
        home = jnp.asarray(self._home, jnp.float32)
        if cfg.segment == 1:
            start, seed, spool = jnp.asarray(task.A) + noise, home, b - self._spool_to_b()
            horizon, steps = 1.0, cfg.reset_ik_steps
        else:
            at = task.region_1.uniform(jax.random.fold_in(rng, 2)) if cfg.segment == 2 else b
            start, seed, spool = at + noise, jnp.asarray(self._q_start), at - self._spool_to_b()
            horizon, steps = 2.0, 2 * cfg.reset_ik_steps
        q = ik.solve_to_target(self.arm.tcp_kinematics, self.ik_spec, seed, self._target(start),
                               home, horizon=horizon, steps=steps).q
        return self._start_state(q, self.goal(b), spool)

    def reset_from(self, q: jax.Array, goal: jax.Array, spool_pos: jax.Array) -> State:
        """An episode that starts at joint angles ``q`` (6,) [rad] with TCP goal ``goal`` (3,)
        and the spool's origin at ``spool_pos`` (3,) (ignored while held: the grasp site places
        it): the next segment of a chained cycle (:mod:`textile_mjx.cycle`)."""
        for name, x, shape in (("q", q, (6,)), ("goal", goal, (3,)),
                               ("spool_pos", spool_pos, (3,))):
            if jnp.shape(x) != shape:
                raise ValueError(f"{name} must have shape {shape} (vmap for a batch), "
                                 f"got {jnp.shape(x)}")
        f32 = functools.partial(jnp.asarray, dtype=jnp.float32)
        return self._start_state(f32(q), f32(goal), f32(spool_pos))

    def _spool_to_b(self) -> jax.Array:
        return jnp.asarray(self.cell.task.spool_to_B, jnp.float32)

    def _goal_centre(self) -> np.ndarray:
        t = self.cell.task
        return np.asarray(t.A) if self.cfg.segment == 3 else np.asarray(
            self.episode_region.center)

    def _reset_above(self, rng: jax.Array, b: jax.Array) -> tuple[State, jax.Array]:
        """A start at a random point above the goal, and whether its IK reached it
        collision-free."""
        cfg = self.cfg
        lo_h, hi_h = cfg.explore_start_height
        r = cfg.explore_start_xy
        offset = jax.random.uniform(rng, (3,), minval=jnp.array([-r, -r, lo_h]),
                                    maxval=jnp.array([r, r, hi_h]))
        goal = self.goal(b)
        spool = b - self._spool_to_b()  # below B or C (segment 2: held, placed by the grasp)
        seed = jnp.asarray(self._q_above, jnp.float32)
        start, steps, horizon = goal + offset, 2 * cfg.reset_ik_steps, 2.0
        if cfg.explore_start_box != ():
            lo, hi = (jnp.asarray(x, jnp.float32) for x in cfg.explore_start_box)
            start = jax.random.uniform(jax.random.fold_in(rng, 3), (3,), minval=lo, maxval=hi)
            # the seed above the goal turned about J1 to the start's azimuth: still tool-down
            centre = self._goal_centre()
            turn = jnp.arctan2(start[1], start[0]) - np.arctan2(centre[1], centre[0])
            seed, steps, horizon = seed.at[0].add(turn), 4 * cfg.reset_ik_steps, 4.0
        home = jnp.asarray(self._home, jnp.float32)
        out = ik.solve_to_target(self.arm.tcp_kinematics, self.ik_spec, seed,
                                 self._target(start), home, horizon=horizon, steps=steps)
        state = self._start_state(out.q, goal, spool)
        return state, out.reached & (state.metrics["d_min"] > 0.01)

    def _seed_above(self, point: np.ndarray, height: float | None = None) -> np.ndarray:
        """Joint angles with the tool vertical-down ``height`` above ``point`` (default: the
        middle of ``explore_start_height``), solved once from home and cached per process."""
        cfg, cell = self.cfg, self.cell
        if height is None:
            lo_h, hi_h = cfg.explore_start_height
            height = (lo_h + hi_h) / 2
        above = np.asarray(point, float) + np.array([0.0, 0.0, height])
        key = (id(cell), cfg.ik_posture_cost, cfg.ik_lm_damping, tuple(above.round(6)))
        if key in _Q_ABOVE and _Q_ABOVE[key][0] is cell:  # (the entry keeps its cell)
            return _Q_ABOVE[key][1]
        target = jnp.asarray(above, jnp.float32)
        home = jnp.asarray(self._home, jnp.float32)
        out = jax.jit(lambda q: ik.solve_to_target(
            self.arm.tcp_kinematics, self.ik_spec, q, self._target(target), q, horizon=4.0,
            steps=80))(home)
        if not bool(out.reached):
            raise RuntimeError(f"the IK found no tool-down pose at {above.round(3).tolist()}")
        _Q_ABOVE[key] = (cell, np.asarray(out.q))
        return _Q_ABOVE[key][1]
