"""MIEGO and EA costs (Zhao et al., Processes 2024, Sections 4-5, Eqs 12-25) in pure JAX.

Every function is pure ``jax.numpy``: it works under ``jax.jit``, ``jax.vmap`` and
``jax.grad``, in float32 (default) and float64. Shapes are checked at trace time; a mismatch
raises ``ValueError`` instead of broadcasting. Path functions take one path (``(n, d)`` TCP
points, ``(n, 6)`` joint angles); ``jax.vmap`` them for a batch.

Public API::

    motion_time(x, v)                               f1, Eq 14
    energy(theta)                                   f2, Eq 15
    range_cost(theta, lower, upper, sigma)          C_r, Eq 17
    velocity_cost(qvel, vmax)                       C_v, Eq 18
    acceleration_cost(qacc, amax)                   C_a, Eq 19
    distance_cost(d_min, d_safe, delta)             C_d, Eq 20
    safety(theta, dt, d_min, lower, upper, sigma, vmax, amax, d_safe, delta, w)   f3, Eq 16
    smoothness(x)                                   f4, Eq 21
    solution_entropy(f, temperature=1.0)            f5, Eqs 23-24
    miego_objective(f, f5, w)                       F, Eq 25
    stability(theta_prev, theta, k, d)              S, Eq 12
    ea_reward(r_base, s, alpha)                     R, Eq 13
    SafetyParams, CostWeights                       parameter / weight pytrees
    path_costs(x, v, theta, dt, d_min, params)      PathCosts(f1..f4); .total(w): Eq 22
    empty_carry(x_dim), step_costs(carry, x, theta, v, dt, d_min, params)
                                                    per-step increments of f1..f4 (CostCarry)

Example (import, jit, grad on a path):

    >>> import jax
    >>> import jax.numpy as jnp
    >>> from textile_mjx import costs
    >>> x = jnp.array([[0.0, 0.0, 0.0], [0.03, 0.0, 0.0], [0.03, 0.03, 0.0]])
    >>> f4 = jax.jit(costs.smoothness)
    >>> round(float(f4(x)), 4)
    0.0018
    >>> jax.grad(costs.smoothness)(x).shape
    (3, 3)

Readings chosen where the paper is ambiguous:

* **J in Eq 12.** Eq 11 calls J the Jacobian, a vector, but Eq 12 needs a scalar, and the text
  says S measures "the change in inverse solutions". We take ``J = ||theta(t) - theta(t-1)||_2``
  [rad], the size of the IK solution's change over one step: scalar, in the units of ``d``,
  and large exactly when the IK jumps to another branch.
* **P(x_i) in Eqs 23-24.** The paper says the probability of a solution "can be indicated by
  the objective function value". We use the Boltzmann distribution ``P = softmax(-f / T)``
  over the ``m`` candidates: positive for any real ``f`` (a ratio ``f_i / sum f`` would need
  ``f > 0`` and favour worse paths), invariant to shifting ``f``, lower cost means higher
  probability, and the temperature ``T`` sets how sharply.
* **Why f5 is maximised (Eq 25).** The text first calls low entropy "high certainty", then
  maximises entropy. We keep Eq 25's sign, ``F = w[:4] . f - w5 f5``, and read f5 as the
  maximum-entropy term of Section 5.2.3 (as in SAC): a bonus for keeping several near-optimal
  candidates alive rather than collapsing early onto one, possibly locally optimal, path.
  A negative ``w5`` gives the "certainty" reading.

Other choices: C_v and C_a (Eqs 18-19) sum over the 6 joints (``v_max,i`` is per joint) and
Eq 16's outer sum runs over the path (``n`` configurations, ``n - 1`` forward-difference
velocities, ``n - 2`` accelerations, ``n`` distances). Empty sums are 0. ``|.|`` in f2 has
subgradient 0 at 0; norms have gradient 0 at a zero step. C_r continues linearly where its
exponent exceeds ``EXP_CAP = 30`` (far outside the joint limits) so it stays finite.
"""

from textile_mjx.costs._util import EXP_CAP, N_JOINTS
from textile_mjx.costs.objectives import (
    CostWeights,
    energy,
    miego_objective,
    motion_time,
    smoothness,
    solution_entropy,
)
from textile_mjx.costs.path import CostCarry, PathCosts, empty_carry, path_costs, step_costs
from textile_mjx.costs.safety import (
    SafetyParams,
    acceleration_cost,
    distance_cost,
    range_cost,
    safety,
    velocity_cost,
)
from textile_mjx.costs.stability import ea_reward, stability

__all__ = [
    "EXP_CAP",
    "N_JOINTS",
    "CostCarry",
    "CostWeights",
    "PathCosts",
    "SafetyParams",
    "acceleration_cost",
    "distance_cost",
    "ea_reward",
    "empty_carry",
    "energy",
    "miego_objective",
    "motion_time",
    "path_costs",
    "range_cost",
    "safety",
    "smoothness",
    "solution_entropy",
    "stability",
    "step_costs",
    "velocity_cost",
]
