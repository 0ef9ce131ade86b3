"""Human types as a Bayesian mixture of first-order Markov chains (thesis Sec. 5.4, Bayesian).

The generative model behind `coadapt.models.types_em`'s hard EM, with priors and every
participant's type integrated out exactly (building blocks; not registered yet):

* ``weights ~ Dirichlet(weight_concentration * 1_K)``;
* for each type ``k``: ``start[k] ~ Dirichlet(concentration * 1_V)`` and, for each token ``u``,
  ``transition[k, u] ~ Dirichlet(concentration * 1_V)``;
* participant ``i`` has one type ``z_i ~ Categorical(weights)`` shared by all their sequences,
  and their counts (`coadapt.models.types_data.JointCounts`) follow type ``z_i``'s chain.

``z_i`` is marginalised by hand, ``log p(counts_i | theta) = logsumexp_k(log w_k + log
p(counts_i | type k))`` (no enumeration, no funsor), with the per-type likelihood the one
`coadapt.models.types_em.type_log_likelihood` defines. This per-participant value is also the
registry's log-likelihood contract (`participant_log_likelihood`): participant-level latent
variables (the type) integrated out given the population draw.

Label switching: the posterior is invariant to permuting the ``K`` types, so chains (and even
draws within one chain) may label them differently. `relabel` permutes the types of every
draw to best match a reference (see its docstring); summaries that depend on labels
(``weights``, a type's chain, `type_probabilities`) should be read after it.

Initialisation: started at random, a NUTS chain is often trapped in the *empty-type* mode
(one type explains everyone, ``weights ~ (0.95, 0.05)``, the other type's chain sitting in
its prior; on the tests' 18-participant data 3 of 6 seeds put a chain there, its potential
energy ~160 nats above the right mode's). Moving a participant to the empty type needs its
whole chain to fit them first, so the chain never leaves. `initial_params` starts every chain
from the hard-EM split moved on by collapsed Gibbs sampling (`gibbs_assignments`), at
parameters drawn given the split it reached; pass it as ``MCMC.run(init_params=...)``.

Letters: C chains, D draws, P participants, K types, V tokens.
"""

from __future__ import annotations

import itertools
from functools import partial

import jax
import jax.numpy as jnp
import numpy as np
import numpyro
import numpyro.distributions as dist

from coadapt.errors import InputError
from coadapt.models.types_data import JointCounts
from coadapt.models.types_em import hard_em, type_log_likelihood

SITES = ("weights", "start", "transition")
"""The sites of `mixture_model`; in draws each has the draw axis first, then the type axis."""

MAX_EXACT_TYPES = 4
"""`relabel` searches all ``K!`` permutations up to this ``K``, greedily above it."""


# --- the numpyro model --------------------------------------------------------------------


def mixture_model(counts: JointCounts, *, num_types: int | None = None, active=None, concentration: float = 1.0,
                  weight_concentration: float = 1.0) -> None:
    """A numpyro model of ``counts`` as a mixture of ``num_types`` Markov chains.

    Sites: ``weights [K]`` (none when ``K = 1``), ``start [K, V]`` (plate ``"type"``),
    ``transition [K, V, V]`` (plates ``"transition_type"`` and ``"token"``), and the factor
    ``"obs"``: the sum over participants of the log-likelihood with each participant's type
    summed out.

    *Type slots*: with ``active`` (bool ``[C]``, the first ``K`` true) the sites have ``C``
    slots and only the active ones explain the data: the mixing weights are the active
    entries of the ``C``-vector ``weights`` renormalised, which by the Dirichlet's
    aggregation property are ``Dirichlet(weight_concentration * 1_K)``, the prior of an
    unpadded fit; inactive slots are sampled from their prior and are independent of
    everything else. Fits of every ``K <= C`` then share one compiled sampler (model
    selection over K); `active_draws` cuts the draws back to ``K`` types.

    Args:
      counts: `JointCounts` (``P`` participants, ``V`` tokens).
      num_types: K (without ``active``).
      active: optional bool ``[C]`` active slots (instead of ``num_types``).
      concentration: the symmetric Dirichlet concentration of every start distribution and
        every transition row.
      weight_concentration: the symmetric Dirichlet concentration of the mixing weights.

    Example:
      >>> from numpyro.infer import MCMC, NUTS
      >>> from coadapt.models.types_data import count_tokens
      >>> c = count_tokens([[0, 1, 0, 1], [1, 1, 1, 1]], [[True] * 4] * 2, [0, 1], 2, 2)
      >>> mcmc = MCMC(NUTS(mixture_model), num_warmup=20, num_samples=10, progress_bar=False)
      >>> mcmc.run(jax.random.PRNGKey(0), c, num_types=2)
      >>> {k: v.shape for k, v in sorted(mcmc.get_samples().items())}
      {'start': (10, 2, 2), 'transition': (10, 2, 2, 2), 'weights': (10, 2)}
    """
    if (num_types is None) == (active is None):
        raise InputError("mixture_model: give num_types or active, not both")
    active = jnp.ones((int(num_types),), bool) if active is None else jnp.asarray(active, bool)
    slots = active.shape[0]
    num_tokens = counts.num_tokens
    if slots == 1:  # nothing to sample (a zero-dimensional simplex breaks numpyro's autoguides), no site
        weights = jnp.ones((1,))
    else:
        weights = numpyro.sample("weights", dist.Dirichlet(jnp.full((slots,), float(weight_concentration))))
    with numpyro.plate("type", slots, dim=-1):
        start = numpyro.sample("start", dist.Dirichlet(jnp.full((num_tokens,), float(concentration))))
    # a plate of its own name: one name at two dims is refused by numpyro's autoguides
    with numpyro.plate("transition_type", slots, dim=-2), numpyro.plate("token", num_tokens, dim=-1):
        transition = numpyro.sample("transition", dist.Dirichlet(jnp.full((num_tokens,), float(concentration))))
    cs, ct = jnp.asarray(counts.start), jnp.asarray(counts.transitions)
    kept = jnp.where(active, weights, 0.0)
    scores = _scores(cs, ct, kept / jnp.sum(kept), start, transition)
    numpyro.factor("obs", jnp.sum(jax.nn.logsumexp(jnp.where(active, scores, -jnp.inf), axis=-1)))


def active_draws(draws: dict, num_types: int) -> dict:
    """Draws of a model with type slots cut back to the first ``num_types`` (the active ones).

    ``weights`` is renormalised over the kept slots (see `mixture_model`); a draw without
    ``weights`` (one slot) gets weight 1.

    Example:
      >>> d = {"weights": jnp.array([[0.2, 0.6, 0.2]]), "start": jnp.ones((1, 3, 2)) / 2,
      ...      "transition": jnp.ones((1, 3, 2, 2)) / 2}
      >>> np.asarray(active_draws(d, 2)["weights"], dtype=float).round(2).tolist(), active_draws(d, 2)["start"].shape
      ([[0.25, 0.75]], (1, 2, 2))
    """
    out = dict(draws)
    num = np.shape(draws["start"])[0]
    w = jnp.asarray(draws["weights"])[:, :num_types] if "weights" in draws else jnp.ones((num, 1))
    out["weights"] = w / jnp.sum(w, axis=1, keepdims=True)
    out["start"] = jnp.asarray(draws["start"])[:, :num_types]
    out["transition"] = jnp.asarray(draws["transition"])[:, :num_types]
    return out


def initial_params(counts: JointCounts, num_types: int, num_chains: int, *, seed=0, restarts: int = 20,
                   jitter: float = 0.1, slots: int | None = None, sweeps: int = 100, concentration: float = 1.0,
                   weight_concentration: float = 1.0) -> dict:
    """Unconstrained starting points of `mixture_model` for ``num_chains`` chains, from hard EM and Gibbs.

    One `coadapt.models.types_em.hard_em` fit (``restarts`` restarts) gives an assignment of
    the participants. From it, each chain runs ``sweeps`` sweeps of collapsed Gibbs sampling
    (`gibbs_assignments`) and starts at parameters drawn from their conjugate posterior given
    the assignment it ended at (weights, starts and transition rows are Dirichlet given the
    types). So a chain starts at a draw of the posterior's split of the participants, not at
    EM's: EM's best split is not always the posterior's, and NUTS seldom moves a participant
    between types once it has started (see the module docstring). Chains that end in
    different splits make R-hat flag the fit. The types are permuted at random per chain.

    With ``sweeps=0``, each chain starts at the EM parameters instead, every probability
    vector ``p`` mixed to ``(1 - jitter) p + jitter q`` with ``q`` a flat-Dirichlet draw (so
    every start is strictly inside the simplex, empty EM types included, and chains start apart).

    Args:
      counts: `JointCounts`.
      num_types: K.
      num_chains: C.
      seed: an int seed (for the EM fit, Gibbs and the draws).
      restarts: hard-EM restarts.
      jitter: in ``(0, 1]``; the weight of the random draw with ``sweeps=0``, and the mass
        the inactive ``slots`` get in ``weights``.
      slots: the model's type slots (default ``K``; see `mixture_model`): the inactive ones
        start at flat-Dirichlet draws.
      sweeps: collapsed Gibbs sweeps per chain (0: EM's parameters, jittered).
      concentration, weight_concentration: the model's Dirichlet concentrations.

    Returns:
      ``weights [C, K-1]``, ``start [C, K, V-1]``, ``transition [C, K, V, V-1]``: the sites in
      numpyro's unconstrained (stick-breaking) space (no ``weights`` when ``K = 1``), for ``MCMC.run(key, ..., init_params=...)``
      with ``num_chains=C`` (one chain: pass ``{k: v[0] ...}``).

    Example:
      >>> from coadapt.models.types_data import count_tokens
      >>> c = count_tokens([[0, 1, 0, 1], [1, 1, 1, 1]], [[True] * 4] * 2, [0, 1], 2, 2)
      >>> {k: v.shape for k, v in sorted(initial_params(c, 2, 3).items())}
      {'start': (3, 2, 1), 'transition': (3, 2, 2, 1), 'weights': (3, 1)}
    """
    if not 0 < jitter <= 1:
        raise InputError(f"jitter must be in (0, 1], got {jitter}")
    if num_chains < 1:
        raise InputError(f"num_chains must be >= 1, got {num_chains}")
    if sweeps < 0:
        raise InputError(f"sweeps must be >= 0, got {sweeps}")
    slots = num_types if slots is None else int(slots)
    if slots < num_types:
        raise InputError(f"slots={slots} is fewer than num_types={num_types}")
    fit = hard_em(counts, num_types, seed=seed, restarts=restarts)
    rng = np.random.default_rng(seed)
    if sweeps:
        z0 = np.broadcast_to(np.asarray(fit.assignment, np.int32), (num_chains, counts.num_participants))
        splits = gibbs_assignments(counts, num_types, z0, int(rng.integers(2**31)), sweeps=sweeps,
                                   concentration=concentration, weight_concentration=weight_concentration)
    chains = {k: [] for k in SITES}
    for c in range(num_chains):
        order = rng.permutation(num_types)
        if sweeps:
            onehot = (splits[c][:, None] == np.arange(num_types)).astype(np.float64)  # [P, K]
            start_counts = onehot.T @ np.asarray(counts.start, np.float64)  # [K, V]
            transition_counts = np.einsum("pk,puv->kuv", onehot, np.asarray(counts.transitions, np.float64))
            centre = {"weights": _dirichlet_rows(rng, weight_concentration + onehot.sum(0)),
                      "start": _dirichlet_rows(rng, concentration + start_counts),
                      "transition": _dirichlet_rows(rng, concentration + transition_counts)}
        else:
            centre = {"weights": np.asarray(fit.weights, np.float64), "start": np.asarray(fit.start, np.float64),
                      "transition": np.asarray(fit.transition, np.float64)}
        for name in SITES:
            p = centre[name][order]
            if not sweeps:
                q = rng.dirichlet(np.ones(p.shape[-1]), p.shape[:-1])
                p = (1 - jitter) * p + jitter * q
            p = p / p.sum(axis=-1, keepdims=True)
            if slots > num_types and name == "weights":
                p = np.concatenate([(1 - jitter) * p, jitter * rng.dirichlet(np.ones(slots - num_types))])
            elif slots > num_types:
                p = np.concatenate([p, rng.dirichlet(np.ones(p.shape[-1]), (slots - num_types,) + p.shape[1:-1])])
            chains[name].append(p)
    to_unconstrained = dist.biject_to(dist.constraints.simplex).inv
    if slots == 1:
        del chains["weights"]  # not a sampled site with one type
    return {k: to_unconstrained(jnp.asarray(np.stack(v), jnp.result_type(float))) for k, v in chains.items()}


def _dirichlet_rows(rng, alpha):
    """One Dirichlet draw per row of ``alpha [..., V]``, by normalised Gamma draws (kept off zero)."""
    g = np.maximum(rng.standard_gamma(alpha), np.finfo(np.float64).tiny)
    return g / g.sum(-1, keepdims=True)


# --- per-draw quantities ------------------------------------------------------------------


def participant_log_likelihood(counts: JointCounts, draws: dict) -> jax.Array:
    """``log sum_k w_k p(counts_i | type k)`` for every draw and participant: ``[D, P]``.

    The registry's contract: participant ``i``'s data given population draw ``d``, with
    their type integrated out against ``weights``.

    Args:
      counts: `JointCounts`.
      draws: ``weights [D, K]``, ``start [D, K, V]``, ``transition [D, K, V, V]``.

    Returns:
      ``[D, P]`` log-likelihoods.

    Example:
      >>> from coadapt.models.types_data import count_tokens
      >>> c = count_tokens([[0, 1]], [[True, True]], [0], 1, 2)
      >>> draws = {"weights": jnp.array([[0.5, 0.5]]), "start": jnp.full((1, 2, 2), 0.5),
      ...          "transition": jnp.array([[[[0.5, 0.5]] * 2, [[0.1, 0.9]] * 2]])}
      >>> round(float(participant_log_likelihood(c, draws)[0, 0]), 4)   # log(.5 * (.5 * .5 + .5 * .9))
      -1.0498
    """
    w, s, t = _draws(draws, counts)
    return _per_draw_marginal(jnp.asarray(counts.start), jnp.asarray(counts.transitions), w, s, t)


def type_probabilities(counts: JointCounts, draws: dict) -> jax.Array:
    """``p(type k | counts_i, draw d)`` for every draw, participant and type: ``[D, P, K]``.

    Each ``[d, i]`` row sums to 1 (``softmax_k(log w_k + log p(counts_i | type k))``).

    Example:
      >>> from coadapt.models.types_data import count_tokens
      >>> c = count_tokens([[0, 1]], [[True, True]], [0], 1, 2)
      >>> draws = {"weights": jnp.array([[0.5, 0.5]]), "start": jnp.full((1, 2, 2), 0.5),
      ...          "transition": jnp.array([[[[0.5, 0.5]] * 2, [[0.1, 0.9]] * 2]])}
      >>> np.asarray(type_probabilities(c, draws)[0, 0], dtype=float).round(4).tolist()   # .5 : .9
      [0.3571, 0.6429]
    """
    w, s, t = _draws(draws, counts)
    return _per_draw_probabilities(jnp.asarray(counts.start), jnp.asarray(counts.transitions), w, s, t)


def new_user_types(counts: JointCounts, draws: dict) -> tuple[jax.Array, jax.Array]:
    """A new user's type posterior from their demonstrations, integrated over the fitted parameters.

    Thesis Eq. 5.1 gives ``p(type k | demonstrations)`` at point estimates. With draws
    ``theta_d ~ p(theta | training data)``, the new user's data also inform the parameters,
    so the posterior is ``p(k | y, D) = sum_d w_k^d p(y | type k, theta_d) / sum_d p(y | theta_d)``
    (self-normalised importance sampling of the draws by the new user's likelihood). Its
    importance-sampling effective sample size says how far the new user moves the parameters
    (close to ``D``: as good as the plain average of per-draw probabilities).

    Args:
      counts: the new users' `JointCounts` (each row one user, none of them in the fit).
      draws: relabelled ``weights [D, K]``, ``start [D, K, V]``, ``transition [D, K, V, V]``.

    Returns:
      ``(probs [P, K], ess [P])``.

    Example:
      >>> from coadapt.models.types_data import count_tokens
      >>> c = count_tokens([[1, 1, 1]], [[True] * 3], [0], 1, 2)
      >>> draws = {"weights": jnp.array([[0.5, 0.5]] * 2), "start": jnp.full((2, 2, 2), 0.5),
      ...          "transition": jnp.array([[[[0.5, 0.5]] * 2, [[0.1, 0.9]] * 2]] * 2)}
      >>> probs, ess = new_user_types(c, draws)
      >>> np.asarray(probs, dtype=float).round(3).tolist(), float(ess[0])   # .25 : .81
      ([[0.236, 0.764]], 2.0)
    """
    w, s, t = _draws(draws, counts)
    scores = _per_draw_scores(jnp.asarray(counts.start), jnp.asarray(counts.transitions), w, s, t)  # [D, P, K]
    joint = jax.nn.logsumexp(scores, axis=0)  # [P, K]
    probs = jax.nn.softmax(joint, axis=-1)
    log_iw = jax.nn.logsumexp(scores, axis=2)  # [D, P]
    iw = jax.nn.softmax(log_iw, axis=0)
    return probs, 1.0 / jnp.sum(iw**2, axis=0)


# --- label switching ----------------------------------------------------------------------


def relabel(draws: dict, reference: dict | None = None, *, counts: JointCounts | None = None,
            iterations: int = 10) -> dict:
    """Permute the ``K`` types of every draw to best match a reference labelling.

    Every type of a draw is described by a feature vector, and each draw gets the
    permutation of its types minimising the summed squared distance between its types'
    features and the reference's (``K!`` permutations searched for ``K <= 4``, otherwise a
    greedy matching of the closest pairs first):

    * with ``counts``: the type's column of `type_probabilities` (``[P]``: which participants
      the type explains). Minimising the distance is maximising the agreement
      ``sum_{i,k} q_ref[i, k] q_d[i, perm(k)]``, and it depends only on what the data
      determine (recommended);
    * without: the type's square-root start and transition probabilities (``[V + V^2]``, a
      Hellinger embedding of its chain).

    The reference is ``reference`` if given (one draw's sites without the draw axis, e.g. a
    hard-EM fit's ``weights``, ``start``, ``transition``); otherwise the first draw, then the
    mean of the relabelled features, re-matched until no permutation changes (at most
    ``iterations`` rounds; a Stephens-style fixed point). Permuting one draw never changes
    its likelihood or any label-invariant quantity.

    Args:
      draws: ``weights [D, K]``, ``start [D, K, V]``, ``transition [D, K, V, V]`` (other sites
        are passed through unchanged).
      reference: optional ``weights [K]``, ``start [K, V]``, ``transition [K, V, V]``.
      counts: optional `JointCounts` (match on type probabilities, see above).
      iterations: the most re-matching rounds without ``reference``.

    Returns:
      The draws with every type site permuted consistently along its type axis.

    Example:
      >>> t = jnp.array([[[0.9, 0.1], [0.9, 0.1]], [[0.1, 0.9], [0.1, 0.9]]])
      >>> draws = {"weights": jnp.array([[0.3, 0.7], [0.7, 0.3]]), "start": jnp.full((2, 2, 2), 0.5),
      ...          "transition": jnp.stack([t, t[::-1]])}
      >>> np.asarray(relabel(draws)["weights"], dtype=float).round(2).tolist()
      [[0.3, 0.7], [0.3, 0.7]]
    """
    w, s, t = _draws(draws, counts)
    features = _features(w, s, t, counts)  # [D, K, F]
    if reference is not None:
        ref = _features(*(jnp.asarray(reference[k])[None] for k in SITES), counts)[0]
        perm = _match(features, ref)
    else:
        perm = _match(features, features[0])
        for _ in range(iterations):
            ref = jnp.mean(_permute(features, perm), axis=0)
            new = _match(features, ref)
            if bool(jnp.all(new == perm)):
                break
            perm = new
    out = dict(draws)
    for name in SITES:
        out[name] = _permute(jnp.asarray(draws[name]), perm)
    return out


# --- the conjugate reference: parameters integrated out -----------------------------------

MAX_EXACT_ASSIGNMENTS = 1 << 16
"""`exact_co_assignment` enumerates at most this many assignments ``K^P``."""


def collapsed_log_joint(counts: JointCounts, assignments, num_types: int, *, concentration: float = 1.0,
                        weight_concentration: float = 1.0) -> np.ndarray:
    """``log p(counts, z)`` of `mixture_model` with every parameter integrated out exactly, ``[N]``.

    Given the types ``z`` the model is conjugate: the weights, every start distribution and
    every transition row are Dirichlet, so each integrates to a Dirichlet-multinomial of the
    counts it explains (in its sequence form, no multinomial coefficient):
    ``log p(z) = log B(a 1_K + n) - log B(a 1_K)`` with ``n`` the type sizes, and for every
    type and every row (the start row and the ``V`` transition rows) ``log B(c 1_V + m) -
    log B(c 1_V)`` with ``m`` the row's counts summed over the type's participants
    (``B`` the multivariate Beta). This is the posterior of a *split* up to a constant: it
    compares splits of the participants (the true types against a fitted split) and it is the
    brute-force reference of the sampler (`exact_co_assignment`). float64, numpy.

    Args:
      counts: `JointCounts` (``P`` participants, ``V`` tokens).
      assignments: int ``[N, P]`` (or ``[P]``) types in ``0 .. K-1``.
      num_types: K.
      concentration, weight_concentration: the model's Dirichlet concentrations.

    Returns:
      float64 ``[N]`` (a scalar array for ``[P]``).

    Example:
      >>> from coadapt.models.types_data import count_tokens
      >>> c = count_tokens([[0, 0, 0], [1, 1, 1]], [[True] * 3] * 2, [0, 1], 2, 2)
      >>> apart, together = collapsed_log_joint(c, [[0, 1], [0, 0]], 2)
      >>> # apart: p(z) = 1/6, each type's start 1/2 and its 2 self-transitions 1/3; together:
      >>> # p(z) = 1/3, the two starts 1/6, each token's 2 self-transitions 1/3
      >>> bool(np.isclose(apart, np.log(1 / 6 * (1 / 2 * 1 / 3) ** 2))), bool(np.isclose(together, np.log(1 / 162)))
      (True, True)
    """
    from scipy.special import gammaln

    z = np.asarray(assignments)
    single = z.ndim == 1
    z = np.atleast_2d(z)
    if z.shape[1] != counts.num_participants or z.min() < 0 or z.max() >= num_types:
        raise InputError(f"collapsed_log_joint: assignments [N, {counts.num_participants}] in 0..{num_types - 1} "
                         f"expected, got shape {z.shape} in {z.min()}..{z.max()}")
    rows = np.concatenate([np.asarray(counts.start, np.float64)[:, None, :],
                           np.asarray(counts.transitions, np.float64)], axis=1)  # [P, 1 + V, V]
    onehot = (z[..., None] == np.arange(num_types)).astype(np.float64)  # [N, P, K]
    per_type = np.einsum("npk,prv->nkrv", onehot, rows)
    c, a, v = float(concentration), float(weight_concentration), rows.shape[-1]

    def log_beta_ratio(m, alpha, width):  # log B(alpha + m) - log B(alpha), over the last axis
        return (np.sum(gammaln(alpha + m) - gammaln(alpha), axis=-1) + gammaln(width * alpha)
                - gammaln(width * alpha + m.sum(-1)))

    out = log_beta_ratio(onehot.sum(1), a, num_types) + log_beta_ratio(per_type, c, v).sum((1, 2))
    return out[0] if single else out


def exact_co_assignment(counts: JointCounts, num_types: int, *, concentration: float = 1.0,
                        weight_concentration: float = 1.0) -> np.ndarray:
    """``p(z_i = z_j | counts)`` for every pair, by enumerating all ``K^P`` type assignments: ``[P, P]``.

    The exact posterior of `mixture_model` (parameters and types integrated out, by
    `collapsed_log_joint`), for checking a sampler on small data. It does not depend on how
    the types are labelled, so it compares with any fit's ``sum_k q_ik q_jk`` averaged over
    draws (`co_assignment`) without relabelling.

    Raises:
      InputError: ``K^P`` above `MAX_EXACT_ASSIGNMENTS`.

    Example:
      >>> from coadapt.models.types_data import count_tokens
      >>> c = count_tokens([[0, 0, 0], [0, 0, 0], [1, 1, 1]], [[True] * 3] * 3, [0, 1, 2], 3, 2)
      >>> co = exact_co_assignment(c, 2)
      >>> bool(co[0, 1] > co[0, 2]), float(co[1, 1])
      (True, 1.0)
    """
    num_p = counts.num_participants
    if num_types ** num_p > MAX_EXACT_ASSIGNMENTS:
        raise InputError(f"exact_co_assignment: {num_types}^{num_p} assignments is more than {MAX_EXACT_ASSIGNMENTS}")
    z = np.array(list(itertools.product(range(num_types), repeat=num_p)), dtype=np.int64).reshape(-1, num_p)
    log_p = collapsed_log_joint(counts, z, num_types, concentration=concentration,
                                weight_concentration=weight_concentration)
    weight = np.exp(log_p - log_p.max())
    weight /= weight.sum()
    same = (z[:, :, None] == z[:, None, :]).astype(np.float64)  # [N, P, P]
    return np.einsum("n,nij->ij", weight, same)


def gibbs_assignments(counts: JointCounts, num_types: int, start, seed=0, *, sweeps: int = 100,
                      concentration: float = 1.0, weight_concentration: float = 1.0) -> np.ndarray:
    """Collapsed Gibbs sampling of the types ``z`` (parameters integrated out), from ``start``: ``[C, P]``.

    Each sweep visits the participants in a random order and redraws ``z_i`` from
    ``p(z_i | z_-i, counts)``, which `collapsed_log_joint`'s conjugacy gives in closed form
    (a ratio of Dirichlet-multinomials), so one move reassigns a participant without first
    having to move a type's whole chain to fit them. NUTS on the parameters cannot do that:
    a split of the participants is a mode it rarely leaves. The ``C`` runs move together,
    vectorised; NumPy in float64 (a jitted scan took 5 to 15 s to compile at every fit, more
    than the sweeps of a thesis-sized study take to run).

    Args:
      counts: `JointCounts`.
      num_types: K.
      start: int ``[C, P]`` the runs' first assignments.
      seed: an int seed.
      sweeps: passes over all participants.
      concentration, weight_concentration: the model's Dirichlet concentrations.

    Returns:
      int ``[C, P]`` the assignments after the last sweep.

    Example:
      >>> from coadapt.models.types_data import count_tokens
      >>> tokens = [[0, 0, 0, 0, 0, 0]] * 3 + [[1, 1, 1, 1, 1, 1]] * 3
      >>> c = count_tokens(tokens, [[True] * 6] * 6, list(range(6)), 6, 2)
      >>> z = gibbs_assignments(c, 2, np.zeros((4000, 6), int), seed=0, sweeps=20)   # 4000 runs at once
      >>> same = (z[:, :, None] == z[:, None, :]).mean(0)   # p(z_i = z_j), against the exact posterior
      >>> bool(np.abs(same - exact_co_assignment(c, 2)).max() < 0.03), exact_co_assignment(c, 2)[0].round(2).tolist()
      (True, [1.0, 0.9, 0.9, 0.65, 0.65, 0.65])
    """
    from scipy.special import gammaln

    rows = np.concatenate([np.asarray(counts.start, np.float64)[:, None, :],
                           np.asarray(counts.transitions, np.float64)], axis=1)  # [P, R, V]
    z = np.array(np.atleast_2d(start), dtype=np.int64)
    num_c, num_p = z.shape
    if num_p != counts.num_participants or z.min() < 0 or z.max() >= num_types:
        raise InputError(f"gibbs_assignments: start [C, {counts.num_participants}] in 0..{num_types - 1} expected")
    c, a, num_v = float(concentration), float(weight_concentration), rows.shape[-1]
    onehot = (z[..., None] == np.arange(num_types)).astype(np.float64)  # [C, P, K]
    per_type = np.einsum("cpk,prv->ckrv", onehot, rows)
    sizes = onehot.sum(1)  # [C, K]
    row_totals = rows.sum(-1)  # [P, R]
    chains = np.arange(num_c)
    rng = np.random.default_rng(seed)
    for _ in range(int(sweeps)):
        for i in rng.permutation(num_p):
            x = rows[i]
            per_type[chains, z[:, i]] -= x
            sizes[chains, z[:, i]] -= 1.0
            totals = per_type.sum(-1)  # [C, K, R]
            score = (np.log(sizes + a)
                     + np.sum(gammaln(num_v * c + totals) - gammaln(num_v * c + totals + row_totals[i]), axis=-1)
                     + np.sum(gammaln(c + per_type + x) - gammaln(c + per_type), axis=(-2, -1)))
            p = np.exp(score - score.max(1, keepdims=True))
            cdf = np.cumsum(p, axis=1)
            new = np.minimum((cdf < rng.random((num_c, 1)) * cdf[:, -1:]).sum(1), num_types - 1)
            per_type[chains, new] += x
            sizes[chains, new] += 1.0
            z[:, i] = new
    return z


def co_assignment(counts: JointCounts, draws: dict) -> jax.Array:
    """``p(z_i = z_j | counts)`` estimated from posterior draws: the mean of ``sum_k q_ik q_jk``, ``[P, P]``.

    Given a draw the participants' types are independent, so ``p(z_i = z_j | theta_d) =
    sum_k q_ik^d q_jk^d`` (``q`` from `type_probabilities`; 1 on the diagonal by convention).
    Invariant to the labels of every draw, so no relabelling is needed.

    Example:
      >>> from coadapt.models.types_data import count_tokens
      >>> c = count_tokens([[0, 1]], [[True, True]], [0], 1, 2)
      >>> draws = {"weights": jnp.array([[0.5, 0.5]]), "start": jnp.full((1, 2, 2), 0.5),
      ...          "transition": jnp.full((1, 2, 2, 2), 0.5)}
      >>> co_assignment(c, draws).tolist()
      [[1.0]]
    """
    q = type_probabilities(counts, draws)  # [D, P, K]
    co = jnp.einsum("dik,djk->ij", q, q) / q.shape[0]
    return jnp.where(jnp.eye(co.shape[0], dtype=bool), 1.0, co)  # jnp throughout: it also runs under jit


def permutations(num_types: int) -> np.ndarray:
    """All ``K!`` permutations of ``0 .. K-1``, int32 ``[K!, K]`` (identity first)."""
    return np.array(list(itertools.permutations(range(num_types))), dtype=np.int32).reshape(-1, num_types)


# --- helpers ------------------------------------------------------------------------------


def _type_ll(cs, ct, start, transition):
    """``[P, K]`` log p(counts | type), probabilities kept away from zero before the log."""
    tiny = jnp.finfo(start.dtype).tiny
    c = JointCounts(start=cs, transitions=ct, sequences=None, num_tokens=int(cs.shape[-1]))
    return type_log_likelihood(c, jnp.maximum(start, tiny), jnp.maximum(transition, tiny))


def _scores(cs, ct, weights, start, transition):
    """``[P, K]`` log w_k + log p(counts_i | type k)."""
    log_w = jnp.log(jnp.maximum(weights, jnp.finfo(weights.dtype).tiny))
    return log_w + _type_ll(cs, ct, start, transition)


def _marginal(cs, ct, weights, start, transition):
    return jax.nn.logsumexp(_scores(cs, ct, weights, start, transition), axis=-1)


@jax.jit
def _per_draw_marginal(cs, ct, weights, start, transition):
    return jax.vmap(partial(_marginal, cs, ct))(weights, start, transition)


@jax.jit
def _per_draw_scores(cs, ct, weights, start, transition):
    return jax.vmap(partial(_scores, cs, ct))(weights, start, transition)


@jax.jit
def _per_draw_probabilities(cs, ct, weights, start, transition):
    return jax.vmap(lambda w, s, t: jax.nn.softmax(_scores(cs, ct, w, s, t), axis=-1))(weights, start, transition)


def _draws(draws, counts):
    missing = [k for k in SITES if k not in draws]
    if missing:
        raise InputError(f"draws lack the site(s) {', '.join(missing)}")
    w, s, t = (jnp.asarray(draws[k]) for k in SITES)
    if w.ndim != 2 or s.ndim != 3 or t.ndim != 4 or not (w.shape == s.shape[:2] == t.shape[:2]) \
            or t.shape[2:] != (s.shape[2], s.shape[2]):
        raise InputError(f"draws must be weights [D, K], start [D, K, V], transition [D, K, V, V]; got "
                         f"{w.shape}, {s.shape}, {t.shape}")
    if counts is not None and s.shape[2] != counts.num_tokens:
        raise InputError(f"draws have V = {s.shape[2]} tokens, counts {counts.num_tokens}")
    return w, s, t


def _features(weights, start, transition, counts):
    """``[D, K, F]`` per-type features for matching (see `relabel`)."""
    if counts is not None:
        q = _per_draw_probabilities(jnp.asarray(counts.start), jnp.asarray(counts.transitions),
                                    weights, start, transition)  # [D, P, K]
        return jnp.swapaxes(q, 1, 2)
    d, k = start.shape[:2]
    return jnp.sqrt(jnp.concatenate([start.reshape(d, k, -1), transition.reshape(d, k, -1)], axis=-1))


def _match(features, ref):
    """int32 ``[D, K]``: for each draw, ``perm[k]`` = the draw's type that becomes type ``k``."""
    cost = jnp.sum((ref[None, :, None, :] - features[:, None, :, :]) ** 2, axis=-1)  # [D, K(ref), K(draw)]
    num_types = ref.shape[0]
    if num_types <= MAX_EXACT_TYPES:
        perms = jnp.asarray(permutations(num_types))  # [M, K]
        total = jnp.sum(cost[:, jnp.arange(num_types), perms], axis=-1)  # [D, M]
        return perms[jnp.argmin(total, axis=1)]
    return _greedy(cost)


def _greedy(cost):
    """Greedy matching: repeatedly pair the closest (reference type, draw type) left."""
    d, k, _ = cost.shape
    perm = jnp.zeros((d, k), jnp.int32)
    free_ref = jnp.ones((d, k), bool)
    free_draw = jnp.ones((d, k), bool)
    rows = jnp.arange(d)
    for _ in range(k):
        masked = jnp.where(free_ref[:, :, None] & free_draw[:, None, :], cost, jnp.inf)
        flat = jnp.argmin(masked.reshape(d, -1), axis=1)
        r, c = flat // k, flat % k
        perm = perm.at[rows, r].set(c.astype(jnp.int32))
        free_ref = free_ref.at[rows, r].set(False)
        free_draw = free_draw.at[rows, c].set(False)
    return perm


def _permute(x, perm):
    """``x[d, perm[d, k], ...]`` for every draw ``d`` and type ``k`` (type axis 1)."""
    index = perm.reshape(perm.shape + (1,) * (x.ndim - 2))
    return jnp.take_along_axis(x, jnp.broadcast_to(index, perm.shape + x.shape[2:]), axis=1)
