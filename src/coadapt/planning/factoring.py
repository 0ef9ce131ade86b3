"""The observed part of a flat POMDP, found from its tables, and the MOMDP it gives.

A flat model (``X = 1``: every state hidden, as ``.pomdp`` files and SARSOP's ``TagAvoid``
write Tag) often hides less than it says: Tag's robot sees its own cell in every observation
but one. Its states fall into **classes** such that, once the class of the state is known,
it stays known: for every class ``c``, action ``a`` and observation ``o``, the states
reachable from ``c`` under ``a`` that can emit ``o`` lie in one class. Then the class is an
observed state ``x`` (the observation reveals the next one), the position in the class is
the hidden value ``y``, and the point-based solver works on ``X`` small belief simplices
instead of one large one, as SARSOP does with a factored model.

`observed_classes` finds the finest such partition: start from single states, merge every
set of targets that one (class, action, observation) can reach, and repeat until nothing
merges (merging is monotone, so the fixpoint is unique). Only the start may span classes
(Tag's robot starts anywhere): `factor_flat` takes that first step itself, as a
`coadapt.planning.point_based.Root` whose successors are class beliefs. A successor that
still spans classes (Tag's "yes" when the robot's cell is unknown) enters the root's bounds
through the flat model's blind policies from below and its fast informed bound from above.

`flat_lower_set` turns the solved classes' alpha vectors back into the flat model's: a
class's alpha is extended to other classes' states by the worst value any plan can have,
``min(0, min R) / (1 - gamma)``, so each is still the value of a plan from below, and the
flat policy that acts by the best alpha achieves the bound.

Letters: S flat states, A actions, O observations, X classes, Y the largest class, K successor
classes per (class, action), N alphas.
"""

from __future__ import annotations

import time
from typing import NamedTuple, Optional

import numpy as np
import scipy.sparse as sp
from scipy.sparse.csgraph import connected_components

from coadapt.planning.formats.joint import hidden_or_identity
from coadapt.planning.momdp import MOMDP


MAX_SHARE = 0.5
"""Factor a flat model only when its largest class holds at most this share of its states
(Hallway's 8 classes hold up to 52 of its 60: solved flat)."""


def observed_classes(m: MOMDP) -> np.ndarray:
    """int ``[S]``: the class of each state of a flat model (the finest partition that its observations keep known).

    Example:
      >>> from coadapt.planning.classic import tag_momdp
      >>> from coadapt.planning.formats.joint import flatten_momdp
      >>> flat = flatten_momdp(tag_momdp())          # 30 robot cells x 29 opponent cells, all hidden
      >>> sizes = np.bincount(observed_classes(flat))
      >>> len(sizes), int(sizes.max()), int((sizes == 1).sum())   # the robot's cell, and whether it sees the opponent
      (87, 28, 58)
    """
    _require_flat(m)
    trans = hidden_or_identity(m)[0, :, 0] > 0  # [A, S, S']
    obs = np.asarray(m.observation)[0] > 0  # [A, S', O]
    num_a, num_s, _ = trans.shape
    moves = [sp.csr_matrix(trans[a].astype(np.int8)) for a in range(num_a)]
    labels = np.arange(num_s)
    while True:
        num_c = labels.max() + 1
        member = sp.csr_matrix((np.ones(num_s, np.int8), (labels, np.arange(num_s))), shape=(num_c, num_s))
        rows = []
        for a in range(num_a):
            reach = (member @ moves[a]).tocsr()  # [C, S']: some state of class c moves there under a
            rows += [reach.multiply(obs[a, :, o][None, :].astype(np.int8)) for o in range(obs.shape[2])]
        links = sp.vstack(rows, format="csr")  # one row per (class, action, observation): its targets
        links.eliminate_zeros()  # csgraph reads a stored zero as an edge
        graph = sp.bmat([[None, links], [links.T, None]], format="csr")
        _, comp = connected_components(graph, directed=False)
        _, new = np.unique(comp[links.shape[0]:], return_inverse=True)
        if new.max() + 1 == num_c:
            return labels
        labels = new


class Factored(NamedTuple):
    """A flat model as a MOMDP over its observed classes (`factor_flat`).

    Attributes:
      momdp: the MOMDP: ``X`` classes, ``Y`` the largest class (smaller ones padded with
        values no belief reaches); its initial state and belief are placeholders, the start
        is ``root``.
      state_class: int ``[S]`` each flat state's class.
      position: int ``[S]`` its hidden value in the class.
      root: the `coadapt.planning.point_based.Root` of the flat start (NumPy arrays).
      floor: the worst value of any plan, ``min(0, min R) / (1 - gamma)``.
    """

    momdp: MOMDP
    state_class: np.ndarray
    position: np.ndarray
    root: tuple
    floor: float


def factor_flat(m: MOMDP, blind_values: np.ndarray, fib: np.ndarray, max_share: float = MAX_SHARE,
                classes: Optional[np.ndarray] = None) -> Optional[Factored]:
    """The flat model ``m`` as a MOMDP over its observed classes, or ``None`` when that does not pay.

    Args:
      m: a flat model (``X = 1``, ``K = 1``).
      blind_values: ``[J, S]`` values of plans of the flat model from below (the blind policies'),
        for successors of the start that span classes.
      fib: ``[A, S]`` the flat model's fast informed bound, their upper bound.
      max_share: factor only when the largest class holds at most this share of the states.
      classes: ``[S]`` the `observed_classes` of ``m``, when known.

    Example:
      >>> from coadapt.planning.classic import tag_momdp
      >>> from coadapt.planning.formats.joint import flatten_momdp
      >>> flat = flatten_momdp(tag_momdp())
      >>> s = flat.num_hidden
      >>> f = factor_flat(flat, np.zeros((1, s)), np.zeros((5, s)))
      >>> f.momdp.num_states, f.momdp.num_hidden, f.momdp.num_branches, f.momdp.num_observations
      (87, 28, 2, 1)
    """
    cls = observed_classes(m) if classes is None else np.asarray(classes)
    num_s = cls.shape[0]
    sizes = np.bincount(cls)
    if not _worth_it(sizes, max_share):
        return None
    num_x, num_y = len(sizes), int(sizes.max())
    order = np.argsort(cls, kind="stable")
    pos = np.empty(num_s, np.int64)
    pos[order] = np.arange(num_s) - np.repeat(np.cumsum(sizes) - sizes, sizes)
    trans = hidden_or_identity(m)[0, :, 0]  # [A, S, S']
    obs = np.asarray(m.observation, np.float64)[0]  # [A, S', O]
    reward = np.asarray(m.reward, np.float64)[0]  # [A, S]
    num_a, num_o = trans.shape[0], obs.shape[2]
    to_class = np.zeros((num_a, num_s, num_x))  # P(class' | s, a)
    for a in range(num_a):
        np.add.at(to_class[a].T, cls, trans[a].T)
    reach = np.zeros((num_x, num_a, num_x), bool)
    np.logical_or.at(reach, (cls[:, None], np.arange(num_a)[None, :]), to_class.transpose(1, 0, 2) > 0)
    num_k = int(reach.sum(-1).max())
    succ = np.zeros((num_x, num_a, num_k), np.int32)
    bp = np.zeros((num_x, num_a, num_k, num_y))
    ht = np.zeros((num_x, num_a, num_k, num_y, num_y))
    ht[..., 0] = 1.0  # rows of padded values and of branches that cannot happen: any distribution
    rew = np.zeros((num_x, num_a, num_y))
    # a class emits few of the observations (Tag's cells: one each): number them per class
    emitted = np.zeros((num_x, num_o), bool)
    np.logical_or.at(emitted, cls, (obs > 0).any(0))
    num_local = int(max(1, emitted.sum(1).max()))
    local = np.zeros((num_x, num_local), np.int64)  # local index -> the file's observation
    for x in range(num_x):
        on = np.nonzero(emitted[x])[0]
        local[x, :len(on)] = on
    o_tab = np.zeros((num_x, num_a, num_y, num_local))
    o_tab[..., 0] = 1.0
    o_tab[cls, :, pos] = np.take_along_axis(obs.transpose(1, 0, 2), local[cls][:, None, :], axis=2)
    o_tab[cls, :, pos] *= (np.arange(num_local)[None, :] < emitted[cls].sum(1)[:, None])[:, None, :]
    rew[cls, :, pos] = reward.T
    members = np.split(order, np.cumsum(sizes)[:-1])  # each class's flat states, by position
    for x, states in enumerate(members):
        for a in range(num_a):
            nxt = np.nonzero(reach[x, a])[0]
            succ[x, a, :len(nxt)] = nxt
            succ[x, a, len(nxt):] = nxt[0]
            for k, c in enumerate(nxt):
                block = trans[a][np.ix_(states, members[c])]
                mass = block.sum(1)
                bp[x, a, k, :len(states)] = mass
                live = mass > 0
                ht[x, a, k, np.nonzero(live)[0]] = 0.0
                ht[x, a, k, np.nonzero(live)[0], :block.shape[1]] = block[live] / mass[live, None]
        bp[x, :, 0, len(states):] = 1.0
    fm = MOMDP(successor=succ, branch_prob=bp, observation=o_tab, reward=rew, terminal=np.zeros(num_x, bool),
               discount=np.asarray(m.discount, np.float64), initial_state=np.asarray(int(cls[np.argmax(m.initial_belief)]), np.int32),
               initial_belief=np.full(num_y, 1.0 / num_y), hidden_transition=ht, action_labels=tuple(m.action_labels))
    root = _root(m, trans, obs, cls, pos, num_y, blind_values, fib)
    floor = min(0.0, float(reward.min())) / (1.0 - float(m.discount))
    return Factored(fm, cls, pos, root, floor)


def _root(m: MOMDP, trans, obs, cls, pos, num_y: int, blind_values, fib):
    """The flat start's first step (``trans [A, S, S']``, ``obs [A, S', O]`` the flat tables):
    ``(reward [A], x [A, O], b [A, O, Y], rest_lower [A], rest_upper [A], discount)``."""
    b0 = np.asarray(m.initial_belief, np.float64)
    num_a, num_o = trans.shape[0], obs.shape[2]
    x = np.zeros((num_a, num_o), np.int32)
    b = np.zeros((num_a, num_o, num_y))
    rest_lo, rest_up = np.zeros(num_a), np.zeros(num_a)
    for a in range(num_a):
        beta = (b0 @ trans[a])[None, :] * obs[a].T  # [O, S']
        for o in range(num_o):
            on = np.nonzero(beta[o] > 0)[0]
            if not len(on):
                continue
            classes = np.unique(cls[on])
            if len(classes) == 1:
                x[a, o] = classes[0]
                b[a, o, pos[on]] = beta[o, on]
            else:  # spans classes: bounded on the flat model
                rest_lo[a] += float((blind_values @ beta[o]).max())
                rest_up[a] += float((fib @ beta[o]).max())
    reward = np.asarray(m.reward, np.float64)[0] @ b0
    return reward, x, b, rest_lo, rest_up, np.asarray(m.discount, np.float64)


def flat_lower_set(f: Factored, vectors, actions, count, extra_vectors, extra_actions):
    """The flat model's alpha vectors ``([N, S], [N])`` from the classes' (``vectors [X, N', Y]``,
    ``actions [X, N']``, ``count [X]``), each extended by ``f.floor`` off its class, then ``extra_vectors [J, S]``.

    Example:
      >>> from coadapt.planning.classic import tag_momdp
      >>> from coadapt.planning.formats.joint import flatten_momdp
      >>> flat = flatten_momdp(tag_momdp())
      >>> f = factor_flat(flat, np.zeros((1, 870)), np.zeros((5, 870)))
      >>> v, a = flat_lower_set(f, np.ones((30, 4, 29)), np.zeros((30, 4), int), np.full(30, 2), np.zeros((1, 870)), [0])
      >>> v.shape, float(v[0, f.state_class == 0].min()), float(v[0, f.state_class == 1].max()) == f.floor
      ((61, 870), 1.0, True)
    """
    vectors, actions, count = np.asarray(vectors), np.asarray(actions), np.asarray(count)
    xs, ns = np.nonzero(np.arange(vectors.shape[1])[None, :] < count[:, None])
    out = np.where(f.state_class[None, :] == xs[:, None], vectors[xs[:, None], ns[:, None], f.position[None, :]], f.floor)
    return (np.concatenate([out, np.asarray(extra_vectors, vectors.dtype)]),
            np.concatenate([actions[xs, ns], np.asarray(extra_actions, actions.dtype)]))


def _worth_it(sizes: np.ndarray, max_share: float) -> bool:
    return len(sizes) > 1 and sizes.max() <= max_share * sizes.sum()


def _require_flat(m: MOMDP) -> None:
    if m.num_states != 1 or m.num_branches != 1:
        raise ValueError(f"coadapt.planning.factoring: needs a flat model (X = 1, K = 1), got X = {m.num_states}, "
                         f"K = {m.num_branches}")


class FlatStart(NamedTuple):
    """What `prepare_flat` finds in a flat model, for `point_based_flat`.

    Attributes:
      model: the flat model.
      factored: its `Factored` form.
      blind: ``[A, S]`` the blind policies' values (each action for ever).
      fib: ``[A, S]`` its fast informed bound.
      tables: its `coadapt.planning.bounds.PointTables` (for the backup at the start).
    """

    model: MOMDP
    factored: Factored
    blind: np.ndarray
    fib: np.ndarray
    tables: tuple


def prepare_flat(m: MOMDP, dtype=None) -> Optional[FlatStart]:
    """The observed classes of a flat model with the bounds its start needs, or ``None`` when it has none worth using.

    Example:
      >>> from coadapt.planning.builders import tiger_momdp
      >>> prepare_flat(tiger_momdp()) is None        # the tiger's side is hidden for good
      True
    """
    import jax.numpy as jnp

    from coadapt.planning.bounds import fast_informed_bound, known_state_values, point_tables
    from coadapt.planning.mdp import arrays_only

    _require_flat(m)
    cls = observed_classes(m)
    if not _worth_it(np.bincount(cls), MAX_SHARE):
        return None
    t = point_tables(arrays_only(m), dtype or jnp.float32)
    tol = 1e-6 * (1 + float(np.abs(np.asarray(m.reward)).max()))
    q_mdp, blind = known_state_values(t, jnp.arange(m.num_actions, dtype=jnp.int32)[:, None], tol=tol)
    fib = np.asarray(fast_informed_bound(t, q_mdp, tol=tol)[0])[0]  # [A, S]
    blind = np.asarray(blind)[:, 0]  # [A, S]: each action for ever
    return FlatStart(m, factor_flat(m, blind, fib, classes=cls), blind, fib, t)


def point_based_flat(flat: FlatStart, **options):
    """Point-based value iteration on a flat model through its observed classes (from `prepare_flat`).

    The bounds are the flat model's at its start, and the returned sets are the flat model's
    (`flat_lower_set`, with the flat backup at the start added), so `coadapt.planning.alpha_policy`
    acts on the flat model as it is. ``options`` go to `coadapt.planning.point_based.point_based`.

    Example:
      >>> from coadapt.planning.classic import tag_momdp
      >>> from coadapt.planning.formats.joint import flatten_momdp
      >>> r = point_based_flat(prepare_flat(flatten_momdp(tag_momdp())), max_rounds=1, progress=False)
      >>> r.bounds.lower.vectors.shape[2], r.lower_bound <= r.upper_bound
      (870, True)
    """
    from coadapt.planning.point_based import LowerSet, PointBounds, PointResult, Root, UpperSet, backup, point_based

    start = time.perf_counter()
    m, f, blind, fib, t = flat
    num_a, num_s = m.num_actions, m.num_hidden
    r = point_based(f.momdp, root=Root(*f.root), **options)
    low = r.bounds.lower
    vectors, actions = flat_lower_set(f, low.vectors, low.actions, low.count, blind, np.arange(num_a))
    empty = np.zeros((1, 1, num_s), vectors.dtype)
    upper = UpperSet(empty, np.zeros((1, 1), vectors.dtype), np.zeros(1, np.int32), empty, np.zeros((1, 1), vectors.dtype),
                     fib[None].astype(vectors.dtype), fib.max(0)[None].astype(vectors.dtype))

    def flat_set(vectors, actions):  # no witnesses or continuations: it is not pruned again
        n = vectors.shape[0]
        return LowerSet(vectors[None], actions[None].astype(np.int32), np.asarray([n], np.int32),
                        np.zeros((1, n, num_s), vectors.dtype), np.full((1, n, 1, m.num_observations), -1, np.int32))

    # the flat model's own backup at its start: its alpha joins the set, so the flat policy's first action is the bound's
    b0 = np.asarray(m.initial_belief, vectors.dtype)
    alpha, action, value, _ = backup(t, flat_set(vectors, actions), upper, 0, b0)
    lower = flat_set(np.concatenate([vectors, np.asarray(alpha)[None]]), np.append(actions, int(action)))
    lb = max(r.lower_bound, float(value))
    ub = min(r.upper_bound, float((fib @ np.asarray(m.initial_belief, np.float64)).max()))
    bounds = PointBounds(lower, upper, r.bounds.rounds, r.bounds.history)
    return PointResult(bounds, lb, ub, time.perf_counter() - start)
