"""Natural-gradient optimisation: K-FAC (Kronecker-factored approximate curvature) in optax.

The paper's Eq 27 updates the policy with the natural gradient ``θ ← θ + α G⁻¹ ∇J``, ``G``
the Fisher information of the policy.  :func:`kfac` approximates ``G⁻¹`` per dense layer by the
inverse of a Kronecker product ``A ⊗ G`` (Martens & Grosse 2015; ACKTR, Wu et al. 2017), with
moving averages of the factors, periodic re-inversion, Tikhonov damping (factored, π-corrected
by default) and an optional ACKTR KL clip or norm constraint of the step.

Public API:
    kfac(learning_rate, damping=1e-3, ema_decay=0.95, inverse_update_period=5, kl_clip=None,
         norm_constraint=None, *, damping_type='pi', momentum=None)
        -> optax.GradientTransformationExtraArgs; ``update(grads, state, params, *,
        kfac_factors)``
    scale_by_kfac(damping, ema_decay, inverse_update_period, *, damping_type, learning_rate,
                  kl_clip, norm_constraint)          the preconditioner alone (no lr, no sign)
    mlp_kfac_factors(mlp_params, x, activation, sample_loss, key, *, activate_final=False)
        the factors ``{'A', 'G'}`` of every dense layer of a brax MLP (or dict of MLPs),
        a pytree mirroring the params at the layer level
    mlp_forward(mlp_params, x, activation, *, activate_final=False)   the MLP's output
    tanh_normal_sample_loss(min_std=0.001, var_scale=1.0, *, exact=False, num_samples=1)
    normal_sample_loss(...)                        Gaussian policy heads, concat(loc, raw_scale)
    fixed_scale_normal_sample_loss(scale)          a mean-only head (free log-std policies)
    gaussian_regression_sample_loss(*, exact=False, num_samples=1)     unit-variance critics
    with_extra_args(tx)                            any optax optimiser, accepting kfac_factors=
    per_child(tx)                                  a separate copy of tx (own state, own trust
                                                   region) on each network of an actor-critic

In a trainer's jitted update, with the policy's params (brax ``make_ppo_networks`` layout) and
the observations after the normaliser::

    factors = optim.mlp_kfac_factors(policy_params, normalized_obs, activation,
                                     optim.tanh_normal_sample_loss(), key)
    updates, opt_state = opt.update(grads, opt_state, params, kfac_factors=factors)

The factor pytree may cover only a sub-tree of ``params``: the other parameters get the plain
gradient.  For one call site serving other optimisers too, build them with
``with_extra_args(optax.adam(3e-4))`` (``optax.chain``-built optimisers such as ``optax.adam``
already accept and ignore extra keyword arguments; bare transformations like
``optax.scale_by_adam()`` do not).  The whole update is pure: it jit-compiles and vmaps over
seeds.

Example, a two-layer policy MLP in brax's layout (10 observations, 3 tanh-normal actions):

>>> import jax, jax.numpy as jnp, optax
>>> from textile_mjx import optim
>>> k0, k1, k2 = jax.random.split(jax.random.PRNGKey(0), 3)
>>> params = {'params': {
...     'hidden_0': {'kernel': 0.3 * jax.random.normal(k0, (10, 16)), 'bias': jnp.zeros(16)},
...     'hidden_1': {'kernel': 0.3 * jax.random.normal(k1, (16, 6)), 'bias': jnp.zeros(6)}}}
>>> obs = jax.random.normal(k2, (32, 10))
>>> factors = optim.mlp_kfac_factors(params, obs, jax.nn.swish,
...                                  optim.tanh_normal_sample_loss(), jax.random.PRNGKey(1))
>>> factors['params']['hidden_0']['A'].shape, factors['params']['hidden_1']['G'].shape
((11, 11), (6, 6))
>>> opt = optim.kfac(0.1, damping=1e-2, kl_clip=1e-3)
>>> state = opt.init(params)
>>> grads = jax.tree.map(jnp.ones_like, params)
>>> updates, state = jax.jit(opt.update)(grads, state, params, kfac_factors=factors)
>>> params = optax.apply_updates(params, updates)
>>> bool(jnp.all(jnp.isfinite(updates['params']['hidden_0']['kernel'])))
True
"""

from textile_mjx.optim.curvature import (
    fixed_scale_normal_sample_loss,
    gaussian_regression_sample_loss,
    mlp_forward,
    mlp_kfac_factors,
    normal_sample_loss,
    tanh_normal_sample_loss,
)
from textile_mjx.optim.kfac import ScaleByKFACState, kfac, scale_by_kfac, with_extra_args
from textile_mjx.optim.partition import per_child

__all__ = [
    "ScaleByKFACState",
    "gaussian_regression_sample_loss",
    "kfac",
    "mlp_forward",
    "mlp_kfac_factors",
    "fixed_scale_normal_sample_loss",
    "normal_sample_loss",
    "per_child",
    "scale_by_kfac",
    "tanh_normal_sample_loss",
    "with_extra_args",
]
