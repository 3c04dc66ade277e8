"""Where the reach tasks' episodes start: the segment's start, exploring starts, chained
starts, and the layout each is in. A mixin of :class:`textile_mjx.envs.reach.ReachEnv` (its
``cfg``, ``cell``, ``arm``, ``ik_spec``, ``layout_config``, ``_target`` and ``_start_state``),
kept apart from the step.
"""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp
import numpy as np
from brax.envs.base import State

from textile_mjx import layouts, scene
from textile_mjx.ik import solve as ik

__all__ = ["LAYOUT_SEED", "EpisodeStarts"]

#: IK seeds of the starts, per (scene, IK settings, point): solved once per process
_Q_ABOVE: dict = {}
#: seed of the evaluation episodes' layouts (:meth:`EpisodeStarts.evaluation_layouts`)
LAYOUT_SEED = 20261223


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
        "exploring starts" extension, see config). Both starts' IK run as one batched solve."""
        k_b, k_a = jax.random.split(rng)
        b = self.episode_region.uniform(k_b)
        if self.cfg.explore_start_prob == 0:
            return self.reset_at(k_a, b)
        k_use, k_start = jax.random.split(jax.random.fold_in(rng, 1))
        lanes = [self._start_at(k_a, b), self._start_above(k_start, b)]
        seeds, starts, goals, spools = (jnp.stack(x) for x in zip(*(lane[:4] for lane in lanes),
                                                                   strict=True))
        layout = self._layout_or_draw(k_a, spools[0], goals[0], None)
        out = self._solve_in_chunks(seeds, starts, [lane[4] for lane in lanes])
        both = jax.vmap(lambda q, g, s: self._start_state(q, g, s, layout))(out.q, goals, spools)
        state, near = (jax.tree_util.tree_map(lambda x, i=i: x[i], both) for i in (0, 1))
        ok = out.reached[1] & (near.metrics["d_min"] > 0.01)  # reached collision-free
        use = ok & jax.random.bernoulli(k_use, self.cfg.explore_start_prob)
        near.info["explore_start"] = jnp.ones((), jnp.float32)
        return jax.tree_util.tree_map(lambda x, y: jnp.where(use, x, y), near, state)

    def reset_at(self, rng: jax.Array, b: jax.Array, layout=None) -> State:
        """Reset with the episode's point given (3,) [m] (held-out evaluation): B in segment 1,
        C in segments 2 and 3; ``rng`` perturbs the start (at A, at a B it samples in Region 1,
        at C) by up to ``start_noise`` per axis. With layouts (``cfg.layout_max_boxes`` > 0),
        ``layout`` (a :class:`textile_mjx.layouts.Layout`) gives the table's boxes; None draws
        them from ``rng`` around the spool below ``b``."""
        b = jnp.asarray(b, jnp.float32)
        if jnp.shape(b) != (3,):
            raise ValueError(f"b must have shape (3,) (vmap for a batch), got {jnp.shape(b)}")
        seed, start, goal, spool, chunks = self._start_at(rng, b)
        layout = self._layout_or_draw(rng, spool, goal, layout)
        steps = self.cfg.reset_ik_steps
        q = ik.solve_to_target(self.arm.tcp_kinematics, self.ik_spec, seed, self._target(start),
                               jnp.asarray(self._home, jnp.float32), horizon=float(chunks),
                               steps=chunks * steps).q
        return self._start_state(q, goal, spool, layout)

    def evaluation_layouts(self, targets: jax.Array) -> layouts.Layout:
        """The table's boxes of evaluation episodes at ``targets`` (N, 3) (an env with
        layouts): episode 0 is the paper's own cell, episode i > 0 a draw of
        :func:`textile_mjx.layouts.sample` around its spool from a key of the target's float32
        bits. So a set of targets has fixed layouts, the held-out and the validation sets
        (whose targets differ) different ones, and training (which draws from its own key
        stream) none of them."""
        if self.layout_config is None:
            raise ValueError("this env has no layouts (cfg.layout_max_boxes = 0)")
        targets = jnp.asarray(targets, jnp.float32)

        def one(b):
            key = jax.random.PRNGKey(LAYOUT_SEED)
            for bits in jax.lax.bitcast_convert_type(b, jnp.uint32):
                key = jax.random.fold_in(key, bits)
            return layouts.sample(key, self.layout_config, self._table,
                                  (b - self._spool_to_b())[:2], self._slots,
                                  self.goal_capsules(self.goal(b)))

        paper = layouts.paper_layout(self.clearance_model)
        return jax.tree.map(lambda d, p: d.at[0].set(p), jax.vmap(one)(targets), paper)

    def goal_capsules(self, goal: jax.Array) -> layouts.Capsules:
        """The arm's capsules at its goal configuration for the TCP goal ``goal`` (3,): the
        env's IK from the tool-down configuration above the goal region's centre to the
        tool-down pose at ``goal`` (two chunks of ``reset_ik_steps``, as an exploring start's).
        A drawn layout keeps every box ``layout_goal_gap`` clear of them."""
        from textile_mjx import collision

        seed = jnp.asarray(self._seed_above(self._goal_centre()), jnp.float32)
        q = self._solve_in_chunks(seed[None], jnp.asarray(goal, jnp.float32)[None], [2]).q[0]
        xpos, xmat, _, _ = self.arm.body_poses(q)
        return layouts.Capsules(*collision.capsules(self.clearance_model, xpos, xmat))

    def _layout_or_draw(self, rng: jax.Array, spool: jax.Array, goal: jax.Array, layout):
        """``layout`` checked, or drawn from ``rng`` around ``spool`` (3,) and clear of the arm
        at ``goal`` (3,); None without layouts."""
        if self.layout_config is None:
            if layout is not None:
                raise ValueError("a layout was given to an env without layouts "
                                 "(cfg.layout_max_boxes = 0)")
            return None
        if layout is None:
            return layouts.sample(jax.random.fold_in(rng, 5), self.layout_config, self._table,
                                  spool[:2], self._slots, self.goal_capsules(goal))
        layout = layouts.Layout(*(jnp.asarray(x, jnp.bool_ if i == 3 else jnp.float32)
                                  for i, x in enumerate(layout)))
        shapes = tuple(jnp.shape(x) for x in layout)
        k = self._slots
        if shapes != ((k, 3), (k, 3), (k,), (k,)):
            raise ValueError(f"a layout of this cell has shapes (({k}, 3), ({k}, 3), ({k},), "
                             f"({k},)) (vmap for a batch), got {shapes}")
        return layout

    def _start_at(self, rng: jax.Array, b: jax.Array):
        """The segment's start: ``(seed, start, goal, spool, chunks)``, the IK's seed (6,) and
        target point (3,), the episode's goal and spool origin (3,), and its length in chunks
        of ``reset_ik_steps`` IK steps over 1 s."""
        cfg, task = self.cfg, self.cell.task
        b = jnp.asarray(b, jnp.float32)
        noise = jax.random.uniform(rng, (3,), minval=-1.0, maxval=1.0) * cfg.start_noise
        if cfg.segment == 1:
            home = jnp.asarray(self._home, jnp.float32)
            return home, jnp.asarray(task.A) + noise, self.goal(b), b - self._spool_to_b(), 1
        at = task.region_1.uniform(jax.random.fold_in(rng, 2)) if cfg.segment == 2 else b
        return (jnp.asarray(self._q_start, jnp.float32), at + noise, self.goal(b),
                at - self._spool_to_b(), 2)

    def _start_above(self, rng: jax.Array, b: jax.Array):
        """An exploring start at a random point above the goal, as :meth:`_start_at`'s tuple."""
        cfg = self.cfg
        lo_h, hi_h = cfg.explore_start_height
        r = cfg.explore_start_xy
        offset = jax.random.uniform(rng, (3,), minval=jnp.array([-r, -r, lo_h]),
                                    maxval=jnp.array([r, r, hi_h]))
        goal = self.goal(b)
        spool = b - self._spool_to_b()  # below B or C (segment 2: held, placed by the grasp)
        seed, start, chunks = jnp.asarray(self._q_above, jnp.float32), goal + offset, 2
        if cfg.explore_start_box != ():
            lo, hi = (jnp.asarray(x, jnp.float32) for x in cfg.explore_start_box)
            start = jax.random.uniform(jax.random.fold_in(rng, 3), (3,), minval=lo, maxval=hi)
            # the seed above the goal turned about J1 to the start's azimuth: still tool-down
            centre = self._goal_centre()
            turn = jnp.arctan2(start[1], start[0]) - np.arctan2(centre[1], centre[0])
            seed, chunks = seed.at[0].add(turn), 4
        return seed, start, goal, spool, chunks

    def _solve_in_chunks(self, seeds: jax.Array, starts: jax.Array, chunks: list[int]):
        """The IK of several starts (L,) at once: lane i runs ``chunks[i]`` chunks of
        ``reset_ik_steps`` steps over 1 s each (so ``reset_ik_steps / 1 s`` per step, as
        :meth:`reset_at`'s single solve), then stays; its flags hold over all its chunks."""
        steps, home = self.cfg.reset_ik_steps, jnp.asarray(self._home, jnp.float32)
        targets = jax.vmap(self._target)(starts)
        counts = jnp.asarray(chunks)

        def chunk(out, c):
            new = jax.vmap(lambda q, t: ik.solve_to_target(
                self.arm.tcp_kinematics, self.ik_spec, q, t, home, horizon=1.0,
                steps=steps))(out.q, targets)
            flags = {name: getattr(out, name) & getattr(new, name)
                     for name in ("finite", "qp_converged", "feasible")}
            new = new._replace(reached=new.reached & flags["finite"], **flags)
            live = c < counts
            return jax.tree_util.tree_map(
                lambda n, o: jnp.where(live.reshape((-1,) + (1,) * (n.ndim - 1)), n, o),
                new, out), None

        true = jnp.ones(counts.shape, bool)
        first = ik.ReachResult(seeds, jnp.zeros(counts.shape), jnp.zeros(counts.shape), true,
                               true, true, true)
        out, _ = jax.lax.scan(chunk, first, jnp.arange(max(chunks)))
        return out

    def reset_from(self, q: jax.Array, goal: jax.Array, spool_pos: jax.Array,
                   layout=None) -> State:
        """An episode that starts at joint angles ``q`` (6,) [rad] with TCP goal ``goal`` (3,)
        and the spool's origin at ``spool_pos`` (3,) (ignored while held: the grasp site places
        it): the next segment of a chained cycle (:mod:`textile_mjx.cycle`). With layouts,
        ``layout`` is the table's boxes (needed: there is no key to draw one from)."""
        for name, x, shape in (("q", q, (6,)), ("goal", goal, (3,)),
                               ("spool_pos", spool_pos, (3,))):
            if jnp.shape(x) != shape:
                raise ValueError(f"{name} must have shape {shape} (vmap for a batch), "
                                 f"got {jnp.shape(x)}")
        if self.layout_config is not None and layout is None:
            raise ValueError("this env draws layouts: reset_from needs the layout")
        layout = self._layout_or_draw(None, spool_pos, goal, layout)
        f32 = functools.partial(jnp.asarray, dtype=jnp.float32)
        return self._start_state(f32(q), f32(goal), f32(spool_pos), layout)

    def _spool_to_b(self) -> jax.Array:
        return jnp.asarray(self.cell.task.spool_to_B, jnp.float32)

    def _goal_centre(self) -> np.ndarray:
        t = self.cell.task
        return np.asarray(t.A) if self.cfg.segment == 3 else np.asarray(
            self.episode_region.center)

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
