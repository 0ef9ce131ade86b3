"""Simulation-based calibration of the human-types mixture (`coadapt.models.types_mixture`).

Each replication draws ``weights``, ``start`` and ``transition`` from the prior of
`types_mixture.mixture_model`, gives every participant a type ``z_i ~ Categorical(weights)``,
samples a few fixed-length token sequences per participant from their type's Markov chain,
counts them (`coadapt.models.types_data.JointCounts`), fits the counts by NUTS and ranks the
truth among the posterior draws. Simulation is one jitted program (`simulate_types`); all
replications are then fitted at once, ``jax.jit(jax.vmap(one_fit))`` over a hand-built
numpyro ``hmc`` kernel (as `coadapt.inference.sbc` does for BAM).

Every chain starts where the fit pipeline starts it (`types_mixture.initial_params`: hard EM,
then collapsed Gibbs), a function of the simulated counts only: starting at the true
parameters would bias the ranks.

**Label switching.** The mixture's posterior is invariant to permuting the ``K`` type labels,
so a type's ``weights[k]`` or ``start[k]`` has no meaning shared between the truth and a draw
(nor between two draws). Only quantities invariant under every permutation ``sigma`` of the
types are ranked (`QUANTITIES`); each is a symmetric function of the per-type parameters,
usually a sum over ``k``, and is computed by the same function for the truth and for each
draw (some also read the replication's data, which SBC allows: the rank of ``f(theta, y)`` is
uniform for any ``f`` when ``theta`` is a prior draw and ``y`` its data):

* ``max_weight``: ``max_k w_k`` (a maximum over types ignores their order);
* ``marginal_start[v]``: ``sum_k w_k start[k, v]``, the population's first-token
  distribution (the sum pairs every ``w_k`` with its own type's chain);
* ``marginal_transition[u,v]``: ``sum_k w_k transition[k, u, v]``;
* ``entropy_rate``: ``sum_k w_k H_k`` with ``H_k = -sum_u pi_k(u) sum_v T_k(u, v) log T_k(u, v)``
  the entropy rate of chain ``k`` (``pi_k`` its stationary distribution);
* ``heldout_log_likelihood``: `types_mixture.participant_log_likelihood` of a fixed token
  sequence that is not in the data (`heldout_counts`): ``log sum_k w_k p(y* | type k)``;
* ``co_type[i]``: ``sum_k q_ik q_0k``, the probability that participants ``i`` and ``0`` share
  a type given the parameters (``q`` from `types_mixture.type_probabilities` on the
  replication's counts): permuting the types permutes both ``q_i`` and ``q_0`` alike. Its
  truth is the same function of the true parameters (continuous), not the true co-assignment
  indicator (binary, which rank statistics cannot use);
* ``log_likelihood``: ``sum_i log sum_k w_k p(counts_i | type k)``, the data's log-likelihood.

The negative control fits with a different Dirichlet ``concentration`` than the one that
generated the data (`types_sbc`'s ``fit_concentration``).

Measured with jax 0.10.2 and numpyro 0.22 on CPU in float32 (`types_sbc` defaults: R = 150
replications of P = 12 participants x 3 sequences x 10 tokens, K = 2, V = 4, one NUTS chain
of 150 warmup + 100 draws per replication, seed 0; the smallest of the 16 chi-square and KS
p-values):

* the right model (``Dirichlet(1)`` rows and weights): 0.106 (``entropy_rate``), every
  quantity above 0.1; ``Dirichlet(3)`` generated and fitted: 0.02 (``log_likelihood``);
* data from ``Dirichlet(10)`` rows, fitted with ``Dirichlet(1)`` (the slow test's control):
  3e-239 (``entropy_rate``: the truth above the draws), also ``co_type[1]`` 1e-26,
  ``log_likelihood`` 9e-13, ``max_weight`` 1e-6;
* data from ``Dirichlet(0.3)``, fitted with ``Dirichlet(3)``: 1e-279 (``entropy_rate``: the
  truth below every draw in 148 of 150 replications);
* weaker mismatches are not detected at this size: ``Dirichlet(0.3)`` data fitted with
  ``Dirichlet(1)`` gives 0.10; fitting every sequence as its own participant (ignoring that
  a participant's sequences share a type) gives 0.006 with R = 100.

Pooled over 550 replications of the right model (seeds 0-2 with R = 150, and R = 100), the
smallest p-value is 0.005 (chi-square of ``entropy_rate``, an excess of truths below
nearly all draws; KS 0.10), within what 16 tests allow (Bonferroni 0.08); four chains of
800 + 800 draws on eight of those replications agree with the SBC chain, so it is not a
mixing failure of the short chain.

Letters: R replications, P participants, S sequences per participant, L tokens per
sequence, K types, V tokens, D draws.
"""

from __future__ import annotations

import warnings
from functools import partial
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from jax.scipy.special import xlogy
from numpyro.infer.hmc import hmc
from numpyro.infer.util import constrain_fn, potential_energy

from coadapt.errors import ConvergenceWarning, InputError
from coadapt.inference.sbc import SBCResult, uniformity
from coadapt.models import types_mixture as mixture
from coadapt.models.types_data import JointCounts

QUANTITIES = ("max_weight", "marginal_start[0]", "marginal_transition[0,0]", "marginal_transition[1,2]", "entropy_rate",
              "heldout_log_likelihood", "co_type[1]", "log_likelihood")
"""The label-invariant quantities `types_sbc` ranks (see the module docstring; ``V >= 3``)."""


class TypesTruth(NamedTuple):
    """Simulated replications of the types mixture.

    Attributes:
      weights: ``[R, K]`` mixing weights.
      start: ``[R, K, V]`` start distributions.
      transition: ``[R, K, V, V]`` transition matrices.
      types: int32 ``[R, P]`` each participant's type.
      tokens: int32 ``[R, P, S, L]`` the token sequences.
      start_counts: ``[R, P, V]`` first-token counts (`JointCounts.start`).
      transition_counts: ``[R, P, V, V]`` token-pair counts (`JointCounts.transitions`).
    """

    weights: jax.Array
    start: jax.Array
    transition: jax.Array
    types: jax.Array
    tokens: jax.Array
    start_counts: jax.Array
    transition_counts: jax.Array


# --- simulation ---------------------------------------------------------------------------


def sample_chain(u, start, transition) -> jax.Array:
    """One Markov-chain sequence ``x_0 ~ start``, ``x_t ~ transition[x_{t-1}]``: int32 ``[L]``.

    Sampled by inverting the cumulative distributions at the uniforms ``u [L]``
    (``x_t = #{v : cumsum_v p <= u_t}``), so the whole sequence costs one random draw outside
    the loop. Unbatched (``vmap`` it); probabilities may contain zeros, which are never drawn.

    Example:
      >>> t = jnp.array([[0.0, 1.0], [1.0, 0.0]])   # alternate
      >>> sample_chain(jnp.full(5, 0.3), jnp.array([0.0, 1.0]), t).tolist()
      [1, 0, 1, 0, 1]
    """
    def draw(p, u_t):
        cdf = jnp.cumsum(p)
        return jnp.minimum(jnp.sum(cdf <= u_t * cdf[-1]), p.shape[-1] - 1).astype(jnp.int32)

    x_0 = draw(start, u[0])

    def step(x_tm1, u_t):
        x_t = draw(transition[x_tm1], u_t)
        return x_t, x_t

    _, rest = jax.lax.scan(step, x_0, u[1:])
    return jnp.concatenate([x_0[None], rest])


def sequence_counts(tokens, num_tokens: int) -> tuple[jax.Array, jax.Array]:
    """`count_tokens`'s statistics of one participant's unpadded sequences ``[S, L]``, in JAX.

    Returns:
      ``(start [V], transitions [V, V])``: first-token counts and consecutive-pair counts
      summed over the ``S`` sequences.

    Example:
      >>> s, t = sequence_counts(jnp.array([[0, 1, 1], [1, 0, 0]]), 2)
      >>> s.tolist(), t.tolist()
      ([1.0, 1.0], [[1.0, 1.0], [1.0, 1.0]])
    """
    one_hot = jax.nn.one_hot(tokens, num_tokens)  # [S, L, V]
    start = one_hot[:, 0].sum(0)
    transitions = jnp.einsum("slu,slv->uv", one_hot[:, :-1], one_hot[:, 1:], precision=jax.lax.Precision.HIGHEST)
    return start, transitions


def _prior_draws(key, num_replications: int, num_types: int, num_tokens: int, concentration=1.0,
                 weight_concentration=1.0) -> dict:
    """``weights [R, K]``, ``start [R, K, V]``, ``transition [R, K, V, V]`` from `mixture_model`'s prior.

    Every Dirichlet vector is a normalised vector of independent gamma draws; all of them come
    from one ``jax.random.gamma`` call (one sampler to compile instead of three).
    """
    rows = (num_types, num_types * (1 + num_tokens) * num_tokens)  # weight entries, start and transition entries
    alpha = jnp.concatenate([jnp.full((rows[0],), weight_concentration, jnp.float32),
                             jnp.full((rows[1],), concentration, jnp.float32)])
    g = jax.random.gamma(key, alpha, (num_replications, rows[0] + rows[1]))
    w = g[:, :rows[0]]
    st = g[:, rows[0]:].reshape(num_replications, num_types, 1 + num_tokens, num_tokens)
    st = st / jnp.sum(st, axis=-1, keepdims=True)
    return {"weights": w / jnp.sum(w, axis=-1, keepdims=True), "start": st[:, :, 0], "transition": st[:, :, 1:]}


@partial(jax.jit, static_argnames=("num_replications", "num_types", "num_tokens", "num_participants", "num_sequences",
                                   "length"))
def simulate_types(key, *, num_replications: int, num_types: int, num_tokens: int, num_participants: int,
                   num_sequences: int, length: int, concentration=1.0, weight_concentration=1.0) -> TypesTruth:
    """Prior draws, types, token sequences and their counts for ``R`` replications (one jitted program).

    Example:
      >>> sim = simulate_types(jax.random.PRNGKey(0), num_replications=8, num_types=2, num_tokens=4,
      ...                      num_participants=6, num_sequences=2, length=6)
      >>> sim.tokens.shape, sim.transition_counts.shape, sim.transition_counts.sum((2, 3))[0].tolist()
      ((8, 6, 2, 6), (8, 6, 4, 4), [10.0, 10.0, 10.0, 10.0, 10.0, 10.0])
    """
    k_prior, k_u = jax.random.split(key)
    theta = _prior_draws(k_prior, num_replications, num_types, num_tokens, concentration, weight_concentration)
    u = jax.random.uniform(k_u, (num_replications, num_participants, 1 + num_sequences * length))
    cdf = jnp.cumsum(theta["weights"], axis=-1)
    types = jnp.minimum(jnp.sum(cdf[:, None, :] <= u[..., :1] * cdf[:, None, -1:], axis=-1), num_types - 1)  # [R, P]
    start = jnp.take_along_axis(theta["start"], types[..., None], axis=1)  # [R, P, V]
    transition = jnp.take_along_axis(theta["transition"], types[..., None, None], axis=1)  # [R, P, V, V]
    per_sequence = jax.vmap(sample_chain, in_axes=(0, None, None))  # over S
    u_seq = u[..., 1:].reshape(num_replications, num_participants, num_sequences, length)
    tokens = jax.vmap(jax.vmap(per_sequence))(u_seq, start, transition)  # [R, P, S, L]
    cs, ct = jax.vmap(jax.vmap(partial(sequence_counts, num_tokens=num_tokens)))(tokens)
    return TypesTruth(theta["weights"], theta["start"], theta["transition"], types.astype(jnp.int32), tokens, cs, ct)


# --- label-invariant quantities -----------------------------------------------------------


def heldout_counts(num_tokens: int, length: int = 12) -> JointCounts:
    """The fixed held-out sequence of ``heldout_log_likelihood``: ``0, 1, .., V-1, 0, 1, ..``.

    It is the same for every replication and never part of the simulated data.

    Example:
      >>> c = heldout_counts(3, length=5)   # 0 1 2 0 1
      >>> c.start.tolist(), c.transitions[0].tolist()
      ([[1.0, 0.0, 0.0]], [[0.0, 2.0, 0.0], [0.0, 0.0, 1.0], [1.0, 0.0, 0.0]])
    """
    tokens = np.arange(length) % num_tokens
    start = np.zeros((1, num_tokens))
    start[0, tokens[0]] = 1.0
    transitions = np.zeros((1, num_tokens, num_tokens))
    np.add.at(transitions[0], (tokens[:-1], tokens[1:]), 1.0)
    return JointCounts(start, transitions, np.ones(1), int(num_tokens))


def entropy_rate(transition) -> jax.Array:
    """``-sum_u pi(u) sum_v T(u, v) log T(u, v)`` of one chain ``T [V, V]`` (``pi T = pi``).

    The stationary ``pi`` solves ``pi (I - T + 1 1^T) = 1^T`` (unique for an irreducible
    chain, which Dirichlet rows are with probability one); unbatched.

    Example:
      >>> round(float(entropy_rate(jnp.full((4, 4), 0.25))), 4), float(entropy_rate(jnp.eye(2)[::-1])) == 0   # log 4; a cycle
      (1.3863, True)
    """
    v = transition.shape[-1]
    a = jnp.eye(v) - transition + 1.0
    pi = jnp.linalg.solve(a.T, jnp.ones(v))
    return -jnp.sum(pi * jnp.sum(xlogy(transition, transition), axis=-1))


def invariant_quantities(counts: JointCounts, draws: dict, heldout: JointCounts) -> dict:
    """The label-invariant `QUANTITIES` of every draw: name -> ``[D]``.

    Args:
      counts: the replication's `JointCounts` (for ``co_type`` and ``log_likelihood``).
      draws: ``weights [D, K]``, ``start [D, K, V]``, ``transition [D, K, V, V]``.
      heldout: `heldout_counts`.

    Example:
      >>> from coadapt.models.types_data import count_tokens
      >>> c = count_tokens([[0, 1, 1], [1, 1, 0]], [[True] * 3] * 2, [0, 1], 2, 3)
      >>> d = {"weights": jnp.array([[0.25, 0.75]]), "start": jnp.full((1, 2, 3), 1 / 3),
      ...      "transition": jnp.full((1, 2, 3, 3), 1 / 3)}
      >>> q = invariant_quantities(c, d, heldout_counts(3))
      >>> round(float(q["max_weight"][0]), 3), round(float(q["entropy_rate"][0]), 4), round(float(q["co_type[1]"][0]), 4)
      (0.75, 1.0986, 0.625)
    """
    w, s, t = (jnp.asarray(draws[k]) for k in mixture.SITES)
    if s.shape[-1] < 3:
        raise InputError(f"invariant_quantities needs V >= 3 tokens, got {s.shape[-1]}")
    rates = jax.vmap(jax.vmap(entropy_rate))(t)  # [D, K]
    q = mixture.type_probabilities(counts, draws)  # [D, P, K]
    return {
        "max_weight": jnp.max(w, axis=-1),
        "marginal_start[0]": jnp.sum(w * s[:, :, 0], axis=-1),
        "marginal_transition[0,0]": jnp.sum(w * t[:, :, 0, 0], axis=-1),
        "marginal_transition[1,2]": jnp.sum(w * t[:, :, 1, 2], axis=-1),
        "entropy_rate": jnp.sum(w * rates, axis=-1),
        "heldout_log_likelihood": mixture.participant_log_likelihood(heldout, draws)[:, 0],
        "co_type[1]": jnp.sum(q[:, 1] * q[:, 0], axis=-1),
        "log_likelihood": jnp.sum(mixture.participant_log_likelihood(counts, draws), axis=-1),
    }


# --- the fit ------------------------------------------------------------------------------


def _one_fit(key, cs, ct, z0, *, num_tokens, num_types, concentration, weight_concentration, warmup, draws,
             max_tree_depth):
    """NUTS on one replication's counts from unconstrained ``z0``; constrained draws ``[draws, ...]``."""
    counts = JointCounts(cs, ct, None, num_tokens)
    model = partial(mixture.mixture_model, num_types=num_types, concentration=concentration,
                    weight_concentration=weight_concentration)
    init_kernel, sample_kernel = hmc(potential_fn=lambda z: potential_energy(model, (counts,), {}, z), algo="NUTS")
    state = init_kernel(z0, num_warmup=warmup, rng_key=key, max_tree_depth=max_tree_depth)

    def step(state, _):
        state = sample_kernel(state)
        return state, (state.z, state.diverging, state.num_steps)

    # one scan over warmup and sampling (the kernel adapts only while its counter is below
    # ``warmup``): one copy of NUTS to compile instead of two
    _, (zs, diverging, num_steps) = jax.lax.scan(step, state, None, length=warmup + draws)
    zs = jax.tree_util.tree_map(lambda v: v[warmup:], zs)
    stats = {"divergences": jnp.sum(diverging[warmup:]), "num_steps": jnp.mean(num_steps[warmup:])}
    return jax.vmap(lambda z: constrain_fn(model, (counts,), {}, z))(zs), stats


def _fit_and_rank_inputs(key, cs, ct, z0, truth, heldout, *, thin, **fit):
    """Fit one replication, then the quantities of its draws ``[D]`` and of its truth ``[]``."""
    post, stats = _one_fit(key, cs, ct, z0, **fit)
    post = {k: v[::thin] for k, v in post.items()}
    counts = JointCounts(cs, ct, None, fit["num_tokens"])
    q_post = invariant_quantities(counts, post, heldout)
    q_true = {k: v[0] for k, v in invariant_quantities(counts, {k: v[None] for k, v in truth.items()}, heldout).items()}
    return q_post, q_true, stats


@partial(jax.jit, static_argnames=("num_tokens", "num_types", "concentration", "weight_concentration", "warmup", "draws",
                                   "thin", "max_tree_depth"))
def _fit_all(keys, cs, ct, z0, truth, heldout_start, heldout_transitions, *, num_tokens, num_types, concentration,
             weight_concentration, warmup, draws, thin, max_tree_depth):
    """`_fit_and_rank_inputs` vmapped over the replications (one compiled program per sizes and priors)."""
    heldout = JointCounts(heldout_start, heldout_transitions, None, num_tokens)
    one = partial(_fit_and_rank_inputs, heldout=heldout, thin=thin, num_tokens=num_tokens, num_types=num_types,
                  concentration=concentration, weight_concentration=weight_concentration, warmup=warmup, draws=draws,
                  max_tree_depth=max_tree_depth)
    return jax.vmap(one)(keys, cs, ct, z0, truth)


def types_sbc(*, num_replications: int = 150, num_types: int = 2, num_tokens: int = 4, num_participants: int = 12,
              num_sequences: int = 3, length: int = 10, concentration: float = 1.0, weight_concentration: float = 1.0,
              fit_concentration: float | None = None, fit_weight_concentration: float | None = None, warmup: int = 150,
              draws: int = 100, thin: int = 1, max_tree_depth: int = 6, seed: int = 0, bins: int = 10) -> SBCResult:
    """Simulation-based calibration of `types_mixture.mixture_model` fitted by NUTS.

    Args:
      num_replications: R.
      num_types: K (generated and fitted).
      num_tokens: V.
      num_participants, num_sequences, length: P participants with S sequences of L tokens each.
      concentration, weight_concentration: the Dirichlet concentrations that generate the data.
      fit_concentration, fit_weight_concentration: the ones fitted (default: the generating
        ones; a different value is a deliberately wrong model, a negative control).
      warmup, draws, thin, max_tree_depth: NUTS per replication (one chain, started near the
        replication's hard-EM fit); ranks are among every ``thin``-th of the ``draws``.
      seed: the seed of everything.
      bins: chi-square bins of `uniformity`.

    Returns:
      `SBCResult` over `QUANTITIES`: ranks ``[R]`` in ``0 .. L`` with ``L = ceil(draws / thin)``
      the ``num_draws``, and ``truth`` the quantities of the true parameters ``[R]``.

    Warns:
      ConvergenceWarning: more than 1% of the post-warmup transitions diverged.

    Raises:
      InputError: sizes out of range.

    Example:
      >>> r = types_sbc(num_replications=8, num_participants=6, num_sequences=2, length=6, warmup=40, draws=20)
      >>> sorted(r.ranks) == sorted(QUANTITIES), r.ranks["max_weight"].shape, r.num_draws
      (True, (8,), 20)
    """
    q_post, q_true, stats = _run(
        num_replications=num_replications, num_types=num_types, num_tokens=num_tokens, num_participants=num_participants,
        num_sequences=num_sequences, length=length, concentration=concentration,
        weight_concentration=weight_concentration, fit_concentration=fit_concentration,
        fit_weight_concentration=fit_weight_concentration, warmup=warmup, draws=draws,
        thin=thin, max_tree_depth=max_tree_depth, seed=seed)
    share = float(np.sum(stats["divergences"])) / (num_replications * draws)
    if share > 0.01:
        warnings.warn(f"types_sbc: {share:.1%} of the NUTS transitions diverged", ConvergenceWarning, stacklevel=2)
    num_draws = int(next(iter(q_post.values())).shape[1])
    rng = np.random.default_rng(seed)

    def rank(draws_, v):  # ties get a uniformly random rank among them (as in `coadapt.inference.sbc`)
        below = (draws_ < v[:, None]).sum(1)
        tied = (draws_ == v[:, None]).sum(1)
        return below + rng.integers(0, tied + 1)

    ranks = {name: rank(q_post[name], q_true[name]) for name in q_post}
    tests = {name: uniformity(r, num_draws, bins, seed) for name, r in ranks.items()}
    return SBCResult(ranks, q_true, num_draws, {n: t[0] for n, t in tests.items()}, {n: t[1] for n, t in tests.items()})


def _run(*, num_replications, num_types, num_tokens, num_participants, num_sequences, length, concentration,
         weight_concentration, fit_concentration, fit_weight_concentration, warmup, draws, thin,
         max_tree_depth, seed):
    """Simulate, start every chain at hard EM, fit all replications at once: ``(q_post [R, D], q_true [R], stats [R])``.

    ``stats``: ``divergences`` (post-warmup divergent transitions) and ``num_steps`` (mean
    leapfrog steps per post-warmup transition) of every replication's chain.
    """
    for name, value in (("num_replications", num_replications), ("num_sequences", num_sequences), ("warmup", warmup),
                        ("draws", draws), ("thin", thin), ("max_tree_depth", max_tree_depth)):
        if int(value) < 1:
            raise InputError(f"types_sbc: {name} must be >= 1, got {value}")
    if num_types < 2 or num_tokens < 3 or length < 2 or num_participants < 2:
        raise InputError("types_sbc: needs num_types >= 2, num_tokens >= 3, length >= 2 and num_participants >= 2")
    fit_concentration = concentration if fit_concentration is None else fit_concentration
    fit_weight_concentration = weight_concentration if fit_weight_concentration is None else fit_weight_concentration
    key_fit, sim, z0 = _simulate_and_start(
        num_replications=num_replications, num_types=num_types, num_tokens=num_tokens, num_participants=num_participants,
        num_sequences=num_sequences, length=length, concentration=concentration,
        weight_concentration=weight_concentration, seed=seed)
    cs, ct = sim.start_counts, sim.transition_counts
    truth = {"weights": sim.weights, "start": sim.start, "transition": sim.transition}
    heldout = heldout_counts(num_tokens)
    q_post, q_true, stats = _fit_all(
        jax.random.split(key_fit, num_replications), cs, ct, z0, truth, jnp.asarray(heldout.start, jnp.float32),
        jnp.asarray(heldout.transitions, jnp.float32), num_tokens=num_tokens, num_types=num_types,
        concentration=float(fit_concentration), weight_concentration=float(fit_weight_concentration), warmup=warmup,
        draws=draws, thin=thin, max_tree_depth=max_tree_depth)
    return ({k: np.asarray(v) for k, v in q_post.items()}, {k: np.asarray(v) for k, v in q_true.items()},
            {k: np.asarray(v) for k, v in stats.items()})


def _simulate_and_start(*, num_replications, num_types, num_tokens, num_participants, num_sequences, length,
                        concentration, weight_concentration, seed):
    """``(fit key, TypesTruth, z0)``: the replications and every chain's start (`types_mixture.initial_params`)."""
    key_sim, key_fit = jax.random.split(jax.random.PRNGKey(seed))
    sim = simulate_types(key_sim, num_replications=num_replications, num_types=num_types, num_tokens=num_tokens,
                         num_participants=num_participants, num_sequences=num_sequences, length=length,
                         concentration=concentration, weight_concentration=weight_concentration)
    cs_np, ct_np = np.asarray(sim.start_counts, np.float64), np.asarray(sim.transition_counts, np.float64)
    # starting points from the data alone (never from the truth, which would bias the ranks)
    inits = [mixture.initial_params(JointCounts(cs_np[r], ct_np[r], np.ones(cs_np.shape[1]), num_tokens), num_types, 1,
                                    seed=seed * 100_003 + r) for r in range(num_replications)]
    return key_fit, sim, {k: jnp.stack([i[k][0] for i in inits]) for k in inits[0]}


# --- reliability of the type assignments on the model's own data ------------------------------


class Reliability(NamedTuple):
    """`types_reliability`'s pairs of participants, ``N = R * P (P - 1) / 2``.

    Attributes:
      p_same: ``[N]`` the posterior probability that the two share a type (`types_mixture.co_assignment`).
      same: bool ``[N]`` whether they do.
      divergences: ``[R]`` post-warmup divergent transitions per replication.
    """

    p_same: np.ndarray
    same: np.ndarray
    divergences: np.ndarray


@partial(jax.jit, static_argnames=("num_tokens", "num_types", "concentration", "weight_concentration", "warmup", "draws",
                                   "max_tree_depth"))
def _co_all(keys, cs, ct, z0, **fit):
    def one(key, cs, ct, z0):
        post, stats = _one_fit(key, cs, ct, z0, **fit)
        return mixture.co_assignment(JointCounts(cs, ct, None, fit["num_tokens"]), post), stats["divergences"]

    return jax.vmap(one)(keys, cs, ct, z0)


def types_reliability(*, num_replications: int = 100, num_types: int = 2, num_tokens: int = 4,
                      num_participants: int = 12, num_sequences: int = 1, length: int = 8, warmup: int = 300,
                      draws: int = 300, max_tree_depth: int = 6, seed: int = 0) -> Reliability:
    """Are the fitted type probabilities calibrated where the model is right? Pairs of participants.

    Replications are simulated from `mixture_model`'s prior and fitted as in `types_sbc` (one
    NUTS chain each, started as the fit pipeline starts it). For every pair ``(i, j)`` the posterior probability that
    they share a type is set beside whether they do. On data this short (one sequence of
    ``length`` tokens by default) many probabilities lie in the middle of the range, so "of
    the pairs given 0.8, about 80% share a type" is tested directly; label-invariant, so no
    type naming is involved. (SBC checks the same posterior through ranks; this reads it as a
    forecaster would.)

    Returns:
      `Reliability`.

    Example:
      >>> r = types_reliability(num_replications=4, num_participants=5, length=6, warmup=40, draws=20)
      >>> r.p_same.shape, r.same.dtype, bool(((r.p_same >= 0) & (r.p_same <= 1 + 1e-6)).all())
      ((40,), dtype('bool'), True)
    """
    for name, value in (("num_replications", num_replications), ("num_sequences", num_sequences), ("warmup", warmup),
                        ("draws", draws), ("max_tree_depth", max_tree_depth)):
        if int(value) < 1:
            raise InputError(f"types_reliability: {name} must be >= 1, got {value}")
    if num_types < 2 or num_tokens < 2 or length < 2 or num_participants < 2:
        raise InputError("types_reliability: needs num_types >= 2, num_tokens >= 2, length >= 2 and num_participants >= 2")
    key_fit, sim, z0 = _simulate_and_start(
        num_replications=num_replications, num_types=num_types, num_tokens=num_tokens, num_participants=num_participants,
        num_sequences=num_sequences, length=length, concentration=1.0, weight_concentration=1.0, seed=seed)
    co, divergences = _co_all(jax.random.split(key_fit, num_replications), sim.start_counts, sim.transition_counts, z0,
                              num_tokens=num_tokens, num_types=num_types, concentration=1.0, weight_concentration=1.0,
                              warmup=warmup, draws=draws, max_tree_depth=max_tree_depth)
    i, j = np.triu_indices(num_participants, 1)
    types = np.asarray(sim.types)
    return Reliability(np.asarray(co, np.float64)[:, i, j].ravel(), (types[:, i] == types[:, j]).ravel(),
                       np.asarray(divergences))
