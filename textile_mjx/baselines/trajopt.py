"""Gradient-based trajectory optimisation of the path X on the MIEGO objective F(X) (Eq 25).

The decision variables are the env's actions over a fixed horizon, ``u`` ``(H, 3)`` (TCP
translations in units of ``max_step``). A path is the env's own kinematic rollout of ``u``: each
step's target TCP goes through the differentiable QP IK (:mod:`textile_mjx.ik`, tool held
vertical-down), the configuration through the chain kinematics and the analytic clearance
(:mod:`textile_mjx.collision`), so X, theta and d_min are smooth functions of ``u`` and
``jax.grad`` differentiates the whole path. The objective per path is

    J(u) = F(X) + goal_weight * sum_t D_t + terminal_weight * D_H
           + clearance_weight * sum_t max(0, clearance_margin - d_min_t)^2

with ``F = w1 f1 + w2 f2 + w3 f3 + w4 f4`` summed from the env's per-step increments of Eqs 14-21
(the weights of the env's config; ``w5 = 0``: one path, no candidate set) and ``D_t = |TCP_t -
B|``. The goal terms make "reach B, and soon" part of the objective (F alone is minimised by
not moving); the hinge keeps the arm ``clearance_margin`` away from every obstacle.

Batched over spool positions and over several initial guesses per position (multi-start, as
GPU trajectory optimisers do): the via-point polylines of :func:`.straight.via_point_plan` at
``heights`` (0 = the straight line, which goes through the gantry). All problems are solved
together by Adam (``optax``) in one jitted ``lax.scan`` that keeps each problem's best iterate
(feasible before infeasible, then lower J); per position the best start is kept:
a feasible one (it reaches B, tool down, before any collision) of lowest J, else the lowest J.
The result is then executed open-loop in the env (:func:`textile_mjx.evaluate.rollout_actions`)
from the same start states the policies are evaluated from.
"""

from __future__ import annotations

import time
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
import optax

from textile_mjx.baselines.straight import BaselineInputError, start_states, via_point_plans

__all__ = ["TrajOptConfig", "TrajOptResult", "optimise", "prepare"]


class TrajOptConfig(NamedTuple):
    """Trajectory optimisation settings (SI units)."""

    horizon: int = 90  # actions per path (the env's shortest A->B path is about 50)
    iterations: int = 150  # Adam steps
    learning_rate: float = 0.01  # Adam step on the actions (units of max_step)
    heights: tuple[float, ...] = (0.0, 0.15, 0.3)  # initial guesses: via-point lift [m]
    goal_weight: float = 1.0  # per metre of distance to B, per step
    terminal_weight: float = 100.0  # per metre of distance to B after the last action
    clearance_margin: float = 0.02  # [m]
    clearance_weight: float = 1e4  # per m^2 of hinge violation, per step

    def check(self) -> None:
        if self.horizon < 1 or self.iterations < 0 or not self.heights:
            raise BaselineInputError("need horizon >= 1, iterations >= 0 and one height at least")
        for name in ("learning_rate", "goal_weight", "terminal_weight", "clearance_weight"):
            value = getattr(self, name)
            if not (np.isfinite(value) and value >= 0):
                raise BaselineInputError(f"{name} must be finite and >= 0, got {value}")
        if min(self.heights) < 0 or self.clearance_margin < 0:
            raise BaselineInputError("heights and clearance_margin must be >= 0")


class TrajOptResult(NamedTuple):
    """Per spool position (N) the chosen plan; per problem (N, S) its objective."""

    actions: np.ndarray  # (N, H, 3) the chosen plan per position
    start_index: np.ndarray  # (N,) which initial guess (index into heights) it came from
    objective: np.ndarray  # (N, S) J after optimisation, every start
    objective_start: np.ndarray  # (N, S) J of the initial guesses
    feasible: np.ndarray  # (N, S) reaches B before any collision (in the optimised rollout)
    history: np.ndarray  # (iterations, N, S) J along the optimisation
    plan_seconds: float  # wall time of the optimisation of the whole batch, compile excluded
    compile_seconds: float

    @property
    def seconds_per_query(self) -> float:
        return self.plan_seconds / self.actions.shape[0]


def _path_terms(env, cfg: TrajOptConfig, state0, u):
    """J of one plan from one start state, and (reached before collision)."""
    ec = env.cfg
    w = jnp.asarray([ec.w_time, ec.w_energy, ec.w_safety, ec.w_smooth], jnp.float32)

    def body(carry, a):
        state, done_ok, hit = carry
        nxt = env.step(state, a)
        m = nxt.metrics
        inc = jnp.stack([m["f1"], m["f2"], m["f3"], m["f4"]])
        hinge = jnp.maximum(0.0, cfg.clearance_margin - m["d_min"])
        cost = w @ inc + cfg.goal_weight * m["distance"] + cfg.clearance_weight * hinge ** 2
        hit = hit | ((m["collision"] > 0) & ~done_ok)
        done_ok = done_ok | ((m["success"] > 0) & ~hit)
        return (nxt, done_ok, hit), cost

    false = jnp.zeros((), bool)
    (last, ok, _), costs = jax.lax.scan(body, (state0, false, false), u)
    return jnp.sum(costs) + cfg.terminal_weight * last.metrics["distance"], ok


def _solver(env, cfg: TrajOptConfig):
    opt = optax.adam(cfg.learning_rate)
    per_problem = jax.vmap(lambda s, u: _path_terms(env, cfg, s, u))

    def total(u, states):
        j, ok = per_problem(states, u)
        return jnp.sum(j), (j, ok)

    grad = jax.grad(total, has_aux=True)

    def rank(j, ok):  # a feasible plan beats every infeasible one, then lower J
        return jnp.where(ok, j, j + 1e9)

    def keep(best, u, j, ok):  # (best_u, best_j, best_ok) after scoring iterate u
        better = rank(j, ok) < rank(best[1], best[2])
        return (jnp.where(better[:, None, None], u, best[0]), jnp.where(better, j, best[1]),
                jnp.where(better, ok, best[2]))

    def solve(u0, states):
        def it(carry, _):
            u, opt_state, best = carry
            g, (j, ok) = grad(u, states)  # scores the iterate u in the same pass
            upd, opt_state = opt.update(g, opt_state, u)
            return (optax.apply_updates(u, upd), opt_state, keep(best, u, j, ok)), j

        n = u0.shape[0]
        best0 = (u0, jnp.full(n, jnp.inf), jnp.zeros(n, bool))
        (u, _, best), hist = jax.lax.scan(it, (u0, opt.init(u0), best0), None,
                                          length=cfg.iterations)
        best_u, j, ok = keep(best, u, *per_problem(states, u))  # the last iterate
        j0 = hist[0] if cfg.iterations else j  # iteration 0 scores u0
        return best_u, j, ok, j0, hist

    return jax.jit(solve)


_SOLVERS: dict = {}


def _problems(env, targets, key, cfg: TrajOptConfig):
    """The batch of ``N x S`` problems: start states repeated per start, initial guesses."""
    from textile_mjx.evaluate.rollouts import _check_targets, _default_key

    cfg.check()
    targets = _check_targets(targets)
    key = _default_key() if key is None else key
    n, s = targets.shape[0], len(cfg.heights)
    states = start_states(env, targets, key)
    u0 = via_point_plans(np.asarray(states.info["tcp"]), np.asarray(targets), cfg.heights,
                         cfg.horizon, env.cfg.max_step).astype(np.float32)
    flat = jax.tree_util.tree_map(lambda x: jnp.repeat(x, s, axis=0), states)
    return jnp.asarray(u0.reshape(n * s, cfg.horizon, 3)), flat, n, s


def _compiled(env, cfg: TrajOptConfig, u0, flat):
    """The solver of this env, settings and batch size, compiled once: ``(solve, compile s)``."""
    solver_key = (id(env), cfg, u0.shape[0])
    if solver_key not in _SOLVERS:
        t0 = time.perf_counter()
        solve = _solver(env, cfg).lower(u0, flat).compile()
        _SOLVERS[solver_key] = (env, solve, time.perf_counter() - t0)
    return _SOLVERS[solver_key][1:]


def prepare(env, targets, key: jax.Array | None = None,
            cfg: TrajOptConfig | None = None) -> float:
    """Compile the solver :func:`optimise` will use for these arguments, without solving;
    returns the compile seconds (e.g. to compile while the accelerator is still busy)."""
    cfg = cfg or TrajOptConfig()
    return _compiled(env, cfg, *_problems(env, targets, key, cfg)[:2])[1]


def optimise(env, targets, key: jax.Array | None = None,
             cfg: TrajOptConfig | None = None) -> TrajOptResult:
    """Optimise one path per target B ``(N, 3)`` [m] from the held-out start states of ``key``
    (default: the key :func:`textile_mjx.evaluate.rollout` uses), all in one batch
    (``compile_seconds``: that of the first call with these arguments, :func:`prepare`'s)."""
    cfg = cfg or TrajOptConfig()
    u0, flat, n, s = _problems(env, targets, key, cfg)
    solve, compile_s = _compiled(env, cfg, u0, flat)
    t0 = time.perf_counter()
    u, j, ok, j0, hist = jax.block_until_ready(solve(u0, flat))
    plan_s = time.perf_counter() - t0
    u, j, ok, j0, hist = (np.asarray(x) for x in (u, j, ok, j0, hist))
    j, ok, j0 = j.reshape(n, s), ok.reshape(n, s), j0.reshape(n, s)
    if not np.all(np.isfinite(j)):
        raise FloatingPointError("trajectory optimisation produced a non-finite objective")
    choice = np.argmin(np.where(ok, j, np.inf), axis=1)
    choice = np.where(ok.any(axis=1), choice, np.argmin(j, axis=1))
    u = u.reshape(n, s, cfg.horizon, 3)[np.arange(n), choice]
    return TrajOptResult(u, choice, j, j0, ok, hist.reshape(-1, n, s), plan_s, compile_s)
