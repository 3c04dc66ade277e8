"""K-FAC natural-gradient preconditioning as an optax gradient transformation.

The update of the paper's Eq 27, ``θ ← θ + α G⁻¹ ∇J``, with the Fisher ``G`` replaced, layer by
layer, by its Kronecker-factored approximation ``A ⊗ G`` (Martens & Grosse 2015; ACKTR, Wu et
al. 2017). For a dense layer with stacked weight ``W = [kernel; bias]`` of shape
``(d_in + 1, d_out)`` and factors ``A`` (``d_in + 1`` square) and ``G`` (``d_out`` square) the
preconditioned gradient is ``A⁻¹ ∇W G⁻¹``.

On each update, for every layer that has factors, :func:`scale_by_kfac` (1) averages the
factors, ``F ← ema_decay F + (1 - ema_decay) F_batch`` (the first update takes the batch's);
(2) every ``inverse_update_period`` updates refreshes what the damped step needs from ``A``
and ``G``, stored in between (a ``lax.cond`` on the count that stays a ``cond`` under ``vmap``,
:func:`textile_mjx.batching.cond_any`); (3) damps by ``λ = damping``, factored with the π
correction (``damping_type='pi'``, Martens & Grosse Sec 6.3: ``(A + π √λ I) ⊗ (G + √λ / π I)``;
the refresh computes π and the two damped inverses by Cholesky,
:mod:`textile_mjx.optim._inverse`) or exactly (``'exact'``: ``A ⊗ G + λ I``; the refresh
eigendecomposes ``A`` and ``G``, :mod:`textile_mjx.optim._eigen`); (4) steps ``A⁻¹ ∇W G⁻¹``
with the damped factors (``g / (F + λ)`` for a ``{'diag': F}`` entry; the plain gradient
elsewhere);
(5) optionally scales the step ``Δ = α η F̂⁻¹ g``: ``kl_clip=δ`` (ACKTR) bounds
``½ Δᵀ F̂ Δ ≤ δ``, ``norm_constraint=c`` bounds ``||Δ||₂ ≤ c``. Updates stay finite for zero
gradients and factors as long as ``damping > 0``.

Use :func:`kfac` (``scale_by_kfac`` chained with optional momentum and the learning rate); its
``update`` takes the batch factors as the keyword extra argument ``kfac_factors``, a pytree
mirroring the parameters at the layer level (:func:`textile_mjx.optim.mlp_kfac_factors`); dense
and factor layers are found under any pytree container. The steps in full, the factor pytrees,
and why kfac-jax is not used: ``docs/notes/kfac.md``. An example: :mod:`textile_mjx.optim`.
"""

from __future__ import annotations

import functools
from collections.abc import Mapping
from typing import Any, Literal, NamedTuple

import jax
import jax.numpy as jnp
import optax

from textile_mjx.batching import cond_any
from textile_mjx.optim._eigen import _eigen_of
from textile_mjx.optim._inverse import _pi_inverses_of
from textile_mjx.optim._trees import (
    _dense_layers,
    _factor_layers,
    _flatten_nested,
    _leaves,
    _nest,
    _replace,
    _replace_leaves,
)

Array = jax.Array
Path = tuple[str, ...]

#: what the state keeps per dense layer for each damping type (refreshed every
#: ``inverse_update_period`` updates)
_INVERSE_KEYS = {"pi": ("Ainv", "Ginv"), "exact": ("sA", "QA", "sG", "QG")}


class ScaleByKFACState(NamedTuple):
    """State of :func:`scale_by_kfac`.

    Attributes:
      count: number of updates so far (int32).
      factors: running averages ``{'A', 'G'}`` per dense layer, mirroring the params.
      inverses: per dense layer, as of the last refresh: the damped inverses
        ``{'Ainv', 'Ginv'}`` = ``(A + π √λ I)⁻¹, (G + √λ / π I)⁻¹`` (``damping_type='pi'``;
        π and λ baked in) or the eigendecompositions ``{'sA', 'QA', 'sG', 'QG'}`` of ``A``
        and ``G`` (``'exact'``).
    """

    count: Array
    factors: Any
    inverses: Any


# ---------------------------------------------------------------------------------------------
# the transformation


def _precondition(w: Array, inv: Mapping[str, Array], damping: float,
                  damping_type: str) -> Array:
    """``(A ⊗ G)_damped⁻¹ vec(w)``: ``Ainv w Ginv`` (``'pi'``), or through the
    eigendecompositions of ``A`` and ``G`` (``'exact'``)."""
    if damping_type == "pi":
        return inv["Ainv"] @ w @ inv["Ginv"]
    s_a, q_a, s_g, q_g = inv["sA"], inv["QA"], inv["sG"], inv["QG"]
    denom = jnp.outer(s_a, s_g) + damping
    return q_a @ ((q_a.T @ w @ q_g) / denom) @ q_g.T


def _moving_average(factors: dict, batch: dict, active: list, w: Array) -> dict:
    """``F + w (F_batch - F)`` of the ``A`` and ``G`` factors of the ``active`` layers."""
    out = {}
    for p in active:
        new = {}
        for name in ("A", "G"):
            old, b = factors[p][name], jnp.asarray(batch[p][name], factors[p][name].dtype)
            if b.shape != old.shape:
                raise ValueError(f"factor {name} of layer {p}: shape {b.shape}, "
                                 f"expected {old.shape}")
            new[name] = old + w.astype(old.dtype) * (b - old)
        out[p] = new
    return out


def _preconditioned_steps(grads: dict, factors: dict, inverses: dict, active: list,
                          damping: float, damping_type: str, fdtype) -> tuple[dict, Array]:
    """``A⁻¹ ∇W G⁻¹`` per ``active`` layer (as ``{'kernel', 'bias'}``) and ``gᵀ F̂⁻¹ g``."""
    steps, quad = {}, jnp.zeros([], fdtype)
    for p in active:
        g = grads[p]
        has_bias = "bias" in g
        w_grad = (jnp.concatenate([g["kernel"], g["bias"][None]], axis=0)
                  if has_bias else g["kernel"])
        if w_grad.shape[0] != factors[p]["A"].shape[0]:
            raise ValueError(f"layer {p}: gradient rows {w_grad.shape[0]} do not match A")
        step = _precondition(w_grad.astype(factors[p]["A"].dtype), inverses[p], damping,
                             damping_type)
        quad = quad + jnp.sum(w_grad * step).astype(quad.dtype)
        step = step.astype(g["kernel"].dtype)
        steps[p] = {"kernel": step[:-1], "bias": step[-1]} if has_bias else {"kernel": step}
    return steps, quad


def _diagonal_steps(updates: Any, diag: Mapping[Path, Array],
                    damping: float) -> tuple[dict, Array]:
    """``g / (F + λ)`` per parameter array with a diagonal Fisher ``F``, and ``gᵀ (F + λ)⁻¹ g``."""
    leaves = _leaves(updates)
    steps, quad = {}, jnp.zeros([])
    for p, f in diag.items():
        if p not in leaves:
            raise ValueError(f"diagonal factor for {p}, which is not a parameter array")
        g = leaves[p]
        if jnp.shape(f) != g.shape:
            raise ValueError(f"diagonal factor of {p}: shape {jnp.shape(f)}, expected {g.shape}")
        step = g / (jnp.asarray(f, g.dtype) + damping)
        steps[p] = step
        quad = quad + jnp.sum(g * step)
    return steps, quad


def _step_scale(lr2: Array, quad: Array, updates: Any, kl_clip: float | None,
                norm_constraint: float | None) -> Array:
    """``η`` of the KL clip and/or norm constraint, for learning rate² ``lr2``."""
    eta = jnp.ones([], quad.dtype)
    if kl_clip is not None:
        kl = lr2 * quad  # = 2 x the quadratic KL estimate of the unscaled step
        ratio = 2.0 * kl_clip / jnp.where(kl > 0, kl, 1.0)
        eta = jnp.where(kl > 2.0 * kl_clip, jnp.sqrt(ratio), 1.0)
    if norm_constraint is not None:
        sq = sum(jnp.sum(jnp.square(x.astype(quad.dtype))) for x in jax.tree.leaves(updates))
        norm = eta * jnp.sqrt(lr2 * sq)
        eta = jnp.where(norm > norm_constraint,
                        eta * norm_constraint / jnp.where(norm > 0, norm, 1.0), eta)
    return eta


def _init_state(params, damping_type: str = "pi") -> ScaleByKFACState:
    """Zero factors and inverses (of ``damping_type``) for every dense layer of ``params``."""
    factors, inverses = {}, {}
    for path, layer in _dense_layers(params).items():
        d_in, d_out = layer["kernel"].shape
        d_in += "bias" in layer
        dt = layer["kernel"].dtype
        factors[path] = {"A": jnp.zeros((d_in, d_in), dt), "G": jnp.zeros((d_out, d_out), dt)}
        if damping_type == "pi":
            inverses[path] = {"Ainv": jnp.zeros((d_in, d_in), dt),
                              "Ginv": jnp.zeros((d_out, d_out), dt)}
        else:
            inverses[path] = {
                "sA": jnp.zeros((d_in,), dt), "QA": jnp.zeros((d_in, d_in), dt),
                "sG": jnp.zeros((d_out,), dt), "QG": jnp.zeros((d_out, d_out), dt),
            }
    return ScaleByKFACState(jnp.zeros([], jnp.int32), _nest(factors), _nest(inverses))


def _updated_curvature(factors: dict, inverses: dict, batch: dict, active: list, count: Array,
                       ema_decay: float, period: int, compute) -> tuple[dict, dict]:
    """Steps 1 and 2: the moving average of the ``active`` layers' factors (the first update
    takes the batch factors) and their inverses, ``compute(factors)``, recomputed every
    ``period`` updates (under :func:`textile_mjx.batching.cond_any`)."""
    w = jnp.where(count == 0, 1.0, 1.0 - ema_decay)
    new_factors = {**factors, **_moving_average(factors, batch, active, w)}
    act_factors = {p: new_factors[p] for p in active}
    if period == 1:
        new_active = compute(act_factors)
    else:
        new_active = cond_any(compute)(count % period == 0, (act_factors,),
                                       {p: inverses[p] for p in active})
    return new_factors, {**inverses, **new_active}


def _check_options(damping_type: str, ema_decay: float, inverse_update_period: int,
                   learning_rate, constrained: bool) -> None:
    """Named errors for bad options of :func:`scale_by_kfac`."""
    if damping_type not in ("pi", "exact"):
        raise ValueError(f"damping_type must be 'pi' or 'exact', got {damping_type!r}")
    if not 0.0 <= ema_decay < 1.0:
        raise ValueError(f"ema_decay must be in [0, 1), got {ema_decay}")
    if int(inverse_update_period) < 1:
        raise ValueError(f"inverse_update_period must be >= 1, got {inverse_update_period}")
    if constrained and learning_rate is None:
        raise ValueError("kl_clip and norm_constraint need the learning_rate")


def _read_factors(kfac_factors: Any, state: ScaleByKFACState, damping_type: str):
    """``(batch, diag, factors, inverses, active)``: the batch's dense-layer factors and
    diagonal entries, the state's running factors and inverses (by layer path), and the
    layers that have both."""
    if kfac_factors is None:
        raise ValueError("scale_by_kfac needs the batch factors: update(..., kfac_factors=...)")
    batch, diag = _factor_layers(kfac_factors)
    factors = _flatten_nested(state.factors, {"A", "G"}) if state.factors else {}
    inverses = (_flatten_nested(state.inverses, set(_INVERSE_KEYS[damping_type]))
                if state.inverses else {})
    unknown = set(batch) - set(factors)
    if unknown:
        raise ValueError(f"factors for layers not in the params: {sorted(unknown)}")
    return batch, diag, factors, inverses, [p for p in factors if p in batch]


def scale_by_kfac(
    damping: float = 1e-3,
    ema_decay: float = 0.95,
    inverse_update_period: int = 5,
    *,
    damping_type: Literal["pi", "exact"] = "pi",
    learning_rate: float | optax.Schedule | None = None,
    kl_clip: float | None = None,
    norm_constraint: float | None = None,
) -> optax.GradientTransformationExtraArgs:
    """K-FAC preconditioning of the gradient (no learning rate, no sign flip).

    Args:
      damping: Tikhonov damping ``λ > 0`` (see the module docstring for the two schemes).
      ema_decay: decay of the moving average of the factors, in ``[0, 1)``.
      inverse_update_period: recompute the damped inverses (``'pi'``) or the
        eigendecompositions (``'exact'``) every this many updates.
      damping_type: ``'pi'`` (factored, π-corrected; default) or ``'exact'`` (``A ⊗ G + λ I``).
      learning_rate: the learning rate (float or schedule of the update count) the step will
        be scaled with downstream; only needed by ``kl_clip`` and ``norm_constraint``.
      kl_clip: bound ``δ`` on the quadratic KL estimate of the step (ACKTR).
      norm_constraint: bound on the Euclidean norm of the step.

    Returns:
      A transformation whose ``update(grads, state, params=None, *, kfac_factors)`` needs the
      batch factors of the dense layers (pytree mirroring the params at the layer level,
      ``{'A', 'G'}`` per layer).
    """
    _check_options(damping_type, ema_decay, inverse_update_period, learning_rate,
                   kl_clip is not None or norm_constraint is not None)
    period = int(inverse_update_period)
    if damping_type == "pi":
        compute = functools.partial(_pi_inverses_of, damping=damping)
    else:
        compute = _eigen_of

    def init_fn(params):
        return _init_state(params, damping_type)

    def update_fn(updates, state, params=None, *, kfac_factors=None, **extra_args):
        del params, extra_args
        batch, diag, factors, inverses, active = _read_factors(kfac_factors, state,
                                                               damping_type)

        # 1./2. moving average of the factors, inverses every `period` updates
        new_factors, new_inverses = _updated_curvature(factors, inverses, batch, active,
                                                       state.count, ema_decay, period, compute)

        # 3./4. damped preconditioning, layer by layer, and of the diagonal entries
        leaves = jax.tree.leaves(updates)
        fdtype = jnp.result_type(*leaves) if leaves else jnp.float32
        steps, quad = _preconditioned_steps(_dense_layers(updates), factors,
                                            {p: new_inverses[p] for p in active}, active,
                                            damping, damping_type, fdtype)
        diag_steps, diag_quad = _diagonal_steps(updates, diag, damping)
        quad = quad + diag_quad.astype(quad.dtype)
        new_updates = _replace_leaves(_replace(updates, steps), diag_steps)

        # 5. step-size control
        if kl_clip is not None or norm_constraint is not None:
            new_updates = _constrained(new_updates, quad, state.count, learning_rate,
                                       kl_clip, norm_constraint, fdtype)

        return new_updates, ScaleByKFACState(
            optax.safe_int32_increment(state.count),
            _nest(new_factors) if new_factors else state.factors,
            _nest(new_inverses) if new_inverses else state.inverses)

    return optax.GradientTransformationExtraArgs(init_fn, update_fn)


def _constrained(updates, quad, count, learning_rate, kl_clip, norm_constraint, fdtype):
    """``updates`` scaled by the KL / norm constraint's factor at this step's learning rate."""
    lr = learning_rate(count) if callable(learning_rate) else learning_rate
    eta = _step_scale(jnp.asarray(lr, fdtype) ** 2, quad, updates, kl_clip, norm_constraint)
    return jax.tree.map(lambda x: (eta * x).astype(x.dtype), updates)


def kfac(
    learning_rate: float | optax.Schedule,
    damping: float = 1e-3,
    ema_decay: float = 0.95,
    inverse_update_period: int = 5,
    kl_clip: float | None = None,
    norm_constraint: float | None = None,
    *,
    damping_type: Literal["pi", "exact"] = "pi",
    momentum: float | None = None,
) -> optax.GradientTransformationExtraArgs:
    """K-FAC natural-gradient descent: ``θ ← θ - α η F̂⁻¹ g`` (Eq 27 for the loss ``-J``).

    ``optax.chain(scale_by_kfac(...), [optax.trace(momentum)], optax.scale_by_learning_rate)``.
    ``update(grads, state, params, *, kfac_factors=...)``.

    Args:
      learning_rate: ``α``, a float or an optax schedule.
      damping, ema_decay, inverse_update_period, damping_type, kl_clip, norm_constraint: see
        :func:`scale_by_kfac`.
      momentum: optional heavy-ball momentum on the (clipped) natural-gradient step (ACKTR
        uses 0.9); ``None`` for none.
    """
    txs = [scale_by_kfac(
        damping, ema_decay, inverse_update_period, damping_type=damping_type,
        learning_rate=learning_rate, kl_clip=kl_clip, norm_constraint=norm_constraint,
    )]
    if momentum is not None:
        txs.append(optax.trace(decay=momentum))
    txs.append(optax.scale_by_learning_rate(learning_rate))
    return optax.chain(*txs)


def with_extra_args(tx: optax.GradientTransformation) -> optax.GradientTransformationExtraArgs:
    """``tx`` with an ``update`` that accepts (and ignores) extra keyword arguments.

    So that one call site ``tx.update(grads, state, params, kfac_factors=...)`` serves K-FAC and
    any other optax optimiser (``optax.with_extra_args_support``).
    """
    return optax.with_extra_args_support(tx)

