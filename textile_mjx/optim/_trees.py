"""Pytree helpers of :mod:`textile_mjx.optim.kfac`: dense layers and factor layers found under
any pytree container (dicts, flax struct dataclasses, named tuples, lists), addressed by key
paths; the optimizer state keeps them as nested dicts."""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import jax

Array = jax.Array
Path = tuple[str, ...]


def _is_dense(node: Any) -> bool:
    return (
        isinstance(node, Mapping)
        and "kernel" in node
        and set(node) <= {"kernel", "bias"}
        and getattr(node["kernel"], "ndim", 0) == 2
    )


def _key_name(key: Any) -> str:
    """The string name of one pytree path entry (dict key, attribute, or sequence index)."""
    for attr in ("key", "name", "idx"):
        if hasattr(key, attr):
            return str(getattr(key, attr))
    return str(key)


def _layers_with_paths(tree: Any, is_layer) -> dict[Path, Any]:
    """``{path: node}`` of every node of ``tree`` that ``is_layer``, under any pytree container.

    Dicts, but also registered pytree nodes such as flax ``struct.dataclass`` (brax's
    ``PPONetworkParams``), named tuples and lists; the path is the tuple of the entries' names.
    """
    flat, _ = jax.tree_util.tree_flatten_with_path(tree, is_leaf=is_layer)
    return {tuple(_key_name(k) for k in path): node for path, node in flat if is_layer(node)}


def _is_factor(node: Any) -> bool:
    return isinstance(node, Mapping) and "A" in node and "G" in node


def _is_diag(node: Any) -> bool:
    return isinstance(node, Mapping) and set(node) == {"diag"}


def _dense_layers(tree: Any) -> dict[Path, Mapping[str, Array]]:
    """``{path: {'kernel', 'bias'}}`` of every dense layer of a parameter pytree."""
    return _layers_with_paths(tree, _is_dense)


def _factor_layers(tree: Any) -> tuple[dict[Path, Mapping[str, Array]], dict[Path, Array]]:
    """``({path: {'A', 'G'}}, {path: diag})`` of a factor pytree: the Kronecker factors of
    dense layers and the diagonal Fisher of other parameter arrays; array leaves outside such
    entries are an error (a factor pytree the traversal cannot read must not pass as "no
    factors")."""
    either = lambda n: _is_factor(n) or _is_diag(n)  # noqa: E731
    flat, _ = jax.tree_util.tree_flatten_with_path(tree, is_leaf=either)
    stray = [jax.tree_util.keystr(path) for path, node in flat if not either(node)]
    extra = [jax.tree_util.keystr(path) for path, node in flat
             if _is_factor(node) and set(node) != {"A", "G"}]
    if extra:
        raise ValueError(f"kfac_factors layers with entries other than 'A' and 'G': {extra[:5]}")
    if stray:
        raise ValueError("kfac_factors entries outside any {'A', 'G'} layer or {'diag'} "
                         f"entry: {stray[:5]}")
    diag = {p: d["diag"] for p, d in _layers_with_paths(tree, _is_diag).items()}
    return _layers_with_paths(tree, _is_factor), diag


def _leaves(tree: Any) -> dict[Path, Array]:
    """``{path: array}`` of every leaf of a parameter pytree."""
    flat, _ = jax.tree_util.tree_flatten_with_path(tree)
    return {tuple(_key_name(k) for k in path): x for path, x in flat}


def _replace_leaves(tree: Any, new: Mapping[Path, Array]) -> Any:
    """``tree`` with the leaves at the paths of ``new`` replaced."""
    def swap(path, x):
        return new.get(tuple(_key_name(k) for k in path), x)

    return jax.tree_util.tree_map_with_path(swap, tree)


def _nest(flat: Mapping[Path, Any]) -> dict:
    out: dict = {}
    for path, value in flat.items():
        node = out
        for k in path[:-1]:
            node = node.setdefault(k, {})
        node[path[-1]] = value
    return out


def _flatten_nested(tree: Any, leaf_keys: set[str], path: Path = ()) -> dict[Path, Any]:
    if isinstance(tree, Mapping) and set(tree) == leaf_keys:
        return {path: tree}
    out = {}
    for k, v in tree.items():
        out.update(_flatten_nested(v, leaf_keys, (*path, k)))
    return out


def _replace(tree: Any, new: Mapping[Path, Any]) -> Any:
    """``tree`` with the dense layers at the paths of ``new`` replaced (same container types)."""
    def swap(path, node):
        key = tuple(_key_name(k) for k in path)
        return type(node)(new[key]) if _is_dense(node) and key in new else node

    return jax.tree_util.tree_map_with_path(swap, tree, is_leaf=_is_dense)
