"""Natural-gradient optimisation: K-FAC (Kronecker-factored approximate curvature) in optax.

The paper's Eq 27 updates the policy with the natural gradient ``θ ← θ + α G⁻¹ ∇J``, ``G``
the Fisher information of the policy; :func:`kfac` approximates ``G⁻¹`` per dense layer by the
inverse of a Kronecker product ``A ⊗ G`` (:mod:`.kfac`). The factors of brax MLPs come from
:func:`mlp_kfac_factors` with a sample loss per head (``tanh_normal_sample_loss``,
``normal_sample_loss``, ``fixed_scale_normal_sample_loss``, ``gaussian_regression_sample_loss``);
:func:`with_extra_args` lets any optax optimiser take ``kfac_factors=``, :func:`per_child` gives
each network of an actor-critic its own copy. The API with signatures and its use in a trainer:
``docs/notes/kfac.md``.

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
