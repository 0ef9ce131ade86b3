"""Point-based value iteration with certified bounds (HSVI / SARSOP style, batched and jitted).

Two value sets per observed state ``x`` (the MOMDP factoring: the observed part indexes
the sets, as in SARSOP):

* a **lower set** of alpha vectors ``alpha [Y]``, each the value of a conditional plan, so
  ``max_alpha b . alpha <= V*(x, b)``; it starts from the blind policies (each action played
  for ever) and grows by point-based backups
  (Pineau et al. 2003): at ``(x, b)``, each branch and observation keeps the alpha of
  ``x'_k`` that is best at ``beta_{a k o}``, and
  ``alpha_a = R(x, a) + gamma sum_{k, o} P(k, y', o | x, a, .) alpha_{a k o}``;
  the best ``alpha_a`` at ``b`` joins the set when it raises the bound there;
* an **upper set** of beliefs with upper values, read by sawtooth interpolation over the
  fast informed bound (`coadapt.planning.bounds`); the backup
  ``max_a b . R(x, a) + gamma sum_{k, o} U(x'_k, beta_{a k o})`` at a belief joins it when
  it lowers the bound there.

Beliefs are sampled as in HSVI (Smith & Simmons 2004) and SARSOP (Kurniawati et al. 2008):
``T`` trajectories at once from the start, each step taking the action that is best for the
upper bound and a branch and observation drawn in proportion to the weighted excess gap
``U - L - P(k, o) eps gamma^-(t+1)`` of the successor; a trajectory that reaches a belief
whose gap is below ``eps gamma^-t`` starts again from the root. Then the visited beliefs are
backed up in reverse order of depth, all ``T`` of a depth in one batch, so one round carries
improvements from the leaves to the root. ``eps`` is half the current gap at the root.

Everything in a round is one jitted program of fixed shapes: the sets live in arrays of
``N`` (lower) and ``M`` (upper) slots per observed state, filled in order; when a set
fills, alphas that are best at no stored belief are dropped, and if that does not free a
quarter of the slots the capacity doubles (one recompilation per doubling, never one per
round). Bounds are in the solve's dtype (float32 by default: certificates hold up to
rounding, about 1e-6 relative).

Letters: X observed states, Y hidden values, A actions, K branches, O observations, N / M
lower / upper slots per observed state, T trajectories per round, D their depth; A0 and S the
first actions and successors of a `Root` (the start).
"""

from __future__ import annotations

import math
import sys
import time
from functools import partial
from typing import NamedTuple, Optional

import jax
import jax.numpy as jnp
import numpy as np

from coadapt.planning.bounds import (OFF, PointTables, back_project, fast_informed_bound, known_state_values, point_tables, sawtooth,
                                     successor_beliefs)
from coadapt.planning.mdp import arrays_only
from coadapt.planning.momdp import MOMDP


class LowerSet(NamedTuple):
    """Alpha vectors per observed state.

    Attributes:
      vectors: ``[X, N, Y]`` (slots past ``count`` are unused).
      actions: int32 ``[X, N]`` each vector's first action.
      count: int32 ``[X]`` vectors in use.
      beliefs: ``[X, N, Y]`` the belief each vector was backed up at (its witness in pruning).
      successors: int32 ``[X, N, K, O]`` the plan after the first action: for each branch
        and observation, the slot of the vector it continues with in the set of ``x'_k``
        (-1: none, at terminal states). Pruning keeps every vector a kept one continues
        with, so the policy that acts by the best vector achieves at least the lower bound.
    """

    vectors: jax.Array
    actions: jax.Array
    count: jax.Array
    beliefs: jax.Array
    successors: jax.Array


class UpperSet(NamedTuple):
    """Upper-bound points per observed state, with the fast informed bound they refine.

    Attributes:
      beliefs: ``[X, M, Y]`` stored beliefs ``b_i``.
      values: ``[X, M]`` their upper values ``v_i``.
      count: int32 ``[X]`` points in use.
      inv: ``[X, M, Y]`` ``1 / b_i`` on the support, `OFF` (-1) off it, 0 in unused slots.
      excess: ``[X, M]`` ``v_i - b_i . corner`` (0 in unused slots).
      q: ``[X, A, Y]`` the fast informed bound.
      corner: ``[X, Y]`` ``max_a q``: the upper values of the point beliefs.
    """

    beliefs: jax.Array
    values: jax.Array
    count: jax.Array
    inv: jax.Array
    excess: jax.Array
    q: jax.Array
    corner: jax.Array


class PointBounds(NamedTuple):
    """What a ``"point"`` `coadapt.planning.Solution` carries (its ``nodes``).

    Attributes:
      lower: the `LowerSet`.
      upper: the `UpperSet`.
      rounds: rounds run.
      history: float ``[R, 3]`` seconds, lower and upper bound at the root after each round.
    """

    lower: LowerSet
    upper: UpperSet
    rounds: int
    history: np.ndarray


# --- evaluating the sets ---------------------------------------------------------------------


def lower_value(lower: LowerSet, x, b):
    """``max_alpha b . alpha`` over the alphas of ``x`` (``b`` of any mass): ``(value, index)``."""
    n = lower.vectors.shape[1]
    score = jnp.where(jnp.arange(n) < lower.count[x], lower.vectors[x] @ b, -jnp.inf)
    return score.max(), jnp.argmax(score)


def upper_value(upper: UpperSet, x, b):
    """The sawtooth upper bound at ``(x, b)`` (``b`` of any mass)."""
    return sawtooth(b, upper.q[x], upper.corner[x], upper.inv[x], upper.excess[x])


def _successor_bounds(t: PointTables, lower: LowerSet, upper: UpperSet, x, b):
    """At every ``(a, k, o)`` of ``(x, b)``: ``beta [A, K, O, Y]``, lower values and best alpha slots ``[A, K, O]``, upper values."""
    beta = successor_beliefs(t, x, b)
    num_x, n, _ = lower.vectors.shape
    if num_x == 1:  # one alpha set for every successor: a plain matrix product
        score = jnp.einsum("akoy,ny->akon", beta, lower.vectors[0])
        live = jnp.arange(n) < lower.count[0]
        saw = sawtooth(beta, upper.q[0], upper.corner[0], upper.inv[0], upper.excess[0])
    else:
        xs = t.successor[x]  # [A, K]
        score = jnp.einsum("akoy,akny->akon", beta, lower.vectors[xs])
        live = (jnp.arange(n) < lower.count[xs][..., None])[:, :, None, :]
        saw = sawtooth(beta, upper.q[xs][:, :, None], upper.corner[xs][:, :, None], upper.inv[xs][:, :, None],
                       upper.excess[xs][:, :, None])
    score = jnp.where(live, score, -jnp.inf)
    return beta, score.max(-1), jnp.argmax(score, -1), saw


@jax.jit
def backup(t: PointTables, lower: LowerSet, upper: UpperSet, x, b):
    """Point-based backups of both bounds at one belief ``(x, b)`` (``b`` normalised).

    Returns:
      ``(alpha [Y], action, lower_value, upper_value)``: the backed-up alpha vector (the
      value of "do ``action``, then the best stored plan of each branch"), its value at
      ``b``, and the Bellman backup of the upper bound at ``b``.
    """
    return _backup(t, lower, upper, x, b)[:4]


def _backup(t: PointTables, lower: LowerSet, upper: UpperSet, x, b):
    """`backup` and the plan's continuation: the stored slots ``[K, O]`` it goes on with."""
    beta, _, best, saw = _successor_bounds(t, lower, upper, x, b)
    if lower.vectors.shape[0] == 1:
        chosen = lower.vectors[0][best]  # [A, K, O, Y]
    else:
        chosen = jnp.take_along_axis(lower.vectors[t.successor[x]], best[..., None], axis=2)  # [A, K, O, Y]
    g = jnp.einsum("akyo,akoy->aky", t.obs[x], chosen)
    alphas = t.reward[x] + t.discount * back_project(t, x, g)  # [A, Y]
    values = alphas @ b
    a = jnp.argmax(values)
    q_up = t.reward[x] @ b + t.discount * saw.sum(axis=(1, 2))
    return alphas[a], a.astype(jnp.int32), values[a], q_up.max(), best[a].astype(jnp.int32)


# --- growing the sets --------------------------------------------------------------------------


def _slots(count, xs, keep, capacity):
    """Slots for a batch of insertions (in order, per observed state): ``(slot, ok, new_count)``."""
    num_x = count.shape[0]
    onehot = (xs[:, None] == jnp.arange(num_x)) & keep[:, None]  # [T, X]
    rank = jnp.take_along_axis(jnp.cumsum(onehot, axis=0), xs[:, None], axis=1)[:, 0] - 1
    slot = count[xs] + rank
    ok = keep & (slot < capacity)
    return jnp.where(ok, slot, capacity), ok, jnp.minimum(count + onehot.sum(0), capacity).astype(count.dtype)


def insert_lower(lower: LowerSet, xs, vectors, actions, beliefs, keep, successors=None):
    """Append ``vectors [T, Y]`` backed up at ``beliefs [T, Y]`` (where ``keep``) to the sets of ``xs [T]``; ``(set, overflowed)``.

    ``successors [T, K, O]``: each vector's continuation slots (default -1: none)."""
    slot, ok, count = _slots(lower.count, xs, keep, lower.vectors.shape[1])
    put = lambda table, v: table.at[xs, slot].set(v, mode="drop")
    if successors is None:
        successors = jnp.full((xs.shape[0],) + lower.successors.shape[2:], -1, jnp.int32)
    return LowerSet(put(lower.vectors, vectors), put(lower.actions, actions), count, put(lower.beliefs, beliefs),
                    put(lower.successors, successors)), jnp.any(keep & ~ok)


def _point_tables(beliefs, values, corner):
    inv = jnp.where(beliefs > 0, 1.0 / jnp.where(beliefs > 0, beliefs, 1.0), OFF)
    return inv, jnp.minimum(values - (beliefs * corner).sum(-1), 0.0)


def insert_upper(upper: UpperSet, xs, beliefs, values, keep):
    """Append upper points ``(beliefs [T, Y], values [T])`` to the sets of ``xs``; ``(set, overflowed)``."""
    slot, ok, count = _slots(upper.count, xs, keep, upper.beliefs.shape[1])
    inv, excess = _point_tables(beliefs, values, upper.corner[xs])
    return upper._replace(beliefs=upper.beliefs.at[xs, slot].set(beliefs, mode="drop"),
                          values=upper.values.at[xs, slot].set(values, mode="drop"), count=count,
                          inv=upper.inv.at[xs, slot].set(inv, mode="drop"),
                          excess=upper.excess.at[xs, slot].set(excess, mode="drop")), jnp.any(keep & ~ok)


# --- one round: sample trajectories, back them up in reverse ------------------------------------


class _Round(NamedTuple):
    lower: LowerSet
    upper: UpperSet
    lower_bound: jax.Array  # [] at the root
    upper_bound: jax.Array  # []
    overflow: jax.Array  # bool []: some insertion found its set full
    wanted: jax.Array  # int32 [X]: alphas the round tried to add to each state's set
    visited: jax.Array  # int32 []: beliefs backed up


class Root(NamedTuple):
    """Where the solve starts: a first step ("root") whose successors are MOMDP beliefs.

    The bounds at the root are ``max_a reward[a] + discount (sum_s V(x[a, s], b[a, s]) + rest[a])``
    with ``V`` either bound at unnormalised beliefs (so each start carries its weight). A start
    in known observed states is the case ``A0 = 1``, ``reward = 0``, ``discount = 1`` (`plain_root`);
    a flat model whose start spans several observed parts (`coadapt.planning.factoring`) takes the
    first step here, and its successors that span several parts enter as ``rest``.

    Attributes:
      reward: ``[A0]`` expected first reward of each first action.
      x: int32 ``[A0, S]`` observed state of each successor.
      b: ``[A0, S, Y]`` its unnormalised belief (mass its probability; 0 pads).
      rest_lower: ``[A0]`` a lower bound of the successors not in ``b`` (weighted).
      rest_upper: ``[A0]`` an upper bound of them.
      discount: ``[]`` the first step's discount.
    """

    reward: jax.Array
    x: jax.Array
    b: jax.Array
    rest_lower: jax.Array
    rest_upper: jax.Array
    discount: jax.Array


def plain_root(starts, weights, b0, dtype=jnp.float32) -> Root:
    """The `Root` of a start over observed states ``starts [S]`` (``weights [S]``), each with belief ``b0 [Y]``."""
    w = jnp.asarray(weights, dtype)
    zero = jnp.zeros(1, dtype)
    return Root(zero, jnp.asarray(starts, jnp.int32)[None], (w[:, None] * jnp.asarray(b0, dtype))[None], zero, zero,
                jnp.asarray(1.0, dtype))


def _root_bounds(lower, upper, root: Root):
    """At the root: ``(lower, upper, gap [A0, S], q_lower [A0], q_upper [A0])``, each start's gap weighted by its mass."""
    lo = jax.vmap(jax.vmap(lambda x, b: lower_value(lower, x, b)[0]))(root.x, root.b)
    up = jax.vmap(jax.vmap(lambda x, b: upper_value(upper, x, b)))(root.x, root.b)
    q_lo = root.reward + root.discount * (lo.sum(1) + root.rest_lower)
    q_up = root.reward + root.discount * (up.sum(1) + root.rest_upper)
    return q_lo.max(), q_up.max(), up - lo, q_lo, q_up


def _start_choices(root: Root, gap, q_lo, q_up):
    """The starts of trajectories: ``(x [A0, S], b [A0, S, Y] normalised, logits [A0, S], first [2],
    some [A0])``: each first action's successors drawn by weighted gap; the first action after
    the upper bound (row 0) and the lower bound (row 1), among those with a start to sample
    (``some``)."""
    mass = root.b.sum(-1)
    some = (mass > 0).any(-1)  # first actions with a successor to start from (not all spanning parts)
    first = jnp.stack([jnp.argmax(jnp.where(some, q_up, -jnp.inf)), jnp.argmax(jnp.where(some, q_lo, -jnp.inf))])
    logits = jnp.where(mass > 0, jnp.log(jnp.where((gap > 0) & (mass > 0), gap, 1e-38)), -jnp.inf)
    return root.x, root.b / jnp.maximum(mass, 1e-30)[..., None], logits, first, some


def _trajectories(t, lower, upper, key, choices, eps, num: int, depth: int, explore: float = 0.0):
    """``num`` trajectories of ``depth`` steps (restarting at the root): ``x [D, T]``, ``b [D, T, Y]``, ``live [D, T]``.

    Even ones follow the upper bound's greedy action and the weighted excess gap (HSVI); odd
    ones follow the lower bound's greedy action and its own branch probabilities (where the
    excess gap is positive), so the lower policy's reachable beliefs get backed up too."""

    start_x, start_b, start_logits, first, some = choices

    def one(key, follow_lower):
        row = follow_lower.astype(jnp.int32)

        def pick_start(key):  # a first step (its action explored as any other), then a successor
            coin, other, which = jax.random.split(key, 3)
            a = jnp.where(jax.random.uniform(coin) < explore, jax.random.categorical(other, jnp.where(some, 0.0, -jnp.inf)),
                          first[row])
            s = jax.random.categorical(which, start_logits[a])
            return start_x[a, s], start_b[a, s]

        def step(carry, key):
            x, b, t_idx = carry
            key, pick, coin, other = jax.random.split(key, 4)
            beta, lo, _, up = _successor_bounds(t, lower, upper, x, b)
            q_up = t.reward[x] @ b + t.discount * up.sum(axis=(1, 2))
            q_lo = t.reward[x] @ b + t.discount * jnp.where(jnp.isfinite(lo), lo, 0.0).sum(axis=(1, 2))
            a = jnp.where(follow_lower, jnp.argmax(q_lo), jnp.argmax(q_up))
            a = jnp.where(jax.random.uniform(coin) < explore, jax.random.randint(other, (), 0, q_up.shape[0]), a)
            gap = upper_value(upper, x, b) - lower_value(lower, x, b)[0]
            thresh = eps * t.discount ** (-t_idx.astype(b.dtype))
            mass = beta[a].sum(-1)  # [K, O]
            excess = up[a] - lo[a] - mass * thresh / t.discount
            # upper-guided: the weighted excess gap (HSVI); lower-guided: where the lower policy goes, if open
            weight = jnp.where(follow_lower, jnp.where(excess > 0, mass, 0.0), excess)
            weight = jnp.where((mass > 0) & (weight > 0), weight, 0.0).reshape(-1)
            live = ~t.terminal[x] & (gap > thresh)  # worth a backup
            ko = jax.random.categorical(key, jnp.log(jnp.where(weight > 0, weight, 1e-38)))
            k, o = ko // beta.shape[2], ko % beta.shape[2]
            nb = beta[a, k, o] / jnp.maximum(mass[k, o], 1e-30)
            nx = t.successor[x, a, k]
            restart = ~live | (weight.sum() <= 0)  # nothing below worth visiting: start again at the root
            x_new, b_new = pick_start(pick)
            nxt = (jnp.where(restart, x_new, nx), jnp.where(restart, b_new, nb), jnp.where(restart, 0, t_idx + 1))
            return nxt, (x, b, live)

        key, pick = jax.random.split(key)
        x_first, b_first = pick_start(pick)
        _, out = jax.lax.scan(step, (x_first, b_first, jnp.asarray(0)), jax.random.split(key, depth))
        return out

    xs, bs, live = jax.vmap(one, out_axes=1)(jax.random.split(key, num), jnp.arange(num) % 2 == 1)
    return xs, bs, live


def _first_of_duplicates(x, b):
    """bool ``[T]``: the belief is not a repeat of an earlier one of the batch (roots are revisited often)."""
    same = (x[:, None] == x[None, :]) & (jnp.abs(b[:, None, :] - b[None, :, :]).max(-1) <= 1e-7)
    earlier = jnp.tril(same, k=-1)
    return ~earlier.any(axis=1)


def _per_state(xs, keep, num_x: int):
    """int32 ``[X]``: how many of ``keep`` fall in each observed state."""
    return jnp.zeros(num_x, jnp.int32).at[xs].add(keep.astype(jnp.int32))


@partial(jax.jit, static_argnames=("num", "depth", "explore"))
def _round(t: PointTables, lower: LowerSet, upper: UpperSet, key, root: Root, num: int, depth: int,
           explore: float = 0.1) -> _Round:
    lb0, ub0, gaps, q_lo, q_up = _root_bounds(lower, upper, root)
    eps = 0.5 * (ub0 - lb0)
    xs, bs, live = _trajectories(t, lower, upper, key, _start_choices(root, gaps, q_lo, q_up), eps, num, depth, explore)

    def back(carry, inputs):
        lo, up, over, wanted = carry
        x, b, keep = inputs
        alpha, act, lval, uval, plan = jax.vmap(lambda xi, bi: _backup(t, lo, up, xi, bi))(x, b)
        cur_lo = jax.vmap(lambda xi, bi: lower_value(lo, xi, bi)[0])(x, b)
        cur_up = jax.vmap(lambda xi, bi: upper_value(up, xi, bi))(x, b)
        scale = 1e-6 * (1.0 + jnp.abs(cur_lo))
        keep = keep & _first_of_duplicates(x, b)
        add = keep & (lval > cur_lo + scale)
        lo, o1 = insert_lower(lo, x, alpha, act, b, add, plan)
        up, o2 = insert_upper(up, x, b, uval, keep & (uval < cur_up - scale))
        return (lo, up, over | o1 | o2, wanted + _per_state(x, add, wanted.shape[0])), None

    start = (lower, upper, jnp.asarray(False), jnp.zeros(lower.count.shape[0], jnp.int32))
    (lower, upper, over, wanted), _ = jax.lax.scan(back, start, (xs, bs, live), reverse=True)
    lb, ub = _root_bounds(lower, upper, root)[:2]
    return _Round(lower, upper, lb, ub, over, wanted, live.sum().astype(jnp.int32))


# --- capacity: pruning and growing -------------------------------------------------------------


@jax.jit
def _witnessed(lower: LowerSet, upper: UpperSet, root: Root):
    """bool ``[X, N]``: alphas that are best at a stored belief of their state (an alpha's or an
    upper point's), at the root, or at the uniform belief."""
    num_x, n, _ = lower.vectors.shape
    live = jnp.arange(n)[None, :] < lower.count[:, None]
    hit = jnp.zeros((num_x, n), bool)
    for beliefs, count in ((upper.beliefs, upper.count), (lower.beliefs, lower.count)):
        score = jnp.einsum("xmy,xny->xmn", beliefs, lower.vectors)
        best = jnp.argmax(jnp.where(live[:, None, :], score, -jnp.inf), -1)  # [X, M]
        used = jnp.arange(beliefs.shape[1])[None, :] < count[:, None]
        hit = hit.at[jnp.arange(num_x)[:, None], best].max(used)
    starts, b0 = root.x.reshape(-1), root.b.reshape(-1, root.b.shape[-1])
    best = jnp.argmax(jnp.where(live[starts], jnp.einsum("sny,sy->sn", lower.vectors[starts], b0), -jnp.inf), axis=1)
    centre = jnp.argmax(jnp.where(live, lower.vectors.sum(-1), -jnp.inf), axis=1)  # every state keeps one (terminal ones too)
    return hit.at[starts, best].set(True).at[jnp.arange(num_x), centre].set(True) & live


def _compact(keep: np.ndarray, *arrays):
    """Move the kept slots of each row to the front: ``(count, arrays...)``."""
    order = np.argsort(~keep, axis=1, kind="stable")
    out = [np.take_along_axis(a, order.reshape(order.shape + (1,) * (a.ndim - 2)), axis=1) for a in arrays]
    return keep.sum(1).astype(np.int32), out


def _resize(a: np.ndarray, size: int, fill=0.0) -> np.ndarray:
    if a.shape[1] >= size:
        return a[:, :size]
    pad = np.full((a.shape[0], size - a.shape[1]) + a.shape[2:], fill, a.dtype)
    return np.concatenate([a, pad], axis=1)


def _continued(keep: np.ndarray, lower: LowerSet, successor: np.ndarray) -> np.ndarray:
    """``keep [X, N]`` and every vector a kept vector's plan continues with, transitively."""
    keep = keep.copy()
    succ, act = np.asarray(lower.successors), np.asarray(lower.actions)
    frontier = keep
    while frontier.any():
        xs, ns = np.nonzero(frontier)
        slots = succ[xs, ns]  # [F, K, O]
        nx = np.broadcast_to(successor[xs, act[xs, ns]][:, :, None], slots.shape)  # [F, K, O]
        hit = np.zeros_like(keep)
        hit[nx[slots >= 0], slots[slots >= 0]] = True
        frontier = hit & ~keep
        keep |= hit
    return keep


def _renumber(keep: np.ndarray, lower: LowerSet, successor: np.ndarray) -> np.ndarray:
    """The continuation slots ``[X, N, K, O]`` as they will read once the kept vectors move to the front."""
    new = np.cumsum(keep, axis=1) - 1  # [X, N] each kept vector's new slot
    succ, act = np.asarray(lower.successors), np.asarray(lower.actions)
    nx = np.broadcast_to(successor[np.arange(succ.shape[0])[:, None], act][..., None], succ.shape)  # [X, N, K, O]
    return np.where(succ >= 0, new[nx, np.maximum(succ, 0)], -1).astype(np.int32)


def _make_room(lower: LowerSet, upper: UpperSet, root: Root, max_slots: int, max_upper: int, *, successor,
               wanted=None):
    """Prune unwitnessed alphas, and the upper points that lower the bound least once ``max_upper``
    slots are full; double a set's slots when a quarter of them is not free, and the lower
    set's until it has room for the alphas the last round wanted to add (``wanted [X]``: a
    set that fills in the middle of a round drops the rest of the round's improvements).

    An alpha is dropped only when no kept alpha's plan continues with it (``successor
    [X, A, K]``, the MOMDP's next observed states), so the policy that acts by the best
    alpha still achieves at least the lower bound. Dropping upper points keeps the bound
    certified (any subset of valid points gives one); the root's best bound so far is kept
    by the caller."""
    keep = _continued(np.asarray(_witnessed(lower, upper, root)), lower, np.asarray(successor))
    succ = _renumber(keep, lower, np.asarray(successor))
    count, (vec, act, bel, succ) = _compact(keep, np.asarray(lower.vectors), np.asarray(lower.actions),
                                            np.asarray(lower.beliefs), succ)
    n = vec.shape[1]
    need = count + (0 if wanted is None else np.asarray(wanted))
    while (count.max() > 0.75 * n or need.max() > n) and n < max_slots:
        n *= 2
    lower = LowerSet(jnp.asarray(_resize(vec, n)), jnp.asarray(_resize(act, n, 0)), jnp.asarray(count), jnp.asarray(_resize(bel, n)),
                     jnp.asarray(_resize(succ, n, -1)))
    m = upper.beliefs.shape[1]
    count = np.asarray(upper.count)
    if count.max() > 0.75 * m and m < min(max_slots, max_upper):
        m *= 2
        fields = {f: jnp.asarray(_resize(np.asarray(getattr(upper, f)), m)) for f in ("beliefs", "values", "inv", "excess")}
        upper = upper._replace(**fields)
    elif count.max() > 0.75 * m:  # at the cap: keep the half that lowers the bound most (most negative excess)
        excess = np.where(np.arange(m)[None, :] < count[:, None], np.asarray(upper.excess), np.inf)
        rank = np.argsort(np.argsort(excess, axis=1, kind="stable"), axis=1)
        keep = (rank < m // 2) & np.isfinite(excess)
        count, arrays = _compact(keep, *(np.asarray(getattr(upper, f)) for f in ("beliefs", "values", "inv", "excess")))
        for a in arrays[2:]:  # unused slots must read as empty: inv and excess 0
            a[np.arange(m)[None, :] >= count[:, None]] = 0.0
        upper = upper._replace(count=jnp.asarray(count), **{f: jnp.asarray(a) for f, a in
                                                             zip(("beliefs", "values", "inv", "excess"), arrays)})
    return lower, upper


# --- starting sets ------------------------------------------------------------------------------


def _initial_sets(m: MOMDP, t: PointTables, num_slots: int):
    """Lower set from the blind policies (each action for ever, as SARSOP starts); upper set empty over the fast informed bound."""
    num_x, num_a, num_y = m.num_states, m.num_actions, m.num_hidden
    tol = 1e-6 * (1 + float(jnp.abs(m.reward).max()))
    pols = np.repeat(np.arange(num_a)[:, None], num_x, 1)
    q_mdp, vals = known_state_values(t, jnp.asarray(pols, jnp.int32), tol=tol)
    vals = np.asarray(vals)  # [J, X, Y]
    # every blind policy at every state, in slot j: its plan continues with slot j of each successor's set
    n = max(num_slots, 4, 2 * num_a)
    vec = np.zeros((num_x, n, num_y))
    vec[:, :num_a] = np.moveaxis(vals, 0, 1)
    vec[np.asarray(m.terminal)] = 0.0
    act = np.zeros((num_x, n), np.int32)
    act[:, :num_a] = np.arange(num_a)
    bel = np.zeros((num_x, n, num_y))
    bel[:, :num_a] = 1.0 / num_y
    num_k, num_o = t.successor.shape[2], t.obs.shape[-1]
    succ = np.full((num_x, n, num_k, num_o), -1, np.int32)
    succ[:, :num_a] = np.arange(num_a)[None, :, None, None]
    succ[np.asarray(m.terminal)] = -1
    count = np.full(num_x, num_a, np.int32)
    q, _, _ = fast_informed_bound(t, q_mdp, tol=tol)
    corner = q.max(axis=1)
    dtype = t.reward.dtype
    lower = LowerSet(jnp.asarray(vec, dtype), jnp.asarray(act), jnp.asarray(count), jnp.asarray(bel, dtype), jnp.asarray(succ))
    upper = UpperSet(jnp.zeros((num_x, n, num_y), dtype), jnp.zeros((num_x, n), dtype), jnp.zeros(num_x, jnp.int32),
                     jnp.zeros((num_x, n, num_y), dtype), jnp.zeros((num_x, n), dtype), q, corner)
    return lower, upper


# --- the solver -------------------------------------------------------------------------------


class PointResult(NamedTuple):
    """What `point_based` returns (wrapped in a `coadapt.planning.Solution` by `solve`).

    Attributes:
      bounds: the `PointBounds` (sets and history).
      lower_bound: certified lower bound of ``V*`` at the initial belief.
      upper_bound: certified upper bound there.
      seconds: wall time, compilation included.
    """

    bounds: PointBounds
    lower_bound: float
    upper_bound: float
    seconds: float


def estimate(m: MOMDP, trajectories: int = 16, depth: int = 0, slots: int = 128, itemsize: int = 4) -> dict:
    """The work of one round before any is done: ``{"points", "bytes", "flops"}``.

    ``points`` beliefs are backed up per round (``T D``); ``bytes`` is the largest
    intermediate of one batch of backups (the successor sets gathered per point) plus the
    sets; ``flops`` counts multiply-adds of the round (trajectory steps and backups).
    """
    depth = depth or default_depth(float(m.discount))
    x, a, k, o, y = m.num_states, m.num_actions, m.num_branches, m.num_observations, m.num_hidden
    per_point = a * k * o * y * slots * 2 + a * k * y * slots  # scores, sawtooth, gathers
    points = trajectories * depth
    sets = 2 * x * slots * y * itemsize * 2
    return {"points": points, "bytes": int(trajectories * per_point * itemsize + sets), "flops": int(2 * points * per_point)}


def default_depth(discount: float) -> int:
    """Trajectory depth: where ``gamma^D`` falls to 1%, at least 8 and at most 24 (deeper steps
    cost a round as much as shallow ones and matter little; a round is better spent on more of them).

    Measured at discount 0.95, 60 s each: RockSample(7,8) reaches 20.975 at depth 24 against
    20.894 at 40 (15 rounds against 9); Hallway 1.0052 against 1.0067, Hallway2 0.4581 against
    0.4588, Tag -5.826 against -5.844 (all above SARSOP's 60-second bounds either way)."""
    return int(np.clip(np.ceil(np.log(0.01) / np.log(max(discount, 1e-3))), 8, 24))


def point_based(momdp: MOMDP, *, time_limit: float = 60.0, gap_tol: float = 1e-3, max_rounds: int = 100_000,
                trajectories: int = 16, depth: Optional[int] = None, slots: int = 128, max_slots: int = 1 << 14,
                max_upper: int = 256,
                dtype=jnp.float32, seed: int = 0, progress: bool = True, progress_every: float = 2.0,
                start_weights=None, root: Optional[Root] = None) -> PointResult:
    """Solve a MOMDP by point-based value iteration until the gap or the time limit is reached.

    Args:
      momdp: the model.
      time_limit: seconds (compilation included) after which the current bounds are returned.
      gap_tol: stop when ``(upper - lower) / |lower|`` at the initial belief is below this.
      max_rounds: a cap on the rounds.
      trajectories: T, trajectories sampled per round.
      depth: D, steps per trajectory (default `default_depth` of the discount).
      slots: starting slots per observed state of each set (doubled as needed).
      max_slots: the most slots per state a set may grow to.
      max_upper: the most upper points kept per state (then the least useful half is dropped).
      dtype: ``jnp.float32`` or ``jnp.float64`` (runs with x64 enabled).
      seed: the sampling seed.
      progress: print a line with both bounds to stderr every ``progress_every`` seconds.
      start_weights: ``[X]`` a distribution of the start over observed states, each with the
        initial belief (default: all on ``initial_state``); the bounds are its expectation.
      root: a `Root` first step instead (``start_weights`` and the initial state and belief are
        then unused): the bounds are at the root.

    Returns:
      A `PointResult`.

    Example:
      >>> from coadapt.planning.builders import tiger_momdp
      >>> r = point_based(tiger_momdp(discount=0.75), time_limit=10, gap_tol=1e-2, progress=False)
      >>> r.lower_bound <= r.upper_bound, r.upper_bound - r.lower_bound < 0.5
      (True, True)
    """
    if np.dtype(dtype) == np.float64 and not jax.config.jax_enable_x64:
        with jax.enable_x64(True):
            return point_based(momdp, time_limit=time_limit, gap_tol=gap_tol, max_rounds=max_rounds, trajectories=trajectories,
                               depth=depth, slots=slots, max_slots=max_slots, max_upper=max_upper, dtype=dtype, seed=seed,
                               progress=progress,
                               progress_every=progress_every, start_weights=start_weights, root=root)
    start = time.perf_counter()
    cast = lambda a: None if a is None else jnp.asarray(a, dtype)
    m = arrays_only(momdp)._replace(branch_prob=cast(momdp.branch_prob), observation=cast(momdp.observation),
                                    reward=cast(momdp.reward), discount=cast(momdp.discount),
                                    initial_belief=cast(momdp.initial_belief), hidden_transition=cast(momdp.hidden_transition))
    depth = depth or default_depth(float(m.discount))
    t = point_tables(m, dtype)
    lower, upper = _initial_sets(m, t, slots)
    if root is not None:
        root = Root(*(jnp.asarray(v, jnp.int32 if f == "x" else dtype) for f, v in zip(Root._fields, root)))
    elif start_weights is None:
        root = plain_root([int(m.initial_state)], [1.0], m.initial_belief, dtype)
    else:
        w = np.asarray(start_weights, np.float64)
        starts = np.nonzero(w > 0)[0]
        root = plain_root(starts, w[starts] / w[starts].sum(), m.initial_belief, dtype)
    key = jax.random.PRNGKey(seed)
    lo0, up0 = _root_bounds(lower, upper, root)[:2]
    lb, ub = float(lo0), float(up0)
    history, rounds, last_print = [(time.perf_counter() - start, lb, ub)], 0, -math.inf
    durations = [0.0, math.inf]  # the last two rounds' seconds: a round expected to end past the limit is not started
    while rounds < max_rounds and not _closed(lb, ub, gap_tol) and time.perf_counter() - start + min(durations) < time_limit:
        began = time.perf_counter()
        key, sub = jax.random.split(key)
        r = _round(t, lower, upper, sub, root, num=trajectories, depth=depth)
        lower, upper, rounds = r.lower, r.upper, rounds + 1
        # keep the best certified bounds seen (a pruned upper set can read higher at the root than an earlier one)
        lb, ub = max(lb, float(r.lower_bound)), min(ub, float(r.upper_bound))
        now = time.perf_counter() - start
        durations = [durations[1], time.perf_counter() - began]  # one of two may include a compilation
        history.append((now, lb, ub))
        full = max(int(np.asarray(lower.count).max()) / lower.vectors.shape[1], int(np.asarray(upper.count).max()) / upper.beliefs.shape[1])
        if bool(r.overflow) or full > 0.75:
            lower, upper = _make_room(lower, upper, root, max_slots, max_upper, successor=t.successor, wanted=r.wanted)
        if progress and (now - last_print >= progress_every or _closed(lb, ub, gap_tol)):
            last_print = now
            print(f"[coadapt solve/point] round {rounds:5d}  {now:7.1f} s  alphas {int(np.asarray(lower.count).sum()):6d}  "
                  f"upper points {int(np.asarray(upper.count).sum()):6d}  lower {lb:.6g}  upper {ub:.6g}  "
                  f"gap {_gap(lb, ub):.2e}", file=sys.stderr, flush=True)
    bounds = PointBounds(lower, upper, rounds, np.asarray(history))
    return PointResult(bounds, lb, ub, time.perf_counter() - start)


def _gap(lb: float, ub: float) -> float:
    return (ub - lb) / max(abs(lb), 1e-12)


def _closed(lb: float, ub: float, gap_tol: float) -> bool:
    return ub - lb <= gap_tol * max(abs(lb), 1e-12)


# --- the policy ------------------------------------------------------------------------------


def _alpha_act(vectors, actions, count, state, x):
    b = jnp.exp(state.log_belief)
    score = jnp.where(jnp.arange(vectors.shape[1]) < count[x], vectors[x] @ b, -jnp.inf)
    return actions[x, jnp.argmax(score)]


def alpha_policy(solution, momdp: MOMDP):
    """The policy of a ``"point"`` `coadapt.planning.Solution`: the first action of the best alpha vector at the exact belief.

    Its value is at least the solution's lower bound wherever the alphas it meets are the
    ones it was backed up from (pruning can drop some); measure it with
    `coadapt.planning.evaluate_policy`.

    Example:
      >>> from coadapt.planning import solve, tiger_momdp
      >>> m = tiger_momdp(discount=0.75)
      >>> pol = alpha_policy(solve(m, method="point", time_limit=1, progress=False), m)   # even unimproved sets act
      >>> int(pol.act(pol.init(), 0))   # at the uniform belief it listens
      0
    """
    from jax.tree_util import Partial

    from coadapt.planning.policy import _belief_policy, _momdp

    lower = solution.nodes.lower
    return _belief_policy(_momdp(momdp), Partial(_alpha_act, jnp.asarray(lower.vectors), jnp.asarray(lower.actions),
                                                 jnp.asarray(lower.count)))
