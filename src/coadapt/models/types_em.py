"""Human types as a mixture of Markov chains, fitted by hard EM (thesis Sec. 5.4, Figs. 5-2, 5-3).

Each type ``k`` is a Markov chain over the joint action tokens (`coadapt.models.types_data`):
a start distribution ``start[k]`` and a transition matrix ``transition[k]``, with mixing
weight ``weights[k]``. Every participant has one type, shared by all their sequences.

Hard (classification) EM, the thesis's Fig. 5-2, on per-participant counts:

* **M-step**: from the participants assigned to type ``k``, ``start[k] ∝ counts + smoothing`` and
  each row ``transition[k, u] ∝ counts + smoothing`` (a symmetric Dirichlet pseudo-count,
  default 0.1: the posterior mean under ``Dirichlet(smoothing)``, the mode under
  ``Dirichlet(1 + smoothing)``; ``smoothing = 0`` is the thesis's plain normalised counts, a row
  never seen is then uniform); ``weights[k]`` = the share of participants assigned to ``k``.
* **E-step**: each participant moves to the type maximising
  ``log weights[k] + log p(counts | type k)`` (`type_log_likelihood`: counts times log
  probabilities, never a product of probabilities); on a tie it stays where it is.
* Repeat until no assignment changes (a fixed point), or ``max_iterations``.

With ``mixing_weights=False`` the weights are fixed to ``1/K`` and the E-step is exactly the
thesis's ``argmax_z prod_j theta_z(x^j | x^{j-1})``. Either way no step lowers the
classification log-likelihood plus the log Dirichlet prior, and ties keep the assignment, so
the iteration reaches a fixed point unless a re-seeding interrupts it.

An *empty* type is re-seeded once with the participant worst explained by its own type
(lowest log-likelihood per token, taken from a type with at least two members); a type that
empties again is dropped: it keeps weight 0 (uniform chain), sorts last, and
`EMResult.num_nonempty` reports it.

``refine=True`` (the default; the thesis has no such step) then polishes the fixed point by
single-participant moves (Hartigan's method): the move that most raises the classification
log-likelihood, probabilities refitted, one at a time until none raises it. On small problems
this is what makes the best of the restarts the global optimum over all ``K**P`` assignments
(the tests enumerate them); plain hard EM stalls in a poorer fixed point in about one case
in ten on two barely separated types.

Restarts start from ``init`` (`INITS`): by default ``K`` distinct random participants seed
the types (their counts smoothed by at least 1, since one person's counts are sparse), and
one E-step assigns everyone. The best of ``restarts`` seeded restarts (vmapped, one compiled
program per number of type slots and data shape) is the one with the highest classification
log-likelihood (thesis Eq. 5.2) ``sum_p log weights[z_p] + log p(counts_p | type z_p)``.
Types are then labelled canonically: by decreasing number of participants, ties by the
lowest participant index in the type.

`select_num_types` runs this for ``K = k_min .. k_max`` (one compiled program for them all)
and keeps the ``K`` with the highest ``BIC = log_likelihood - num_parameters / 2 * log(n)``
(thesis Fig. 5-3; higher is better). The parameters counted for ``K'`` non-empty types are
``K' (V - 1)`` start probabilities, ``K' V (V - 1)`` transition probabilities (the thesis
counts only these) and ``K' - 1`` mixing weights (none with ``mixing_weights=False``); ``n`` is,
as in the thesis, the number of demonstrated sequences unless ``sample_size`` is given.

Letters: P participants, K types, V tokens, N restarts.
"""

from __future__ import annotations

import math
import warnings
from functools import partial
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from coadapt.errors import ConvergenceWarning, ImpossibleObservation, InputError

DEFAULT_SMOOTHING = 0.1
"""The Dirichlet pseudo-count added to every start and transition count."""

INITS = ("participants", "random")
"""``participants``: K distinct random participants seed the types (then one E-step);
``random``: a random assignment in which every type has at least one participant."""


class EMResult(NamedTuple):
    """The best hard-EM fit of ``K`` types.

    Attributes:
      assignment: int32 ``[P]`` each participant's type, labelled canonically.
      start: ``[K, V]`` start probabilities of each type.
      transition: ``[K, V, V]`` ``transition[k, u, v] = p(next token v | token u, type k)``.
      weights: ``[K]`` share of participants of each type (``1/K`` with fixed weights).
      log_likelihood: the classification log-likelihood (thesis Eq. 5.2) of this fit.
      iterations: EM iterations of this restart, plus its refining moves.
      converged: whether its EM and its refinement both stopped before ``max_iterations``.
      reseeds: how many times an empty type was re-seeded in this restart.
      restart_log_likelihood: ``[N]`` the classification log-likelihood of every restart.
    """

    assignment: jax.Array
    start: jax.Array
    transition: jax.Array
    weights: jax.Array
    log_likelihood: jax.Array
    iterations: jax.Array
    converged: jax.Array
    reseeds: jax.Array
    restart_log_likelihood: jax.Array

    @property
    def num_types(self) -> int:
        return int(self.start.shape[0])

    @property
    def num_nonempty(self) -> int:
        """Types with at least one participant (the others were dropped)."""
        return int(np.count_nonzero(np.bincount(np.asarray(self.assignment), minlength=self.num_types)))


# --- the shared likelihood ---------------------------------------------------------------


def type_log_likelihood(counts, start, transition) -> jax.Array:
    """``log p(counts_p | type k)`` for every participant and type, in log space.

    ``sum_v start_counts[p, v] log start[k, v] + sum_{u,v} transitions[p, u, v] log transition[k, u, v]``;
    a count on a zero probability gives ``-inf`` (never NaN). Matmuls run at full precision.

    Args:
      counts: `JointCounts` (``start [P, V]``, ``transitions [P, V, V]``).
      start: ``[K, V]`` start probabilities.
      transition: ``[K, V, V]`` transition probabilities.

    Returns:
      ``[P, K]`` log-likelihoods.

    Example:
      >>> from coadapt.models.types_data import count_tokens
      >>> c = count_tokens([[0, 1, 1]], [[True, True, True]], [0], 1, 2)
      >>> start = jnp.array([[0.5, 0.5]])
      >>> transition = jnp.array([[[0.5, 0.5], [0.25, 0.75]]])
      >>> round(float(type_log_likelihood(c, start, transition)[0, 0]), 4)   # log(.5 * .5 * .75)
      -1.674
    """
    cs, ct = _arrays(counts)
    return _log_likelihood(cs, ct, jnp.log(start), jnp.log(transition))


def _log_likelihood(cs, ct, log_start, log_transition):
    stats = jnp.concatenate([cs, ct.reshape(ct.shape[0], -1)], axis=1)  # [P, V + V^2]
    logp = jnp.concatenate([log_start, log_transition.reshape(log_transition.shape[0], -1)], axis=1)
    finite = jnp.isfinite(logp)
    dot = partial(jnp.matmul, precision=jax.lax.Precision.HIGHEST)
    ll = dot(stats, jnp.where(finite, logp, 0.0).T)
    impossible = dot(stats, (~finite).astype(stats.dtype).T) > 0
    return jnp.where(impossible, -jnp.inf, ll)


def m_step(counts, assignment, num_types: int, smoothing: float = DEFAULT_SMOOTHING,
           mixing_weights: bool = True):
    """Per-type probabilities from the assigned participants' counts (Dirichlet-smoothed).

    Args:
      counts: `JointCounts`.
      assignment: int ``[P]`` types in ``0 .. K-1``.
      num_types: K.
      smoothing: pseudo-count added to every count (``>= 0``).
      mixing_weights: weights from the assignment; ``False``: ``1/K``.

    Returns:
      ``(start [K, V], transition [K, V, V], weights [K])``.

    Example:
      >>> from coadapt.models.types_data import count_tokens
      >>> c = count_tokens([[0, 1], [1, 1]], [[True, True], [True, True]], [0, 1], 2, 2)
      >>> start, transition, weights = m_step(c, jnp.array([0, 0]), 2, smoothing=0.0)
      >>> start[0].tolist(), transition[0].tolist(), weights.tolist()
      ([0.5, 0.5], [[0.0, 1.0], [0.0, 1.0]], [1.0, 0.0])
    """
    cs, ct = _arrays(counts)
    return _m_step(cs, ct, jnp.asarray(assignment), num_types, num_types, smoothing, mixing_weights)


def _m_step(cs, ct, z, num_types, capacity, smoothing, mixing_weights):
    """`m_step` for ``capacity`` type slots of which the first ``num_types`` (may be traced) are used."""
    one_hot = jax.nn.one_hot(z, capacity, dtype=cs.dtype)  # [P, C]
    total = partial(jnp.einsum, precision=jax.lax.Precision.HIGHEST)
    start = _normalise(total("pk,pv->kv", one_hot, cs) + smoothing)
    transition = _normalise(total("pk,puv->kuv", one_hot, ct) + smoothing)
    active = jnp.arange(capacity) < num_types
    weights = one_hot.mean(axis=0) if mixing_weights else jnp.where(active, 1.0 / num_types, 0.0).astype(cs.dtype)
    return start, transition, weights


def _normalise(x):
    """Rows summing to one; an all-zero row (no data, no smoothing) becomes uniform."""
    total = x.sum(axis=-1, keepdims=True)
    return jnp.where(total > 0, x / jnp.where(total > 0, total, 1.0), 1.0 / x.shape[-1])


def type_probabilities(counts, result: EMResult) -> jax.Array:
    """``p(type k | counts_p)`` under a fit (thesis Eq. 5.1, normalised): ``[P, K]``.

    Works for participants not in the fit (held-out scoring, a new person's initial belief).

    Raises:
      ImpossibleObservation: a participant has zero probability under every type (possible
        only with ``smoothing = 0``).

    Example:
      >>> from coadapt.models.types_data import count_tokens
      >>> c = count_tokens([[0, 1, 0, 1], [1, 0, 1, 0]], [[True] * 4] * 2, [0, 1], 2, 2)
      >>> fit = hard_em(c, 2, restarts=2)
      >>> np.asarray(type_probabilities(c, fit), dtype=float).round(2).tolist()
      [[0.92, 0.08], [0.08, 0.92]]
    """
    scores = type_log_likelihood(counts, result.start, result.transition) + jnp.log(result.weights)
    impossible = np.flatnonzero(~np.isfinite(np.asarray(scores)).any(axis=1))
    if impossible.size:
        raise ImpossibleObservation(f"participant {impossible[0]} (index) has probability zero under every type; "
                                    "fit with smoothing > 0")
    return jax.nn.softmax(scores, axis=1)


# --- hard EM ------------------------------------------------------------------------------


def hard_em(counts, num_types: int, *, seed=0, restarts: int = 20, smoothing: float = DEFAULT_SMOOTHING,
            max_iterations: int = 100, init: str = "participants", mixing_weights: bool = True,
            refine: bool = True) -> EMResult:
    """The best of ``restarts`` hard-EM runs with ``num_types`` types (see the module docstring).

    Args:
      counts: `JointCounts` of P participants (``P >= num_types``).
      num_types: K.
      seed: an int or a `jax.random` key; the same seed gives the same result.
      restarts: N seeded restarts, run together (vmapped).
      smoothing: Dirichlet pseudo-count (default 0.1; 0: the thesis's plain counts).
      max_iterations: cap on EM iterations per restart (and, separately, on refining moves).
      init: one of `INITS`.
      mixing_weights: estimate the weights (``True``) or fix them to ``1/K`` (thesis Fig. 5-2).
      refine: polish each restart's fixed point by single-participant moves (``False``: the
        thesis's plain hard EM). Its moves count in ``iterations`` and have their own cap.

    Returns:
      `EMResult`; warns `ConvergenceWarning` if the best restart hit ``max_iterations``.

    Raises:
      InputError: bad ``num_types``, ``restarts``, ``smoothing``, ``max_iterations`` or ``init``.

    Example:
      >>> from coadapt.models.types_data import count_tokens
      >>> tokens = [[0, 1, 0, 1, 0, 1], [2, 3, 2, 3, 2, 3], [1, 0, 1, 0, 1, 0], [3, 2, 3, 2, 3, 2]]
      >>> c = count_tokens(tokens, [[True] * 6] * 4, [0, 1, 2, 3], 4, 4)
      >>> fit = hard_em(c, 2, seed=0, restarts=4)
      >>> fit.assignment.tolist(), bool(fit.converged), fit.weights.tolist()
      ([0, 1, 0, 1], True, [0.5, 0.5])
    """
    _check(counts, num_types, restarts, smoothing, max_iterations, init)
    return _fit(counts, num_types, num_types, seed, restarts, smoothing, max_iterations, init, mixing_weights,
                refine)


def _fit(counts, num_types, capacity, seed, restarts, smoothing, max_iterations, init, mixing_weights, refine):
    """`hard_em` in ``capacity`` type slots (one compiled program serves every ``K <= capacity``)."""
    cs, ct = _arrays(counts)
    keys = jax.random.split(_key(seed), restarts)
    result = _hard_em(cs, ct, keys, jnp.asarray(num_types), jnp.asarray(smoothing, cs.dtype),
                      jnp.asarray(max_iterations), capacity=capacity, init=init, mixing_weights=mixing_weights,
                      refine=refine)
    result = result._replace(start=result.start[:num_types], transition=result.transition[:num_types],
                             weights=result.weights[:num_types])
    if not bool(result.converged):
        warnings.warn(f"hard EM with {num_types} types reached no fixed point in {max_iterations} iterations "
                      "(the best restart; EM or refinement); raise max_iterations", ConvergenceWarning, stacklevel=3)
    return result


@partial(jax.jit, static_argnames=("capacity", "init", "mixing_weights", "refine"))
def _hard_em(cs, ct, keys, num_types, smoothing, max_iterations, *, capacity, init, mixing_weights, refine):
    m_step_ = partial(_m_step, cs, ct, num_types=num_types, capacity=capacity, smoothing=smoothing,
                      mixing_weights=mixing_weights)

    def one(key):
        z0 = _initial(cs, ct, key, num_types, capacity, init, smoothing)
        z, iterations, changed, reseeds = _iterate(cs, ct, z0, m_step_, num_types, capacity, max_iterations)
        if refine:
            z, moves, moving = _refine(cs, ct, z, num_types, capacity, smoothing, mixing_weights, max_iterations)
            iterations, changed = iterations + moves, changed | moving
        return z, iterations, ~changed, reseeds, _classification(cs, ct, z, *m_step_(z))

    z, iterations, converged, reseeds, ll = jax.vmap(one)(keys)
    best = jnp.argmax(ll)
    zb = _canonical(z[best], capacity)
    start, transition, weights = m_step_(zb)
    return EMResult(assignment=zb, start=start, transition=transition, weights=weights,
                    log_likelihood=_classification(cs, ct, zb, start, transition, weights),
                    iterations=iterations[best], converged=converged[best], reseeds=reseeds[best],
                    restart_log_likelihood=ll)


def _iterate(cs, ct, z0, m_step_, num_types, capacity, max_iterations):
    """E- and M-steps from ``z0`` until no participant moves (or the cap)."""
    active = jnp.arange(capacity) < num_types

    def step(state):
        z, reseeded, iterations, _, reseeds = state
        start, transition, weights = m_step_(z)
        ll = _log_likelihood(cs, ct, jnp.log(start), jnp.log(transition))
        new = _e_step(z, ll + jnp.log(weights))
        new, reseeded, did = _reseed(new, ll, cs, ct, reseeded, active)
        return new, reseeded, iterations + 1, jnp.any(new != z), reseeds + did

    def going(state):
        return state[3] & (state[2] < max_iterations)

    state = (z0, jnp.zeros(capacity, bool), jnp.asarray(0), jnp.asarray(True), jnp.asarray(0))
    z, _, iterations, changed, reseeds = jax.lax.while_loop(going, step, state)
    return z, iterations, changed, reseeds


def _refine(cs, ct, z, num_types, capacity, smoothing, mixing_weights, max_iterations):
    """Single-participant moves that raise the classification log-likelihood, best first, until none does.

    With each type's probabilities its M-step estimate, the likelihood is ``sum_k f(N_k)`` (plus
    the weights' ``n_k log(n_k / P)``) of the types' summed counts ``N_k``, so the gain of moving
    one participant is exact and cheap (Hartigan's method). Returns ``(z, moves, capped)``.
    """
    stats = jnp.concatenate([cs, ct.reshape(ct.shape[0], -1)], axis=1)  # [P, D]
    one_hot = jax.nn.one_hot(z, capacity, dtype=cs.dtype)
    totals = jnp.einsum("pk,pd->kd", one_hot, stats, precision=jax.lax.Precision.HIGHEST)  # [C, D]
    fit = partial(_type_fit, num_tokens=cs.shape[1], smoothing=smoothing)
    share = (lambda n: jax.scipy.special.xlogy(n, n / z.shape[0])) if mixing_weights else jnp.zeros_like
    active = jnp.arange(capacity) < num_types
    tolerance = 64 * jnp.finfo(cs.dtype).eps

    def step(state):
        z, totals, members, moves, _ = state
        now = fit(totals) + share(members)  # [C]
        leave = fit(totals[z] - stats) + share(members[z] - 1.0) - now[z]  # [P]
        join = jax.lax.map(lambda t: fit(t[0] + stats) + share(t[1] + 1.0), (totals, members)).T - now  # [P, C]
        gain = leave[:, None] + join
        allowed = active[None] & (members[z] >= 2)[:, None] & (jnp.arange(capacity)[None] != z[:, None])
        gain = jnp.where(allowed, gain, -jnp.inf)
        p, k = jnp.unravel_index(jnp.argmax(gain), gain.shape)
        scale = jnp.abs(now[z[p]]) + jnp.abs(now[k]) + 1.0
        move = gain[p, k] > tolerance * scale
        delta = jnp.where(move, stats[p], 0.0)
        totals = totals.at[z[p]].add(-delta).at[k].add(delta)
        step_ = move.astype(members.dtype)
        members = members.at[z[p]].add(-step_).at[k].add(step_)
        z = jnp.where(move, z.at[p].set(k.astype(z.dtype)), z)
        return z, totals, members, moves + move.astype(moves.dtype), move

    def going(state):
        return state[4] & (state[3] < max_iterations)

    state = (z, totals, one_hot.sum(axis=0), jnp.asarray(0), jnp.asarray(True))
    z, _, _, moves, moving = jax.lax.while_loop(going, step, state)
    return z, moves, moving


def _type_fit(totals, num_tokens, smoothing):
    """``sum counts * log(M-step probabilities)`` of summed counts ``[..., V + V^2]``.

    With ``p = (n + a) / (row + V a)`` that is ``sum n log(n + a) - sum_rows row log(row + V a)``.
    """
    start, pairs = totals[..., :num_tokens], totals[..., num_tokens:]
    rows = jnp.concatenate([start.sum(-1, keepdims=True),
                            pairs.reshape(*pairs.shape[:-1], num_tokens, num_tokens).sum(-1)], axis=-1)
    xlogy = jax.scipy.special.xlogy
    return xlogy(totals, totals + smoothing).sum(-1) - xlogy(rows, rows + num_tokens * smoothing).sum(-1)


def _e_step(z, scores):
    """Each participant to its best-scoring type; ties keep the current type."""
    current = jnp.take_along_axis(scores, z[:, None], axis=1)[:, 0]
    return jnp.where(current >= scores.max(axis=1), z, jnp.argmax(scores, axis=1)).astype(z.dtype)


def _reseed(z, ll, cs, ct, reseeded, active):
    """Give the first empty, never re-seeded type the worst-explained movable participant."""
    members = jnp.bincount(z, length=active.shape[0])
    empty = (members == 0) & ~reseeded & active
    movable = members[z] >= 2
    tokens = cs.sum(axis=1) + ct.sum(axis=(1, 2))
    per_token = jnp.take_along_axis(ll, z[:, None], axis=1)[:, 0] / jnp.maximum(tokens, 1.0)
    worst = jnp.argmin(jnp.where(movable, per_token, jnp.inf))
    target = jnp.argmax(empty)
    did = empty.any() & movable.any()
    z = jnp.where(did, z.at[worst].set(target.astype(z.dtype)), z)
    return z, reseeded.at[target].set(reseeded[target] | did), did.astype(jnp.int32)


def _initial(cs, ct, key, num_types, capacity, init, smoothing):
    """A first assignment in which each of the ``num_types`` types has at least one participant."""
    num_participants = cs.shape[0]
    first, rest = jax.random.split(key)
    chosen = jax.lax.top_k(jax.random.uniform(first, (num_participants,)), capacity)[1]  # distinct
    labels = jnp.arange(capacity, dtype=jnp.int32)
    if init == "random":
        z = jax.random.randint(rest, (num_participants,), 0, num_types, dtype=jnp.int32)
    else:
        start = _normalise(cs[chosen] + jnp.maximum(smoothing, 1.0))
        transition = _normalise(ct[chosen] + jnp.maximum(smoothing, 1.0))
        ll = _log_likelihood(cs, ct, jnp.log(start), jnp.log(transition))
        z = jnp.argmax(jnp.where(labels < num_types, ll, -jnp.inf), axis=1).astype(jnp.int32)
    return z.at[chosen].set(jnp.where(labels < num_types, labels, z[chosen]))


def _classification(cs, ct, z, start, transition, weights):
    """Thesis Eq. 5.2: ``sum_p log weights[z_p] + log p(counts_p | type z_p)``."""
    ll = _log_likelihood(cs, ct, jnp.log(start), jnp.log(transition)) + jnp.log(weights)
    return jnp.take_along_axis(ll, z[:, None], axis=1).sum()


def _canonical(z, num_types):
    """Relabel types by decreasing size, ties by the lowest participant index; empty types last."""
    index = jnp.arange(z.shape[0])
    members = jnp.bincount(z, length=num_types)
    lowest = jax.ops.segment_min(index, z, num_segments=num_types)
    lowest = jnp.where(members > 0, lowest, z.shape[0] + jnp.arange(num_types))
    order = jnp.lexsort((lowest, -members))
    rank = jnp.zeros(num_types, jnp.int32).at[order].set(jnp.arange(num_types, dtype=jnp.int32))
    return rank[z]


# --- the number of types ------------------------------------------------------------------


def num_parameters(num_types: int, num_tokens: int, mixing_weights: bool = True) -> int:
    """Free parameters of ``K`` types over ``V`` tokens: ``K (V-1) + K V (V-1) + (K-1)``.

    Start probabilities, transition probabilities and (with ``mixing_weights``) the weights.

    Example:
      >>> num_parameters(2, 8), num_parameters(2, 8, mixing_weights=False)
      (127, 126)
    """
    weights = num_types - 1 if mixing_weights else 0
    return num_types * (num_tokens - 1) * (1 + num_tokens) + weights


def bic(counts, result: EMResult, *, sample_size=None, mixing_weights: bool = True) -> float:
    """``log_likelihood - num_parameters(K') / 2 * log(n)`` for ``K'`` non-empty types (higher is better).

    ``n`` is ``sample_size``, by default the number of demonstrated sequences (thesis Fig. 5-3).
    """
    n = float(np.sum(counts.sequences)) if sample_size is None else float(sample_size)
    if n <= 0:
        raise InputError("BIC needs a positive sample size (no sequences in the counts)")
    k = num_parameters(result.num_nonempty, counts.num_tokens, mixing_weights)
    return float(result.log_likelihood) - 0.5 * k * math.log(n)


def select_num_types(counts, k_max: int = 6, *, k_min: int = 1, seed=0, restarts: int = 20,
                     smoothing: float = DEFAULT_SMOOTHING, max_iterations: int = 100, init: str = "participants",
                     mixing_weights: bool = True, refine: bool = True, sample_size=None) -> tuple[EMResult, dict]:
    """Choose the number of types by BIC over ``K = k_min .. min(k_max, P)`` (thesis Fig. 5-3).

    Each ``K`` gets `hard_em` with ``restarts`` restarts and its own key (folded from ``seed``).
    Ties in BIC go to the smaller ``K``.

    Returns:
      ``(fit, criterion)``: the `EMResult` of the chosen ``K`` and ``{K: BIC}`` for every ``K`` tried.

    Raises:
      InputError: ``k_min < 1``, ``k_min > k_max`` or ``k_min > P``.

    Example:
      >>> from coadapt.models.types_data import count_tokens
      >>> tokens = [[0, 1, 2, 3] * 3, [0, 3, 2, 1] * 3] * 4   # two cycles, four people each
      >>> c = count_tokens(tokens, [[True] * 12] * 8, range(8), 8, 4)
      >>> fit, criterion = select_num_types(c, k_max=3, restarts=4)
      >>> fit.num_types, fit.assignment.tolist(), sorted(criterion)
      (2, [0, 1, 0, 1, 0, 1, 0, 1], [1, 2, 3])
    """
    if not 1 <= k_min <= k_max or k_min > counts.num_participants:
        raise InputError(f"need 1 <= k_min <= k_max and k_min <= {counts.num_participants} participants "
                         f"(got k_min={k_min}, k_max={k_max})")
    k_top = min(k_max, counts.num_participants)
    _check(counts, k_top, restarts, smoothing, max_iterations, init)
    key = _key(seed)
    fits, criterion = {}, {}
    for k in range(k_min, k_top + 1):
        fits[k] = _fit(counts, k, k_top, jax.random.fold_in(key, k), restarts, smoothing, max_iterations, init,
                       mixing_weights, refine)
        criterion[k] = bic(counts, fits[k], sample_size=sample_size, mixing_weights=mixing_weights)
    best = max(criterion, key=lambda k: (criterion[k], -k))
    return fits[best], criterion


# --- helpers ------------------------------------------------------------------------------


def _arrays(counts):
    return jnp.asarray(counts.start), jnp.asarray(counts.transitions)


def _key(seed):
    if isinstance(seed, (int, np.integer)):
        return jax.random.PRNGKey(int(seed))
    return jnp.asarray(seed)


def _check(counts, num_types, restarts, smoothing, max_iterations, init):
    num_participants = counts.num_participants
    if not 1 <= num_types <= num_participants:
        raise InputError(f"num_types must be in 1..{num_participants} (the participants), got {num_types}")
    if restarts < 1 or max_iterations < 1:
        raise InputError(f"restarts and max_iterations must be >= 1, got {restarts} and {max_iterations}")
    if not smoothing >= 0:
        raise InputError(f"smoothing must be >= 0, got {smoothing}")
    if init not in INITS:
        raise InputError(f"init must be one of {', '.join(INITS)}, got {init!r}")
