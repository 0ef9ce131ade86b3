"""The Freudenthal grid on the belief simplex and barycentric interpolation (Lovejoy 1991).

At resolution ``M`` the grid points are the beliefs ``v / M`` with ``v`` a composition of
``M`` into ``Y`` non-negative integer parts: ``G = C(M + Y - 1, Y - 1)`` points. A belief
``b`` lies in one simplex of Freudenthal's triangulation; with cumulative coordinates
``z_i = M sum_{j >= i} b_j`` (so ``z_0 = M``), base ``floor(z)`` and fractions
``d = z - floor(z)`` sorted as ``s_1 >= ... >= s_{Y-1}``, its ``Y`` vertices are
``base + e_{p_1} + ... + e_{p_j}`` (``j = 0..Y-1``) with weights ``s_j - s_{j+1}``
(``s_0 = 1``, ``s_Y = 0``). The weights are non-negative, sum to one and reproduce ``b``;
interpolating a convex function's values from above gives an upper bound of it.

Letters: Y hidden values, G grid points.
"""

from __future__ import annotations

import itertools
from functools import partial
from math import comb

import jax
import jax.numpy as jnp
import numpy as np


def num_grid_points(num_hidden: int, resolution: int) -> int:
    """``G = C(M + Y - 1, Y - 1)``."""
    return comb(resolution + num_hidden - 1, num_hidden - 1)


def _binomials(num_hidden: int, resolution: int) -> np.ndarray:
    # the ranks read only C(c, j) with c - j < M, at most the number of grid points; the other
    # entries (C(93, 46) ~ 1e27 at 92 hidden values) are capped to fit int64
    n = resolution + num_hidden
    return np.array([[min(comb(i, j), 2**62) for j in range(num_hidden + 1)] for i in range(n + 1)], np.int64)


def _rank_z(z, binom):
    """Colex rank of the cumulative coordinates ``z [..., Y]`` (``z_0 = M`` dropped)."""
    y = z.shape[-1]
    i = jnp.arange(1, y)
    c = z[..., 1:] + (y - 1 - i)  # strictly decreasing in i
    return jnp.sum(binom[c, y - i], axis=-1)


def successor_beliefs(points, matrices) -> np.ndarray:
    """float64 ``[C, G, Y']``: ``b' ∝ b_g @ matrices[c]`` at every grid point (uniform where that is 0)."""
    nxt = np.einsum("gy,cyz->cgz", np.asarray(points, np.float64), np.asarray(matrices, np.float64))
    tot = nxt.sum(axis=-1, keepdims=True)
    return np.where(tot > 0, nxt / np.where(tot > 0, tot, 1.0), 1.0 / nxt.shape[-1])


def grid_points(num_hidden: int, resolution: int) -> np.ndarray:
    """float64 ``[G, Y]`` the grid, in the order of `interpolate`'s indices.

    Example:
      >>> grid_points(2, 2).tolist()
      [[1.0, 0.0], [0.5, 0.5], [0.0, 1.0]]
    """
    y, m = num_hidden, resolution
    # stars and bars: the y - 1 bar positions among m + y - 1 slots give each composition of m
    # once (C(m + y - 1, y - 1) of them; filtering all (m + 1)^y tuples never ends at y = 60)
    bars = np.array(list(itertools.combinations(range(m + y - 1), y - 1)), np.int64).reshape(comb(m + y - 1, y - 1), y - 1)
    edges = np.concatenate([np.full((len(bars), 1), -1), bars, np.full((len(bars), 1), m + y - 1)], axis=1)
    v = np.diff(edges, axis=1) - 1
    z = np.cumsum(v[:, ::-1], axis=1)[:, ::-1]
    rank = np.asarray(_rank_z(jnp.asarray(z), jnp.asarray(_binomials(y, m))))
    out = np.empty_like(v)
    out[rank] = v
    return out / m


@partial(jax.jit, static_argnames=("resolution",))
def interpolate(belief, resolution: int):
    """Freudenthal vertices and barycentric weights of a belief.

    Args:
      belief: ``[Y]`` (any leading axes broadcast via ``vmap``).
      resolution: M (static).

    Returns:
      ``(index int32 [Y], weight [Y])``: ``sum_j weight_j grid[index_j] == belief``.

    Example:
      >>> import jax.numpy as jnp
      >>> idx, w = interpolate(jnp.array([0.3, 0.7]), 2)
      >>> idx.tolist(), [round(float(v), 3) for v in w]
      ([1, 2], [0.6, 0.4])
    """
    y = belief.shape[-1]
    binom = jnp.asarray(_binomials(y, resolution))
    b = jnp.clip(belief, 0.0, None)
    b = b / b.sum()
    z = resolution * jnp.cumsum(b[::-1])[::-1]
    z = z.at[0].set(resolution)
    base = jnp.floor(z)
    base = jnp.minimum(base, resolution)
    d = z - base
    d = d.at[0].set(-1.0)  # never move z_0
    order = jnp.argsort(-d, stable=True)[: y - 1]  # the Y-1 largest fractions
    s = jnp.concatenate([jnp.ones((1,), d.dtype), jnp.clip(d[order], 0.0, 1.0), jnp.zeros((1,), d.dtype)])
    weight = s[:-1] - s[1:]  # [Y]
    steps = jnp.zeros((y, y), jnp.int32).at[jnp.arange(1, y), order].set(1)
    vertices = base.astype(jnp.int32)[None, :] + jnp.cumsum(steps, axis=0)  # [Y, Y] cumulative coords
    # keep z non-increasing (ties at 0 fractions): a vertex with zero weight may be invalid
    vertices = jnp.minimum(vertices, resolution)
    vertices = jax.lax.cummin(vertices, axis=1)
    return _rank_z(vertices, binom).astype(jnp.int32), weight


@partial(jax.jit, static_argnames=("resolution",))
def interpolate_many(beliefs, resolution: int):
    """`interpolate` over a leading axis: ``[N, Y] -> ([N, Y], [N, Y])``."""
    return jax.vmap(lambda b: interpolate(b, resolution))(beliefs)
