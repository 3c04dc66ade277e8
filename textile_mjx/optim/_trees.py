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


def _dense_layers(tree: Any) -> dict[Path, Mapping[str, Array]]:
    """``{path: {'kernel', 'bias'}}`` of every dense layer of a parameter pytree."""
    return _layers_with_paths(tree, _is_dense)


def _factor_layers(tree: Any) -> dict[Path, Mapping[str, Array]]:
    """``{path: {'A', 'G'}}`` of a factor pytree; array leaves outside such a layer are an
    error (a factor pytree the traversal cannot read must not pass as "no factors")."""
    flat, _ = jax.tree_util.tree_flatten_with_path(tree, is_leaf=_is_factor)
    stray = [jax.tree_util.keystr(path) for path, node in flat if not _is_factor(node)]
    if stray:
        raise ValueError(f"kfac_factors entries outside any {{'A', 'G'}} layer: {stray[:5]}")
    return _layers_with_paths(tree, _is_factor)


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
