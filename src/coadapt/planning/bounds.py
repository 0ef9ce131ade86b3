"""The point-based solver's tables and bound kernels: sparse transitions, successor beliefs,
the fast informed bound and sawtooth interpolation.

A MOMDP step from ``(x, b)`` under action ``a`` with branch ``k`` and observation ``o`` gives
the *unnormalised* successor belief

    beta_{a k o}(y') = sum_y b(y) P(k | x, a, y) T(y' | x, a, k, y) O(o | x'_k, a, y'),

whose mass is ``P(k, o | x, b, a)``. Every value bound here is positively homogeneous in the
belief (alpha vectors are linear, the fast informed bound is a max of linear functions,
sawtooth interpolation scales too), so a bound at ``beta`` is ``P(k, o) V(b')`` without
normalising. Hidden transitions are stored row-sparse (``R`` non-zeros per row, padded with
zeros), so RockSample's 256-value identity blocks cost one gather, not a 256 x 256 product.

The **fast informed bound** (Hauskrecht 2000) iterates, from the known-y MDP's ``Q``,

    Q(x, a, y) = R(x, a, y) + gamma sum_{k, o} max_a' sum_y' P(k | x, a, y) T(y' | y) O(o | y') Q(x'_k, a', y'),

and ``max_a b . Q(x, a)`` bounds ``V*(x, b)`` from above; each iterate does (the operator is
monotone and lies below the MDP's). **Sawtooth interpolation** (Hauskrecht 2000, as in HSVI
and SARSOP) refines it at stored beliefs ``b_i`` with upper values ``v_i``:

    U(x, b) = min( max_a b . Q(x, a),  b . c + min_i (v_i - b_i . c) min_{y: b_i(y) > 0} b(y) / b_i(y) ),

with ``c(y) = max_a Q(x, a, y)`` the corner values; it is an upper bound whenever every
``v_i`` is (the value function is convex).

Letters: X observed states, Y hidden values, A actions, K branches, O observations, R
non-zeros per transition row, M stored upper points per observed state.
"""

from __future__ import annotations

from functools import partial
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from coadapt.planning.momdp import MOMDP

OFF = -1.0  # an upper point's inverse belief off its support: such y do not enter its sawtooth ratio


class PointTables(NamedTuple):
    """A MOMDP laid out for point-based backups.

    Attributes:
      successor: int32 ``[X, A, K]`` next observed state of each branch.
      branch: ``[X, A, K, Y]`` ``P(k | x, a, y)``.
      obs: ``[X, A, K, Y, O]`` ``P(o | x'_k, a, y')`` gathered at each branch's successor.
      t_index: int32 ``[X, A, K, Y, R]`` the ``y'`` of each non-zero of ``T(. | x, a, k, y)``.
      t_value: ``[X, A, K, Y, R]`` their probabilities (0 in padding).
      u_index: int32 ``[X, A, K, Y, R']`` the ``y`` of each non-zero of column ``y'``.
      u_value: ``[X, A, K, Y, R']`` their probabilities.
      reward: ``[X, A, Y]``.
      terminal: bool ``[X]``.
      discount: ``[]``.
    """

    successor: jax.Array
    branch: jax.Array
    obs: jax.Array
    t_index: jax.Array
    t_value: jax.Array
    u_index: jax.Array
    u_value: jax.Array
    reward: jax.Array
    terminal: jax.Array
    discount: jax.Array


def _row_sparse(trans: np.ndarray):
    """``[..., Y, Y']`` -> index and value ``[..., Y, R]`` of each row's non-zeros (R the most in a row)."""
    y = trans.shape[-1]
    eye = np.eye(y, dtype=bool)
    blocks = trans.reshape(-1, y, y)
    is_eye = np.all((blocks != 0) == eye, axis=(1, 2)) & np.allclose(blocks[:, eye], 1.0)
    nnz = int(max(1, (blocks[~is_eye] != 0).sum(axis=-1).max(initial=1)))
    index = np.broadcast_to(np.arange(y)[:, None], (blocks.shape[0], y, nnz)).copy()
    value = np.zeros((blocks.shape[0], y, nnz))
    value[is_eye, :, 0] = 1.0
    rest = np.nonzero(~is_eye)[0]
    if len(rest):
        sub = blocks[rest]
        order = np.argsort(sub == 0, axis=-1, kind="stable")[..., :nnz]  # non-zeros first
        index[rest] = order
        value[rest] = np.take_along_axis(sub, order, axis=-1)
    shape = trans.shape[:-1] + (nnz,)
    return index.reshape(shape).astype(np.int32), value.reshape(shape)


def point_tables(m: MOMDP, dtype=jnp.float32) -> PointTables:
    """The `PointTables` of a MOMDP (row- and column-sparse hidden transitions).

    Example:
      >>> from coadapt.planning.builders import tiger_momdp
      >>> t = point_tables(tiger_momdp())
      >>> t.t_index.shape, t.obs.shape     # [X, A, K, Y, R], [X, A, K, Y, O]
      ((1, 3, 1, 2, 2), (1, 3, 1, 2, 2))
    """
    succ = np.asarray(m.successor)
    x, a, k = succ.shape
    y = m.num_hidden
    if m.hidden_transition is None:
        trans = np.broadcast_to(np.eye(y), (x, a, k, y, y))
    else:
        trans = np.asarray(m.hidden_transition, np.float64)
    t_index, t_value = _row_sparse(trans)
    u_index, u_value = _row_sparse(np.swapaxes(trans, -1, -2))
    obs = np.asarray(m.observation, np.float64)[succ, np.arange(a)[None, :, None]]  # [X, A, K, Y', O]
    cast = lambda v: jnp.asarray(v, dtype)
    return PointTables(jnp.asarray(succ, jnp.int32), cast(m.branch_prob), cast(obs), jnp.asarray(t_index), cast(t_value),
                       jnp.asarray(u_index), cast(u_value), cast(m.reward), jnp.asarray(m.terminal, bool), cast(m.discount))


def _rows(v, index, value):
    """Sparse ``[Y, Y']`` matrices times vectors: ``out[b, c, y] = sum_r v[b, c, index[b, y, r]] value[b, y, r]``.

    ``index`` and ``value`` are ``[*B, Y, R]``, ``v`` is ``[*B, *C, Y']``; returns ``[*B, *C, Y]``.
    One ``take_along_axis`` over the flattened batch (a vmapped ``v[..., index]`` of these
    shapes crashed XLA's CPU backend in jax 0.10.2).
    """
    batch, (y, r) = index.shape[:-2], index.shape[-2:]
    nb = int(np.prod(batch, dtype=np.int64))
    extra = v.shape[len(batch):-1]
    flat = v.reshape((nb, -1, v.shape[-1]))
    idx = jnp.broadcast_to(index.reshape(nb, 1, y * r), (nb, flat.shape[1], y * r))
    out = (jnp.take_along_axis(flat, idx, axis=2).reshape(nb, -1, y, r) * value.reshape(nb, 1, y, r)).sum(-1)
    return out.reshape(batch + extra + (y,))


def successor_beliefs(t: PointTables, x, b):
    """``[A, K, O, Y']`` the unnormalised successor beliefs ``beta_{a k o}`` of ``(x, b)``."""
    bb = b * t.branch[x]  # [A, K, Y]
    moved = _rows(bb, t.u_index[x], t.u_value[x])  # [A, K, Y']
    return jnp.moveaxis(moved[..., None] * t.obs[x], -1, 2)


def back_project(t: PointTables, x, g):
    """``[A, K, Y'] -> [A, Y]``: ``sum_k P(k | x, a, y) sum_y' T(y' | x, a, k, y) g[a, k, y']``."""
    moved = _rows(g, t.t_index[x], t.t_value[x])  # [A, K, Y]
    return (t.branch[x] * moved).sum(1)


def _expected_next(t: PointTables, v):
    """``[X, A, Y]``: ``sum_k P(k | x, a, y) sum_y' T(y' | x, a, k, y) v[x'_k, y']`` for values ``v [X, Y]``."""
    return (t.branch * _rows(v[t.successor], t.t_index, t.t_value)).sum(axis=2)


@partial(jax.jit, static_argnames=("max_sweeps",))
def known_state_values(t: PointTables, policies, tol=1e-6, max_sweeps: int = 20_000):
    """``(Q_mdp [X, A, Y], V_pol [J, X, Y])``: the known-y MDP's Q from above, and the values of
    belief-independent policies ``policies [J, X]`` from below (each iterate a bound), on the
    sparse tables (`coadapt.planning.mdp` does the same on dense ones).

    Example:
      >>> from coadapt.planning.builders import tiger_momdp
      >>> import jax.numpy as jnp
      >>> q, v = known_state_values(point_tables(tiger_momdp()), jnp.zeros((1, 1), jnp.int32))
      >>> round(float(q[0].max()), 1), round(float(v[0, 0, 0]), 1)   # open the right door; listen for ever
      (200.0, -20.0)
    """
    r = t.reward
    gamma = t.discount
    lo = jnp.minimum(r.min(), 0.0) / (1 - gamma)
    hi = jnp.maximum(r.max(), 0.0) / (1 - gamma)
    term = t.terminal[:, None]
    num_j = policies.shape[0]
    pick = lambda q, pol: jnp.take_along_axis(q, pol[:, None, None], axis=1)[:, 0]  # [X, A, Y] -> [X, Y]

    def body(c):
        v_up, v_lo, _, i = c
        q = r + gamma * _expected_next(t, v_up)
        up = jnp.where(term, 0.0, jnp.minimum(q.max(axis=1), v_up))
        low = jax.vmap(lambda v, pol: pick(r + gamma * _expected_next(t, v), pol))(v_lo, policies)
        low = jnp.where(term[None], 0.0, jnp.maximum(low, v_lo))
        res = jnp.maximum(jnp.abs(up - v_up).max(), jnp.abs(low - v_lo).max())
        return up, low, res, i + 1

    shape = r[:, 0].shape
    v_up = jnp.where(term, 0.0, jnp.full(shape, hi, r.dtype))
    v_lo = jnp.broadcast_to(jnp.where(term, 0.0, jnp.full(shape, lo, r.dtype)), (num_j,) + shape)
    v_up, v_lo, _, _ = jax.lax.while_loop(lambda c: (c[2] > tol) & (c[3] < max_sweeps), body,
                                          (v_up, v_lo, jnp.asarray(jnp.inf, r.dtype), 0))
    q = jnp.where(t.terminal[:, None, None], 0.0, r + gamma * _expected_next(t, v_up))
    return q, v_lo


def _fib_sweep(t: PointTables, q):
    """One sweep of the fast informed bound, ``[X, A, Y] -> [X, A, Y]``."""
    nxt = q[t.successor]  # [X, A, K, A', Y']
    h = nxt[:, :, :, :, None, :] * jnp.moveaxis(t.obs, -1, -2)[:, :, :, None, :, :]  # [X, A, K, A', O, Y']
    rows = _rows(h, t.t_index, t.t_value)  # [X, A, K, A', O, Y]
    best = rows.max(axis=3).sum(axis=3)  # [X, A, K, Y]
    new = t.reward + t.discount * (t.branch * best).sum(axis=2)
    return jnp.where(t.terminal[:, None, None], 0.0, new)


@partial(jax.jit, static_argnames=("max_sweeps",))
def fast_informed_bound(t: PointTables, q_mdp, tol=1e-6, max_sweeps: int = 2000):
    """The fast informed bound from above: ``(Q [X, A, Y], residual, sweeps)``.

    Started from the known-y MDP's ``Q`` (an upper bound), each iterate is kept below the
    previous one, so every iterate bounds ``V*`` from above.

    Example:
      >>> from coadapt.planning.builders import tiger_momdp
      >>> from coadapt.planning.mdp import arrays_only, mdp_values
      >>> m = arrays_only(tiger_momdp())
      >>> q, _, _ = fast_informed_bound(point_tables(m), mdp_values(m).q)
      >>> bool((q <= mdp_values(m).q + 1e-4).all()), round(float(q[0].max(0) @ m.initial_belief), 1)
      (True, 92.8)
    """
    def body(c):
        q, _, i = c
        new = jnp.minimum(_fib_sweep(t, q), q)
        return new, jnp.abs(new - q).max(), i + 1

    q0 = jnp.where(t.terminal[:, None, None], 0.0, q_mdp.astype(t.reward.dtype))
    return jax.lax.while_loop(lambda c: (c[1] > tol) & (c[2] < max_sweeps), body, (q0, jnp.asarray(jnp.inf, q0.dtype), 0))


def sawtooth(beta, q, corner, inv, excess):
    """Upper bound at unnormalised beliefs: min of the fast informed bound and sawtooth interpolation.

    Args:
      beta: ``[..., Y]`` beliefs (any mass).
      q: ``[..., A, Y]`` the fast informed bound of each belief's observed state.
      corner: ``[..., Y]`` corner values ``max_a q``.
      inv: ``[..., M, Y]`` ``1 / b_i`` on the stored points' support, `OFF` off it, 0 in empty slots.
      excess: ``[..., M]`` ``v_i - b_i . corner`` (``<= 0``; 0 in empty slots).

    Returns:
      ``[...]`` the bound.
    """
    fib = jnp.einsum("...y,...ay->...a", beta, q).max(-1)
    base = (beta * corner).sum(-1)
    ratio = jnp.where(inv >= 0, beta[..., None, :] * inv, jnp.inf).min(-1)  # [..., M]; empty slots: 0
    return jnp.minimum(fib, base + jnp.minimum((ratio * excess).min(-1), 0.0))
