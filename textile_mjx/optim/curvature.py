"""Kronecker-factored Fisher statistics of brax-style MLPs.

For a dense layer ``z = a @ kernel + bias`` the per-example gradient of a loss with respect to
the stacked weight ``W = [kernel; bias]`` (shape ``(d_in + 1, d_out)``) is the outer product
``ā gᵀ`` of the homogeneous input ``ā = [a, 1]`` and the output gradient ``g = dℓ/dz``.  K-FAC
(Martens & Grosse 2015, "Optimizing neural networks with Kronecker-factored approximate
curvature") approximates the layer's Fisher block ``E[(ā ⊗ g)(ā ⊗ g)ᵀ]`` by the Kronecker
product ``A ⊗ G`` of

    A = E[ā āᵀ]   (d_in + 1, d_in + 1)        G = E[g gᵀ]   (d_out, d_out),

in the row-major ``vec(W)`` ordering (``vec(W)[i * d_out + j] = W[i, j]``).

:func:`mlp_kfac_factors` recomputes the MLP forward pass from its parameter dict, adds a zero
perturbation to every pre-activation and differentiates the per-example loss with respect to
it, which gives every ``g`` in one backward pass (per target draw). The loss is the negative
log-likelihood of a target drawn from the model's own predictive distribution (the true Fisher,
not the empirical one): a *sample loss* ``sample_loss(net_output, key)`` draws that target
itself, under ``stop_gradient``, and returns per-example losses of shape ``(N,)`` or ``(N, K)``
for ``K`` draws. Ready-made ones: :func:`tanh_normal_sample_loss` / :func:`normal_sample_loss`
for Gaussian policy heads in brax's ``concat(loc, raw_scale)`` convention, and
:func:`gaussian_regression_sample_loss` for critics. With ``exact=True`` they return ``K``
deterministic pseudo-draws whose output gradients reproduce the output Fisher exactly (``(1/K)
Σ_k ∇ℓ_k ∇ℓ_kᵀ = F_out``), so that ``G`` is the exact expectation over the predictive
distribution rather than a Monte-Carlo estimate.

The factors are returned in a pytree that mirrors the parameter pytree at the layer level
(``{'params': {'hidden_0': {'A': ..., 'G': ...}, ...}}``), ready for
``textile_mjx.optim.kfac(...).update(..., kfac_factors=factors)``.
"""

from __future__ import annotations

import re
from collections.abc import Callable, Mapping
from typing import Any

import jax
import jax.numpy as jnp

Array = jax.Array
SampleLoss = Callable[[Array, Array], Array]

_HIDDEN = re.compile(r"hidden_(\d+)$")
_LAYER_NORM = re.compile(r"LayerNorm_(\d+)$")
_MLP = re.compile(r"MLP_(\d+)$")
_LN_EPS = 1e-6  # flax.linen.LayerNorm default, used by brax.training.networks.MLP


# ---------------------------------------------------------------------------------------------
# sample losses


def _gaussian_nll(y: Array, loc: Array, scale: Array) -> Array:
    """Negative log density of a diagonal normal, summed over the last axis."""
    z = (y - loc) / scale
    return jnp.sum(0.5 * z**2 + jnp.log(scale) + 0.5 * jnp.log(2.0 * jnp.pi), axis=-1)


def _sampled_nll(loc: Array, scale: Array, key: Array, num_samples: int) -> Array:
    """Negative log densities of ``num_samples`` targets ``u ~ N(loc, scale²)`` drawn under
    ``stop_gradient``: shape ``(N,)`` for one draw, else ``(N, K)``."""
    noise = jax.random.normal(key, (num_samples, *loc.shape), loc.dtype)
    y = jax.lax.stop_gradient(loc + scale * noise)
    losses = _gaussian_nll(y, loc, scale)  # (K, N)
    return losses[0] if num_samples == 1 else jnp.moveaxis(losses, 0, -1)


def _exact_pseudo_losses(out: Array, fisher_diag: Array) -> Array:
    """``K = out.shape[-1]`` linear pseudo-losses whose output gradients are ``√K √F_kk e_k``.

    ``(1/K) Σ_k ∇ℓ_k ∇ℓ_kᵀ = diag(F)``: the exact output Fisher of a distribution whose Fisher
    with respect to the network output is diagonal.  Returns shape ``(N, K)``.
    """
    k = out.shape[-1]
    coeff = jax.lax.stop_gradient(jnp.sqrt(k * fisher_diag))
    return coeff * out


def tanh_normal_sample_loss(
    min_std: float = 0.001,
    var_scale: float = 1.0,
    *,
    exact: bool = False,
    num_samples: int = 1,
) -> SampleLoss:
    """Sample loss for a Gaussian policy head with brax's ``NormalTanhDistribution`` layout.

    The network output is ``concat(loc, raw_scale)`` with
    ``scale = (softplus(raw_scale) + min_std) * var_scale`` (as in
    ``brax.training.distribution.NormalTanhDistribution``; same defaults).  The target is a
    pre-tanh action ``u ~ N(loc, scale²)`` (brax works on pre-tanh actions); the tanh is an
    invertible, parameter-free map of the sample, so it adds a parameter-independent log-det
    term to the log-likelihood and leaves the Fisher unchanged.

    Args:
      min_std, var_scale: as in brax's ``NormalTanhDistribution``.
      exact: return the exact expectation over the action distribution instead of samples:
        the output Fisher is diagonal, ``1/scale²`` for ``loc`` and
        ``2 (dscale/draw)² / scale²`` for ``raw_scale``.
      num_samples: draws per example when sampling (``(N, K)`` losses for ``K > 1``).

    Returns:
      ``sample_loss(net_output, key) -> per-example losses`` (``(N,)`` or ``(N, K)``).
    """

    def scale_of(raw: Array) -> Array:
        return (jax.nn.softplus(raw) + min_std) * var_scale

    def sample_loss(out: Array, key: Array) -> Array:
        loc, raw = jnp.split(out, 2, axis=-1)
        scale = scale_of(raw)
        if exact:
            dscale = jax.nn.sigmoid(raw) * var_scale
            fisher = jnp.concatenate([1.0 / scale**2, 2.0 * dscale**2 / scale**2], axis=-1)
            return _exact_pseudo_losses(out, fisher)
        return _sampled_nll(loc, scale, key, num_samples)

    return sample_loss


def normal_sample_loss(
    min_std: float = 0.001,
    var_scale: float = 1.0,
    *,
    exact: bool = False,
    num_samples: int = 1,
) -> SampleLoss:
    """Sample loss for a plain (untransformed) normal head ``concat(loc, raw_scale)``.

    Same parametrisation as :func:`tanh_normal_sample_loss`
    (``scale = (softplus(raw_scale) + min_std) * var_scale``), and the same Fisher: a tanh on
    the sample does not change it.
    """
    return tanh_normal_sample_loss(min_std, var_scale, exact=exact, num_samples=num_samples)


def fixed_scale_normal_sample_loss(scale: Array, *, exact: bool = False,
                                   num_samples: int = 1) -> SampleLoss:
    """Sample loss for a network that outputs only the mean ``loc`` of a normal (or tanh-normal)
    whose ``scale`` is held elsewhere (a state-independent log-std vector).

    ``u ~ N(loc, scale²)`` under ``stop_gradient``; the output Fisher is ``diag(1/scale²)``.

    Args:
      scale: the standard deviation, broadcastable to the output (e.g. ``(action_size,)``);
        treated as a constant.
      exact: return the exact expectation instead of samples.
      num_samples: draws per example when sampling.
    """
    scale = jax.lax.stop_gradient(jnp.asarray(scale))

    def sample_loss(out: Array, key: Array) -> Array:
        s = jnp.broadcast_to(scale, out.shape).astype(out.dtype)
        if exact:
            return _exact_pseudo_losses(out, 1.0 / s**2)
        return _sampled_nll(out, s, key, num_samples)

    return sample_loss


def gaussian_regression_sample_loss(
    *, exact: bool = False, num_samples: int = 1
) -> SampleLoss:
    """Unit-variance Gaussian regression sample loss, for critics (the choice of ACKTR).

    ``ℓ = ½ ||y - out||²`` with ``y ~ N(out, I)``; the output Fisher is the identity.  With
    twin critics whose outputs are concatenated (brax SAC's Q network) each output is its own
    independent regression.

    Args:
      exact: return the exact expectation (``G = E[Jᵀ J]``) instead of samples.
      num_samples: draws per example when sampling.
    """

    def sample_loss(out: Array, key: Array) -> Array:
        if exact:
            return _exact_pseudo_losses(out, jnp.ones_like(out))
        noise = jax.random.normal(key, (num_samples, *out.shape), out.dtype)
        y = jax.lax.stop_gradient(out + noise)
        losses = 0.5 * jnp.sum((y - out) ** 2, axis=-1)
        return losses[0] if num_samples == 1 else jnp.moveaxis(losses, 0, -1)

    return sample_loss


# ---------------------------------------------------------------------------------------------
# functional forward pass of brax MLPs


def _indexed(tree: Mapping[str, Any], pattern: re.Pattern) -> list[str]:
    keys = [k for k in tree if pattern.match(k)]
    return sorted(keys, key=lambda k: int(pattern.match(k).group(1)))


def _layer_norm(h: Array, p: Mapping[str, Array]) -> Array:
    mean = jnp.mean(h, axis=-1, keepdims=True)
    var = jnp.maximum(jnp.mean(h**2, axis=-1, keepdims=True) - mean**2, 0.0)
    h = (h - mean) * jax.lax.rsqrt(var + _LN_EPS)
    if "scale" in p:
        h = h * p["scale"]
    if "bias" in p:
        h = h + p["bias"]
    return h


def _mlp_forward(tree, x, activation, activate_final, eps):
    """Forward pass of one MLP (``hidden_i`` layers); returns (output, {name: ā})."""
    layers = _indexed(tree, _HIDDEN)
    norms = _indexed(tree, _LAYER_NORM)
    unknown = set(tree) - set(layers) - set(norms)
    if unknown:
        raise ValueError(f"unexpected entries {sorted(unknown)} in an MLP parameter dict")
    h, inputs = x, {}
    for i, name in enumerate(layers):
        p = tree[name]
        if "bias" in p:
            inputs[name] = jnp.concatenate([h, jnp.ones_like(h[..., :1])], axis=-1)
            z = h @ p["kernel"] + p["bias"]
        else:
            inputs[name] = h
            z = h @ p["kernel"]
        h = z + eps[name]
        if i < len(layers) - 1 or activate_final:
            h = activation(h)
            if norms:
                h = _layer_norm(h, tree[norms[i]])
    return h, inputs


def _forward(tree, x, activation, activate_final, eps):
    """Dispatch on the parameter-dict layout; returns (output, ā pytree mirroring ``eps``)."""
    if set(tree) == {"params"}:
        out, inputs = _forward(tree["params"], x, activation, activate_final, eps["params"])
        return out, {"params": inputs}
    if any(_HIDDEN.match(k) for k in tree):
        return _mlp_forward(tree, x, activation, activate_final, eps)
    if tree and all(_MLP.match(k) for k in tree):
        outs, inputs = [], {}
        for name in _indexed(tree, _MLP):
            out, inputs[name] = _forward(tree[name], x, activation, activate_final, eps[name])
            outs.append(out)
        return jnp.concatenate(outs, axis=-1), inputs
    raise ValueError(
        "expected an MLP parameter dict (hidden_0, hidden_1, ...), a dict of MLPs "
        f"(MLP_0, MLP_1, ...) or {{'params': ...}}; got keys {sorted(tree)}"
    )


def _zero_perturbations(tree, n: int, dtype):
    if set(tree) == {"params"}:
        return {"params": _zero_perturbations(tree["params"], n, dtype)}
    if any(_HIDDEN.match(k) for k in tree):
        return {k: jnp.zeros((n, tree[k]["kernel"].shape[1]), dtype)
                for k in _indexed(tree, _HIDDEN)}
    return {k: _zero_perturbations(v, n, dtype) for k, v in tree.items()}


def mlp_forward(mlp_params, x: Array, activation: Callable[[Array], Array], *,
                activate_final: bool = False) -> Array:
    """The output of a brax MLP (or dict of MLPs, outputs concatenated) from its params dict.

    Same layouts as :func:`mlp_kfac_factors`; equal to ``brax.training.networks.MLP.apply``.
    """
    x2 = x.reshape(-1, x.shape[-1])
    eps = _zero_perturbations(mlp_params, x2.shape[0], x2.dtype)
    out, _ = _forward(mlp_params, x2, activation, activate_final, eps)
    return out.reshape(*x.shape[:-1], out.shape[-1])


def _sample_losses(sample_loss: SampleLoss, out: Array, key: Array, n: int) -> Array:
    """``sample_loss(out, key)`` as ``(N, K)``; a named error for any other shape."""
    losses = sample_loss(out, key)
    if losses.ndim == 1:
        losses = losses[:, None]
    if losses.shape[0] != n or losses.ndim != 2:
        raise ValueError(f"sample_loss must return (N,) or (N, K) losses; got {losses.shape}")
    return losses


def mlp_kfac_factors(
    mlp_params,
    x: Array,
    activation: Callable[[Array], Array],
    sample_loss: SampleLoss,
    key: Array,
    *,
    activate_final: bool = False,
):
    """K-FAC factors ``A = E[ā āᵀ]``, ``G = E[g gᵀ]`` of every dense layer of a brax MLP.

    Args:
      mlp_params: the network's parameter dict: ``{'params': {'hidden_0': ..., ...}}`` as
        returned by ``brax.training.networks.MLP.init`` (or without the ``'params'`` level),
        or a dict of such MLPs ``{'MLP_0': ..., 'MLP_1': ...}`` that read the same input and
        whose outputs are concatenated (brax SAC's twin Q network).  Layers ``hidden_i`` are
        applied in index order, the activation between them (not after the last one unless
        ``activate_final``); ``LayerNorm_i`` entries (brax ``layer_norm=True``) are applied
        after each activation as brax does.  Layers without ``bias`` get ``ā = a``.  (brax's
        ``distribution_type='normal'`` policy, ``PolicyModuleWithStd``, is not of this
        layout; its default ``'tanh_normal'`` policy is.)
      x: the network input, already preprocessed (e.g. observation-normalised; for a Q network
        ``concat(obs, action)``), shape ``(..., d_in)``; leading axes are flattened to ``N``.
      activation: the activation function of the MLP (e.g. ``flax.linen.swish``).
      sample_loss: ``sample_loss(net_output, key) -> (N,) or (N, K)`` per-example negative
        log-likelihoods of targets drawn from the model's predictive distribution (see
        :func:`tanh_normal_sample_loss`, :func:`gaussian_regression_sample_loss`).
      key: PRNG key for the target draws.
      activate_final: whether the MLP activates its last layer.

    The backward pass runs once per draw (``K`` one-hot cotangents of shape ``(N, K)``), so
    keep ``K`` small (1 sample, or the ``2 x action_size`` pseudo-draws of ``exact=True``);
    for a lower-variance Monte-Carlo estimate use more examples.

    Returns:
      A pytree mirroring ``mlp_params`` at the layer level, each dense layer replaced by
      ``{'A': (d_in+1, d_in+1), 'G': (d_out, d_out)}``.  ``G`` averages over examples and
      draws.  Nothing is differentiated through the result (its inputs are stop-gradiented).
    """
    mlp_params = jax.lax.stop_gradient(mlp_params)
    x = jax.lax.stop_gradient(x)
    x = x.reshape(-1, x.shape[-1])
    n = x.shape[0]
    eps = _zero_perturbations(mlp_params, n, x.dtype)

    def losses_fn(eps):
        out, inputs = _forward(mlp_params, x, activation, activate_final, eps)
        return _sample_losses(sample_loss, out, key, n), inputs

    losses, vjp_fn, inputs = jax.vjp(losses_fn, eps, has_aux=True)
    k = losses.shape[1]
    # one backward pass per draw: row n of the cotangent's column k selects dℓ_{n,k}/dz_n
    (grads,) = jax.vmap(vjp_fn)(jnp.eye(k, dtype=losses.dtype)[:, None, :].repeat(n, axis=1))

    a_fac = jax.tree.map(lambda a: a.T @ a / n, inputs)
    g_fac = jax.tree.map(lambda g: jnp.einsum("kni,knj->ij", g, g) / (n * k), grads)
    return jax.tree.map(lambda a, g: {"A": a, "G": g}, a_fac, g_fac)
