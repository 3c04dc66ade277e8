"""MIEGO and EA costs (Zhao et al., Processes 2024, Sections 4-5, Eqs 12-25) in pure JAX.

Every function is pure ``jax.numpy``: it works under ``jax.jit``, ``jax.vmap`` and
``jax.grad``, in float32 (default) and float64. Shapes are checked at trace time; a mismatch
raises ``ValueError`` instead of broadcasting. Path functions take one path (``(n, d)`` TCP
points [m], ``(n, 6)`` joint angles [rad]); ``jax.vmap`` them for a batch.

The objectives: f1 :func:`motion_time` (Eq 14), f2 :func:`energy` (Eq 15), f3 :func:`safety`
(Eq 16, from C_r :func:`range_cost` Eq 17, C_v :func:`velocity_cost` Eq 18, C_a
:func:`acceleration_cost` Eq 19 and C_d :func:`distance_cost` Eq 20), f4 :func:`smoothness`
(Eq 21), f5 :func:`solution_entropy` (Eqs 23-24) and F :func:`miego_objective` (Eq 25); the EA
terms S :func:`stability` (Eq 12) and R :func:`ea_reward` (Eq 13); :class:`SafetyParams` and
:class:`CostWeights`; :func:`path_costs` (f1..f4 of a path, ``.total(w)``: Eq 22) and
:func:`step_costs` / :func:`empty_carry` (their per-step increments). Signatures:
``docs/costs.md``; how the paper's ambiguous parts are read: ``docs/notes/costs.md``.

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
