"""Pytrees with a static part: what jitted entry points trace, and what they key compilation on.

Policies, robots and a model's data are pytrees whose array leaves change from call to call
while their structure and their non-array leaves (functions, Python numbers, strings) do
not. `split_static` separates the two, so a jitted function takes the arrays as traced
arguments and the rest as a hashable static argument: freshly built objects of the same
shapes share one compiled program.
"""

from __future__ import annotations

import jax
import numpy as np


def _is_array(leaf) -> bool:
    return isinstance(leaf, (jax.Array, np.ndarray, np.generic))


def split_static(tree):
    """``(arrays, static)``: a pytree's array leaves, and a hashable rest to key compilation on.

    ``static`` holds the tree structure and the leaves that are not arrays (functions,
    Python numbers), with ``None`` where an array goes; `join_static` rebuilds the tree.

    Example:
      >>> import jax.numpy as jnp
      >>> arrays, static = split_static((jnp.zeros(2), abs))
      >>> len(arrays), static == split_static((jnp.ones(2), abs))[1]
      (1, True)
    """
    leaves, treedef = jax.tree_util.tree_flatten(tree)
    arrays = [leaf for leaf in leaves if _is_array(leaf)]
    return arrays, (treedef, tuple(None if _is_array(leaf) else leaf for leaf in leaves))


def join_static(arrays, static):
    """The pytree `split_static` took apart.

    Example:
      >>> arrays, static = split_static({"x": np.zeros(3), "n": 3})
      >>> join_static(arrays, static)["n"]
      3
    """
    treedef, rest = static
    it = iter(arrays)
    return jax.tree_util.tree_unflatten(treedef, [next(it) if leaf is None else leaf for leaf in rest])
