"""The Bayesian mixture of Markov chains: NUTS recovery, brute-force likelihoods, relabelling.

Sequences come straight from numpy Markov chains over V = 8 tokens (18 participants x 3
sequences of length 10, as in the thesis); references are plain numpy loops in float64.
"""

import itertools

import jax
import jax.numpy as jnp
import numpy as np
import numpyro.distributions as dist
from numpyro.diagnostics import split_gelman_rubin
from numpyro.infer import MCMC, NUTS
import pytest

from coadapt.models.types_data import count_tokens
from coadapt.models.types_em import hard_em
from coadapt.models.types_mixture import (co_assignment, collapsed_log_joint, exact_co_assignment, gibbs_assignments,
                                          initial_params, mixture_model, participant_log_likelihood, permutations,
                                          relabel, type_probabilities)

V = 8


def _chain(shift, stay=0.8, num_tokens=V):
    """Token ``u`` goes to ``u + shift`` with probability ``stay``, elsewhere uniformly."""
    matrix = np.full((num_tokens, num_tokens), (1 - stay) / (num_tokens - 1))
    matrix[np.arange(num_tokens), (np.arange(num_tokens) + shift) % num_tokens] = stay
    return matrix


def _counts(rng, chains, types, per=3, length=10):
    num_tokens = chains[0].shape[0]
    participant = np.repeat(np.arange(len(types)), per)
    tokens = np.zeros((participant.size, length), np.int64)
    for i, p in enumerate(participant):
        tokens[i, 0] = rng.integers(num_tokens)
        for j in range(1, length):
            tokens[i, j] = rng.choice(num_tokens, p=chains[types[p]][tokens[i, j - 1]])
    return count_tokens(tokens, np.ones_like(tokens, bool), participant, len(types), num_tokens)


def _random_draws(rng, num_draws, num_types, num_tokens=V, concentration=1.0):
    a = np.full(num_tokens, concentration)
    return {"weights": rng.dirichlet(np.ones(num_types), num_draws),
            "start": rng.dirichlet(a, (num_draws, num_types)),
            "transition": rng.dirichlet(a, (num_draws, num_types, num_tokens))}


def _brute_force(counts, draws):
    """``[D, P]`` log sum_k w_k prod start^n prod transition^n, and ``[D, P, K]`` posteriors, float64 loops."""
    num_draws, num_types = draws["weights"].shape
    ll = np.zeros((num_draws, counts.num_participants))
    post = np.zeros((num_draws, counts.num_participants, num_types))
    for d in range(num_draws):
        for i in range(counts.num_participants):
            joint = np.zeros(num_types)
            for k in range(num_types):
                p = draws["weights"][d, k]
                p *= np.prod(draws["start"][d, k] ** counts.start[i])
                p *= np.prod(draws["transition"][d, k] ** counts.transitions[i])
                joint[k] = p
            ll[d, i] = np.log(joint.sum())
            post[d, i] = joint / joint.sum()
    return ll, post


def _agreement(a, b):
    """How many of ``a`` equal ``b`` under the best relabelling of ``b``'s two labels."""
    a, b = np.asarray(a), np.asarray(b)
    return max(int(np.sum(a == b)), int(np.sum(a == 1 - b)))


# --- (a) NUTS recovers the types; relabelled weights mix -------------------------------------


def _swap_chain_types(init, chain):
    """``init`` (unconstrained, ``[C, ...]``) with the two types of ``chain`` swapped."""
    simplex = dist.biject_to(dist.constraints.simplex)
    out = {}
    for name, value in init.items():
        p = np.array(simplex(value))
        p[chain] = p[chain][::-1]
        out[name] = simplex.inv(jnp.asarray(p))
    return out


@pytest.mark.slow  # end to end; the second CI step (make test-slow)
def test_nuts_recovers_partition_and_relabelled_weights_mix(rng, key):
    # unequal groups, so that switched labels show in the weights (9 + 9 would not)
    types = np.array([0] * 12 + [1] * 6)
    rng.shuffle(types)
    counts = _counts(rng, [_chain(1), _chain(3)], types)
    init = initial_params(counts, 2, 2, seed=1)
    order = [np.asarray(dist.biject_to(dist.constraints.simplex)(init["weights"][c])).argmax() for c in range(2)]
    if order[0] == order[1]:  # make the chains start in different labellings
        init = _swap_chain_types(init, 1)
    mcmc = MCMC(NUTS(mixture_model), num_warmup=300, num_samples=300, num_chains=2,
                chain_method="vectorized", progress_bar=False)
    mcmc.run(key, counts, num_types=2, init_params=init)
    by_chain = mcmc.get_samples(group_by_chain=True)
    flat = {k: v.reshape((-1,) + v.shape[2:]) for k, v in by_chain.items()}
    draws = relabel(flat, counts=counts)
    probs = np.asarray(type_probabilities(counts, draws)).mean(axis=0)  # [P, K]
    assert _agreement(types, probs.argmax(axis=1)) >= 17
    before = np.asarray(split_gelman_rubin(np.asarray(by_chain["weights"])))
    after = np.asarray(split_gelman_rubin(np.asarray(draws["weights"]).reshape(by_chain["weights"].shape)))
    assert np.all(after < 1.05), (before, after)
    assert np.all(before > 1.2), before  # the chains did sit in different labellings
    # permuting a draw changes no likelihood
    np.testing.assert_allclose(participant_log_likelihood(counts, draws), participant_log_likelihood(counts, flat),
                               rtol=1e-5)


def test_initial_params_near_hard_em(rng):
    counts = _counts(rng, [_chain(1), _chain(3)], [0, 1] * 5)
    init = initial_params(counts, 2, 3, seed=0, jitter=0.1, sweeps=0)
    assert init["weights"].shape == (3, 1) and init["start"].shape == (3, 2, V - 1)
    assert init["transition"].shape == (3, 2, V, V - 1)
    simplex = dist.biject_to(dist.constraints.simplex)
    fit = hard_em(counts, 2, seed=0)
    for c in range(3):
        t = np.asarray(simplex(init["transition"][c]))
        assert np.all(t > 0)
        np.testing.assert_allclose(t.sum(-1), 1, rtol=1e-5)
        # each chain's types are the EM types (in some order), mixed with at most 10% noise
        gap = min(np.abs(t[list(perm)] - np.asarray(fit.transition)).max() for perm in itertools.permutations(range(2)))
        assert gap <= 0.1 + 1e-6


# --- (b), (c) likelihood and type posteriors by brute force ----------------------------------


def test_participant_log_likelihood_brute_force(rng, x64):
    counts = _counts(rng, [_chain(1), _chain(2)], [0, 1, 1], per=2, length=5)
    draws = _random_draws(rng, 4, 3)
    got = np.asarray(participant_log_likelihood(counts, draws))
    assert got.shape == (4, 3) and got.dtype == np.float64
    np.testing.assert_allclose(got, _brute_force(counts, draws)[0], rtol=1e-12)


def test_participant_log_likelihood_float32_agrees(rng):
    counts = _counts(rng, [_chain(1), _chain(2)], [0, 1, 1, 0])
    draws = _random_draws(rng, 5, 2)
    got = participant_log_likelihood(counts, {k: jnp.asarray(v, jnp.float32) for k, v in draws.items()})
    np.testing.assert_allclose(np.asarray(got), _brute_force(counts, draws)[0], rtol=1e-5)


def test_type_probabilities_sum_to_one_and_match_hand(rng, x64):
    counts = _counts(rng, [_chain(1), _chain(2)], [0, 1, 1], per=2, length=5)
    draws = _random_draws(rng, 4, 3)
    got = np.asarray(type_probabilities(counts, draws))
    assert got.shape == (4, 3, 3)
    np.testing.assert_allclose(got.sum(axis=-1), 1.0, rtol=1e-12)
    np.testing.assert_allclose(got, _brute_force(counts, draws)[1], rtol=1e-10, atol=1e-300)


def test_type_probabilities_tiny_by_hand():
    # one sequence 0 -> 1: start 1/2 under both types; 0 -> 1 has probability .5 vs .9
    counts = count_tokens([[0, 1]], [[True, True]], [0], 1, 2)
    draws = {"weights": jnp.array([[0.25, 0.75]]), "start": jnp.full((1, 2, 2), 0.5),
             "transition": jnp.array([[[[0.5, 0.5], [0.5, 0.5]], [[0.1, 0.9], [0.5, 0.5]]]])}
    joint = np.array([0.25 * 0.5 * 0.5, 0.75 * 0.5 * 0.9])
    np.testing.assert_allclose(type_probabilities(counts, draws)[0, 0], joint / joint.sum(), rtol=1e-6)
    np.testing.assert_allclose(participant_log_likelihood(counts, draws)[0, 0], np.log(joint.sum()), rtol=1e-6)


# --- (d) relabel undoes switched labels --------------------------------------------------------


def _separated_draws(rng, num_draws, num_types):
    """Draws scattered around ``num_types`` clearly different chains (type k shifts by k + 1)."""
    base = np.stack([_chain(k + 1, stay=0.7) for k in range(num_types)])  # [K, V, V]
    transition = np.stack([[rng.dirichlet(200 * base[k, u] + 0.1) for u in range(V)]
                           for _ in range(num_draws) for k in range(num_types)])
    return {"weights": rng.dirichlet(np.full(num_types, 20.0), num_draws),
            "start": rng.dirichlet(np.full(V, 50.0), (num_draws, num_types)),
            "transition": transition.reshape(num_draws, num_types, V, V)}


def _swap_half(draws, perms):
    """Permute the types of draw d by ``perms[d]`` (every site)."""
    return {k: np.stack([v[d][perms[d]] for d in range(v.shape[0])]) for k, v in draws.items()}


def test_relabel_restores_swapped_types(rng):
    draws = _separated_draws(rng, 10, 2)
    perms = np.array([[0, 1], [1, 0]] * 5)
    swapped = _swap_half(draws, perms)
    assert not np.array_equal(swapped["weights"], draws["weights"])
    counts = _counts(rng, [_chain(1, 0.7), _chain(2, 0.7)], [0, 1, 0, 1, 1, 0])
    for kwargs in ({}, {"counts": counts}):
        restored = relabel(swapped, **kwargs)
        for name in ("weights", "start", "transition"):
            np.testing.assert_array_equal(np.asarray(restored[name]), draws[name].astype(np.float32))


def test_relabel_to_a_reference_and_passes_other_sites(rng):
    draws = _separated_draws(rng, 6, 3)
    perms = np.array(list(itertools.permutations(range(3))))  # every permutation once
    swapped = _swap_half(draws, perms)
    swapped["other"] = np.arange(6)
    # reference: the unpermuted types' centres, but listed in the order (2, 0, 1)
    order = np.array([2, 0, 1])
    reference = {k: v.mean(axis=0)[order] for k, v in draws.items()}
    restored = relabel(swapped, reference)
    np.testing.assert_array_equal(np.asarray(restored["transition"]), draws["transition"][:, order].astype(np.float32))
    np.testing.assert_array_equal(restored["other"], np.arange(6))


def test_relabel_greedy_above_exact_limit(rng):
    draws = _separated_draws(rng, 4, 5)
    perms = np.stack([rng.permutation(5) for _ in range(4)])
    perms[0] = np.arange(5)
    restored = relabel(_swap_half(draws, perms))
    np.testing.assert_array_equal(np.asarray(restored["start"]), draws["start"].astype(np.float32))


def test_permutations():
    assert permutations(3).shape == (6, 3) and permutations(3)[0].tolist() == [0, 1, 2]
    assert jax.numpy.asarray(permutations(1)).tolist() == [[0]]


# --- (d) the conjugate reference: splits with the parameters integrated out ------------------


def _ambiguous(seed, num_participants=10):
    """Two weakly different chains over 3 tokens, one sequence of 6 each: the split is uncertain."""
    rng = np.random.default_rng(seed)
    return _counts(rng, [_chain(1, 0.6, 3), _chain(2, 0.6, 3)], np.arange(num_participants) % 2, per=1, length=6)


def test_collapsed_log_joint_is_the_prior_average_of_the_likelihood(rng):
    counts = _counts(rng, [_chain(1, 0.7, 3), _chain(2, 0.7, 3)], [0, 1, 0], per=1, length=3)
    z = np.array([[0, 1, 0], [0, 0, 0], [1, 0, 1]])
    draws = _random_draws(rng, 400_000, 2, num_tokens=3)
    got = collapsed_log_joint(counts, z, 2)
    for row, value in zip(z, got):
        # p(counts, z) = E_prior[ prod_i w_{z_i} p(counts_i | type z_i) ], by Monte Carlo
        log_w = np.log(draws["weights"][:, row]).sum(1)
        per_type = (np.einsum("pv,dkv->dpk", counts.start, np.log(draws["start"]))
                    + np.einsum("puv,dkuv->dpk", counts.transitions, np.log(draws["transition"])))
        terms = log_w + per_type[:, np.arange(3), row].sum(1)
        estimate = np.log(np.mean(np.exp(terms - terms.max()))) + terms.max()
        assert abs(estimate - value) < 0.05, (row, estimate, value)
    assert got[0] == pytest.approx(got[2])  # swapping the labels changes nothing


def test_exact_co_assignment_refuses_too_many_assignments(rng):
    counts = _counts(rng, [_chain(1), _chain(2)], [0, 1] * 9, per=1, length=3)
    with pytest.raises(Exception, match="assignments"):
        exact_co_assignment(counts, 2)


def test_collapsed_gibbs_samples_the_exact_split_posterior():
    counts = _ambiguous(0, num_participants=6)
    exact = exact_co_assignment(counts, 2)
    runs = gibbs_assignments(counts, 2, np.zeros((2000, 6), int), seed=0, sweeps=20)
    got = (runs[:, :, None] == runs[:, None, :]).mean(0)
    np.testing.assert_allclose(got, exact, atol=0.04)
    # a chain that never moves (zero sweeps) keeps its start, far from the posterior
    still = gibbs_assignments(counts, 2, np.zeros((10, 6), int), seed=0, sweeps=0)
    assert np.all(still == 0) and np.abs(exact - 1).max() > 0.3


@pytest.mark.slow  # NUTS, 4 chains; the second CI step (make test-slow)
def test_nuts_from_gibbs_starts_matches_the_exact_co_assignment(key):
    counts = _ambiguous(1)
    exact = exact_co_assignment(counts, 2)
    iu = np.triu_indices(10, 1)
    assert exact[iu].min() < 0.5 and exact[iu].max() > 0.8  # the split is uncertain
    mcmc = MCMC(NUTS(mixture_model), num_warmup=300, num_samples=500, num_chains=4, chain_method="vectorized",
                progress_bar=False)
    mcmc.run(key, counts, num_types=2, init_params=initial_params(counts, 2, 4, seed=1))
    got = co_assignment(counts, mcmc.get_samples())
    assert np.abs(got - exact)[iu].max() < 0.05, np.abs(got - exact)[iu].max()


def test_initial_params_start_at_posterior_splits(rng):
    # two clear types: every chain's Gibbs split is the truth, so its start explains its types
    types = np.array([0, 1] * 6)
    counts = _counts(rng, [_chain(1), _chain(3)], types)
    init = initial_params(counts, 2, 3, seed=0)
    simplex = dist.biject_to(dist.constraints.simplex)
    for c in range(3):
        draw = {"weights": np.asarray(simplex(init["weights"][c]))[None],
                "start": np.asarray(simplex(init["start"][c]))[None],
                "transition": np.asarray(simplex(init["transition"][c]))[None]}
        assigned = np.asarray(type_probabilities(counts, draw))[0].argmax(1)
        assert _agreement(types, assigned) == len(types)
    with pytest.raises(Exception, match="sweeps"):
        initial_params(counts, 2, 3, sweeps=-1)
