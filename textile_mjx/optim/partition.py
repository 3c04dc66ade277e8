"""One optimiser per network: independent copies of a transformation on each top-level child.

An actor-critic holds its networks side by side in one pytree (brax's ``PPONetworkParams``
with ``policy`` and ``value``).  :func:`per_child` runs a separate copy of ``tx`` on each of
them, with its own state.  For K-FAC this gives every network its own trust region: the KL clip
of :func:`textile_mjx.optim.kfac` bounds the policy's step by the policy's own curvature,
instead of one bound shared with the critic's regression curvature, where a large value error
would shrink (or a small one enlarge) the policy's step.  ACKTR (Wu et al. 2017) likewise
trains a separate value network with its own K-FAC step in continuous control.

Keyword extra arguments (e.g. ``kfac_factors``) must have the same top-level structure as the
params; child ``i`` receives child ``i`` of each.

>>> import jax.numpy as jnp, optax
>>> from textile_mjx.optim import per_child
>>> params = {'policy': jnp.ones(2), 'value': jnp.ones(3)}
>>> tx = per_child(optax.with_extra_args_support(optax.sgd(0.1)))
>>> state = tx.init(params)
>>> len(state)
2
>>> updates, state = tx.update({'policy': jnp.ones(2), 'value': 2 * jnp.ones(3)}, state, params)
>>> [round(float(x), 6) for x in updates["value"]]
[-0.2, -0.2, -0.2]
"""

from __future__ import annotations

from typing import Any

import jax
import optax

__all__ = ["per_child"]


def _children(tree: Any) -> tuple[list[Any], Any]:
    """The top-level children of ``tree`` and the treedef that puts them back."""
    kids, treedef = jax.tree_util.tree_flatten(tree, is_leaf=lambda node: node is not tree)
    return kids, treedef


def per_child(tx: optax.GradientTransformationExtraArgs,
              *others: optax.GradientTransformationExtraArgs,
              ) -> optax.GradientTransformationExtraArgs:
    """``tx`` applied separately (own state, own step-size control) to each top-level child.

    With ``others``, child ``i`` gets the ``i``-th of ``(tx, *others)`` instead (e.g. a wider
    trust region for the critic); their number must match the children.  The state is a tuple
    with one state per child, in the params' flattening order.
    """
    txs = (tx, *others)

    def pick(n: int) -> tuple:
        if not others:
            return (tx,) * n
        if n != len(txs):
            raise ValueError(f"per_child: {len(txs)} transformations for {n} top-level children")
        return txs

    def init_fn(params):
        kids, _ = _children(params)
        return tuple(t.init(k) for t, k in zip(pick(len(kids)), kids, strict=True))

    def update_fn(updates, state, params=None, **extra_args):
        kids, treedef = _children(updates)
        if len(kids) != len(state):
            raise ValueError(f"per_child: the updates have {len(kids)} top-level children, "
                             f"the state was built for {len(state)}")
        param_kids = _children(params)[0] if params is not None else [None] * len(kids)
        extra_kids = {}
        for name, value in extra_args.items():
            value_kids, value_def = _children(value)
            if value_def != treedef:
                raise ValueError(f"per_child: extra argument {name!r} must have the params' "
                                 f"top-level structure {treedef}, got {value_def}")
            extra_kids[name] = value_kids
        new_updates, new_state = [], []
        for i, (t, u, s, p) in enumerate(zip(pick(len(kids)), kids, state, param_kids,
                                             strict=True)):
            u, s = t.update(u, s, p, **{name: v[i] for name, v in extra_kids.items()})
            new_updates.append(u)
            new_state.append(s)
        return treedef.unflatten(new_updates), tuple(new_state)

    return optax.GradientTransformationExtraArgs(init_fn, update_fn)
