"""The lattice Bellman backup: the kernel of the ``"lattice"`` solver and of lattice policy evaluation.

On the count lattice (`coadapt.planning.lattice`) a belief-MDP node is ``(x, n)`` and one
step from it under robot action ``a`` and branch ``b = (k, o)`` lands on
``(x'_b, n + e_c)``, where ``c`` is the step's likelihood class (0: uninformative, ``e_0 =
0``). With the value table ``V [X, N]`` laid out flat (``V[x, n]`` at ``x N + n``) that
successor sits at the flat offset

    start[x, a, b] + n,        start = x'_b N + stride_c,

``stride_c`` being the lattice stride of count axis ``c - 1`` (0 for class 0). So each
``(x, a, b)`` reads ``N`` *contiguous* values, ``V_flat[start : start + N]``: one gather of
slices, with no per-node index table. (For the nodes past the cap the offset can run into
the next state's block; their values are fixed, so what is read there is never used. One
absorbing padding state at the end keeps every read in bounds.)

The branch probabilities of a live state sum to one, so the last branch's is implied:
``sum_b p_b V_b = V_B + sum_{b < B} p_b (V_b - V_B)``, one table fewer to read. And the
belief-weighted tables ``P(b | x, b_n, a) = sum_y L(b | x, a, y) b_n(y)`` and
``b_n . R(x, a)`` are not stored per node: they are formed inside the sweep from the
``[X, A, B, Y]`` and ``[X, A, Y]`` tables and the ``[Y, N]`` node beliefs (``Y`` fused
multiply-adds per value when ``Y`` is small, a matrix product otherwise). The stored
tables stay small; XLA hoists the loop-invariant products out of the sweep loop where
they fit (on CPU it does), so the sweep itself reads them as tables.

These choices follow measurements on XLA:CPU (`benchmarks/bench_solver.py`): a gather of
contiguous slices runs near copy speed, an elementwise gather (the shift table of earlier
versions, ``V[:, shift]``) ten times slower, and one gather per (action, branch), unrolled,
fuses with the arithmetic where a single batched gather does not.

Letters: H value tables iterated together (upper and lower), X observed states (padded),
A robot actions, B branches ``K O``, N lattice nodes.
"""

from __future__ import annotations

from functools import partial
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from coadapt.planning._progress import progress
from coadapt.planning.lattice import Lattice, likelihoods
from coadapt.planning.momdp import MOMDP
from coadapt.planning.scale import chunked_map, pad_axis0


class LatticeTables(NamedTuple):
    """Everything a lattice sweep reads, for ``X`` (padded) observed states.

    Attributes:
      start: int32 ``[X, A, B]`` flat offset of the successor block of each (x, a, branch).
      lik: ``[X, A or 1, B - 1, Y]`` ``P(branch | x, a, y)`` of all but the last branch
        (axis 1 has length 1 when the branches do not depend on the action).
      reward: ``[X, A, Y]`` ``R(x, a, y)``.
      beliefs: ``[Y, N]`` the belief at each lattice node.
      fixed: bool ``[X, N]`` terminal states, overflow nodes and padding: their values are
        held at their start values.
      fixed_upper: ``[X, N]`` the upper table's value where ``fixed``.
      fixed_lower: ``[X, N]`` the lower table's value where ``fixed``.
      upper0: ``[X, N]`` the upper table's start (``b_n . V_mdp(x)``).
      discount: ``[]``.
    """

    start: jax.Array
    lik: jax.Array
    reward: jax.Array
    beliefs: jax.Array
    fixed: jax.Array
    fixed_upper: jax.Array
    fixed_lower: jax.Array
    upper0: jax.Array
    discount: jax.Array

    @property
    def per_state_fields(self):
        """The fields laid out along the observed-state axis (for chunks and shards)."""
        return ("start", "lik", "reward", "fixed", "fixed_upper", "fixed_lower", "upper0")


def lattice_tables(m: MOMDP, lat: Lattice, v_mdp, commit_values, dtype, num_states: int = 0) -> LatticeTables:
    """Precompute a sweep's tables (float64 on the host, cast to ``dtype``).

    Args:
      m: the MOMDP (static hidden value).
      lat: its lattice.
      v_mdp: ``[X, Y]`` known-y optimal values (the upper table's start and past-cap value).
      commit_values: ``[J, X, Y]`` values of the policies the robot commits to past the cap.
      dtype: the solve's float type.
      num_states: pad to this many states (at least ``X + 1``: one absorbing padding state
        keeps the last state's reads in bounds).
    """
    lik = likelihoods(m)  # [X, A, K, O, Y]
    x, a, k, o, _ = lik.shape
    if np.array_equal(lik, np.broadcast_to(lik[:, :1], lik.shape)):
        lik = lik[:, :1]  # the branch does not depend on the action (BAM: the human moves at once): store one
    beliefs = np.asarray(lat.beliefs, np.float64)
    n, y = beliefs.shape
    lik = lik.reshape(x, lik.shape[1], k * o, y)[:, :, :-1]
    reward = np.asarray(m.reward, np.float64)
    side = lat.side
    strides = np.concatenate([[0], side ** np.arange(lat.num_dims - 1, -1, -1)]).astype(np.int64)  # per class
    succ = np.broadcast_to(np.asarray(m.successor)[:, :, :, None], (x, a, k, o))
    start = (succ * n + strides[np.asarray(lat.classes)]).reshape(x, a, k * o)
    terminal = np.asarray(m.terminal)
    fixed = terminal[:, None] | np.asarray(lat.overflow)[None, :]
    bound = np.einsum("ny,xy->xn", beliefs, np.asarray(v_mdp, np.float64))
    commit = np.einsum("ny,jxy->jxn", beliefs, np.asarray(commit_values, np.float64))  # [J, X, N]
    fixed_upper = np.where(terminal[:, None], 0.0, bound)
    fixed_lower = np.where(terminal[:, None], 0.0, commit.max(axis=0))  # past the cap: the best committed policy
    upper0 = fixed_upper
    size = max(num_states, x + 1)
    extra = np.arange(x, size)  # absorbing padding states of value 0 (and room for the last state's reads)
    start = pad_axis0(start, size, (extra * n)[:, None, None] * np.ones((1, a, k * o), np.int64))
    lik, reward = pad_axis0(lik, size, 0.0), pad_axis0(reward, size, 0.0)
    fixed = pad_axis0(fixed, size, True)
    fixed_upper, fixed_lower, upper0 = (pad_axis0(t, size, 0.0) for t in (fixed_upper, fixed_lower, upper0))
    if start.max() + n > size * n or start.min() < 0:  # the gathers promise in-bounds reads
        raise AssertionError("lattice_tables: a successor block falls outside the value table")
    cast = lambda t: jnp.asarray(t, dtype)
    return LatticeTables(jnp.asarray(start, jnp.int32), cast(lik), cast(reward), cast(beliefs.T), jnp.asarray(fixed),
                         cast(fixed_upper), cast(fixed_lower), cast(upper0), cast(m.discount))


_FUSED_Y = 16  # up to this many hidden values the belief weighting is unrolled into the sweep's fusion


def _slices(flat, start, length: int):
    """``flat[start[...] + arange(length)]``, shape ``start.shape + (length,)``: one gather of slices."""
    dims = jax.lax.GatherDimensionNumbers(offset_dims=(start.ndim,), collapsed_slice_dims=(), start_index_map=(0,))
    return jax.lax.gather(flat, start[..., None], dims, (length,), mode=jax.lax.GatherScatterMode.PROMISE_IN_BOUNDS)


def lattice_q(tables: LatticeTables, v, chunks: int = 1, best_only: bool = False):
    """Q values of ``H`` value tables at once: ``v [H, X, N] -> [H, X, A, N]`` (``best_only``: the max over A, ``[H, X, N]``).

    ``Q_h(x, n, a) = R(x, a, n) + gamma sum_b P(b | x, b_n, a) V_h(x'_b, n + e_c)``, computed
    in ``chunks`` blocks of states (each reads the whole of ``v``).
    """
    h, x, n = v.shape
    flat = v.reshape(-1)
    base = (jnp.arange(h, dtype=jnp.int32) * (x * n))[:, None]  # [H, 1]: table h's block
    num_a, num_b = tables.start.shape[1:]
    beliefs = tables.beliefs  # [Y, N]

    def weigh(table):  # [..., Y] -> [..., N]: sum_y table[..., y] b_n(y)
        if beliefs.shape[0] <= _FUSED_Y:
            return sum(table[..., yi, None] * beliefs[yi] for yi in range(beliefs.shape[0]))
        return table @ beliefs

    def block(start, lik, reward):  # start [Xb, A, B], lik [Xb, A|1, B-1, Y], reward [Xb, A, Y]
        qs, best = [], None
        for ai in range(num_a):  # unrolled: each gather fuses with the arithmetic that uses it
            rows = [_slices(flat, base + start[None, :, ai, bi], n) for bi in range(num_b)]  # [H, Xb, N] each
            acc = rows[-1]
            la = lik[:, min(ai, lik.shape[1] - 1)]
            for bi in range(num_b - 1):
                acc = acc + weigh(la[:, bi])[None] * (rows[bi] - rows[-1])
            q = weigh(reward[:, ai])[None] + tables.discount * acc
            if best_only:
                best = q if best is None else jnp.maximum(best, q)
            else:
                qs.append(q)
        out = best if best_only else jnp.stack(qs, axis=2)
        return out if chunks == 1 else jnp.moveaxis(out, 1, 0)  # chunked_map wants states leading

    out = chunked_map(block, (tables.start, tables.lik, tables.reward), chunks)
    return out if chunks == 1 else jnp.moveaxis(out, 0, 1)


@partial(jax.jit, static_argnames=("max_sweeps", "progress_every", "chunks", "check_every"))
def lattice_value_iteration(tables: LatticeTables, x0, tol, gap_tol, max_sweeps: int, progress_every: int = 0, chunks: int = 1,
                            check_every: int = 8):
    """Iterate the upper and lower tables together until the residuals or the gap at ``(x0, prior)`` are small.

    The upper table starts at ``upper0`` and only decreases (``min`` with the backup), the
    lower one at ``fixed_lower`` and only increases; fixed nodes keep their start values.
    The sup-norm residuals cost a pass over both tables, as much as a third of a sweep on
    XLA:CPU, so they are computed every ``check_every`` sweeps, on the last sweep and
    whenever the gap test stops the loop; in between the last ones are carried (value
    iteration's residuals only shrink, so they stay valid bounds).

    Returns:
      ``(upper [X, N], lower [X, N], q [X, N, A] greedy in lower, residual of upper, sweeps)``.

    Example (what `coadapt.planning.solve` does for a lattice model, without the cap search):
      >>> import jax.numpy as jnp
      >>> from coadapt.tasks import table_carrying
      >>> from coadapt.planning.builders import bam_momdp
      >>> from coadapt.planning.lattice import find_lattice
      >>> from coadapt.planning.mdp import arrays_only, mdp_values, policy_values
      >>> m = arrays_only(bam_momdp(table_carrying()))
      >>> known = mdp_values(m)
      >>> commit = policy_values(m, jnp.argmax(known.q, axis=1).T)  # the known-alpha optimal policies
      >>> tables = lattice_tables(m, find_lattice(m, cap=16), known.v, commit, jnp.float32)
      >>> x0, tol, gap = int(m.initial_state), jnp.float32(1e-6), jnp.float32(5e-4)
      >>> upper, lower, q, residual, sweeps = lattice_value_iteration(tables, x0, tol, gap, max_sweeps=500)
      >>> bool(lower[x0, 0] <= upper[x0, 0] <= 1.001 * lower[x0, 0]), q.shape[2]  # node 0: the prior
      (True, 2)
    """

    def gap_closed(v):
        return v[0, x0, 0] - v[1, x0, 0] <= gap_tol * jnp.abs(v[1, x0, 0])

    def sweep(carry):
        v, res_u, res_l, i = carry
        best = lattice_q(tables, v, chunks, best_only=True)
        new = jnp.where(tables.fixed[None], v, jnp.stack([jnp.minimum(best[0], v[0]), jnp.maximum(best[1], v[1])]))
        check = ((i + 1) % check_every == 0) | (i + 1 == max_sweeps) | gap_closed(new)
        res_u, res_l = jax.lax.cond(check, lambda: (jnp.max(v[0] - new[0]), jnp.max(new[1] - v[1])), lambda: (res_u, res_l))
        progress("lattice", progress_every, i + 1, res_u, new[0, x0, 0], new[1, x0, 0])
        return new, res_u, res_l, i + 1

    def cond(carry):
        v, res_u, res_l, i = carry
        return (i < max_sweeps) & ~((res_u <= tol) & (res_l <= tol)) & ~gap_closed(v)

    inf = jnp.asarray(jnp.inf, tables.reward.dtype)
    v0 = jnp.stack([jnp.where(tables.fixed, tables.fixed_upper, tables.upper0), tables.fixed_lower])
    v, res_u, _, sweeps = jax.lax.while_loop(cond, sweep, (v0, inf, inf, 0))
    q = lattice_q(tables, v[1:], chunks)[0]  # [X, A, N], greedy in the certified lower table
    return v[0], v[1], jnp.moveaxis(q, 1, 2), res_u, sweeps


@partial(jax.jit, static_argnames=("max_sweeps",))
def lattice_policy_values(tables: LatticeTables, fixed_values, actions, tol, max_sweeps: int):
    """Evaluate a policy on the lattice: iterate ``V = R_pi + gamma P_pi V``; ``actions int32 [X, N]``.

    ``fixed_values [X, N]`` are held at the fixed nodes. Returns ``(V [X, N], residual)``.
    """

    def body(carry):
        v, _, i = carry
        q = lattice_q(tables, v[None])[0]  # [X, A, N]
        new = jnp.where(tables.fixed, fixed_values, jnp.take_along_axis(q, actions[:, None, :], axis=1)[:, 0])
        return new, jnp.abs(new - v).max(), i + 1

    v0 = jnp.where(tables.fixed, fixed_values, 0.0)
    inf = jnp.asarray(jnp.inf, v0.dtype)
    v, res, _ = jax.lax.while_loop(lambda c: (c[1] > tol) & (c[2] < max_sweeps), body, (v0, inf, 0))
    return v, res
