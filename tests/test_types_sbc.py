"""SBC of the types mixture: the simulator against brute force, label invariance, the vmapped pipeline.

The slow test is the calibration itself: uniform ranks for the right model, and a negative
control (data from ``Dirichlet(10)`` rows fitted with the ``Dirichlet(1)`` model) that must fail.
"""

import itertools

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from jaxtyping import Array, Float, Int

from coadapt.errors import InputError
from coadapt.inference import SBCResult
from coadapt.inference.sbc_types import (QUANTITIES, entropy_rate, heldout_counts, invariant_quantities, sample_chain,
                                         sequence_counts, simulate_types, types_reliability, types_sbc)
from coadapt.models.types_data import count_tokens
from coadapt.models.types_mixture import participant_log_likelihood, type_probabilities


def _draws(rng, num_draws, num_types=2, num_tokens=3):
    a = np.ones(num_tokens)
    return {"weights": jnp.asarray(rng.dirichlet(np.ones(num_types), num_draws), jnp.float32),
            "start": jnp.asarray(rng.dirichlet(a, (num_draws, num_types)), jnp.float32),
            "transition": jnp.asarray(rng.dirichlet(a, (num_draws, num_types, num_tokens)), jnp.float32)}


# --- the simulator ------------------------------------------------------------------------


def test_sample_chain_has_the_chains_path_probabilities():
    """Empirical frequencies of all V^L paths (V = 3, L = 3) match ``start * T * T`` exactly enumerated."""
    start = np.array([0.5, 0.0, 0.5])
    t = np.array([[0.1, 0.6, 0.3], [0.0, 0.2, 0.8], [0.7, 0.3, 0.0]])
    n = 40_000
    u = jax.random.uniform(jax.random.PRNGKey(3), (n, 3))
    paths = np.asarray(jax.jit(jax.vmap(sample_chain, in_axes=(0, None, None)))(u, jnp.asarray(start, jnp.float32),
                                                                               jnp.asarray(t, jnp.float32)))
    freq = np.bincount(paths @ np.array([9, 3, 1]), minlength=27) / n
    exact = np.array([start[a] * t[a, b] * t[b, c] for a, b, c in itertools.product(range(3), repeat=3)])
    assert np.all(freq[exact == 0] == 0)  # zero-probability steps are never drawn
    assert np.all(np.abs(freq - exact) <= 4 * np.sqrt(exact * (1 - exact) / n)), np.abs(freq - exact).max()


def test_sequence_counts_equal_count_tokens(rng):
    tokens = rng.integers(0, 4, (3, 7))
    start, transitions = sequence_counts(jnp.asarray(tokens), 4)
    ref = count_tokens(tokens, np.ones_like(tokens, bool), np.zeros(3, int), 1, 4)
    np.testing.assert_array_equal(np.asarray(start), ref.start[0])
    np.testing.assert_array_equal(np.asarray(transitions), ref.transitions[0])


@pytest.fixture(scope="module")
def sim():
    """200 replications of 30 participants x 3 sequences x 8 tokens, sparse rows (Dirichlet(0.3))."""
    return simulate_types(jax.random.PRNGKey(0), num_replications=200, num_types=2, num_tokens=4, num_participants=30,
                          num_sequences=3, length=8, concentration=0.3)


def test_simulate_types_shapes_and_counts(sim):
    assert isinstance(sim.weights, Float[Array, "200 2"]) and isinstance(sim.transition, Float[Array, "200 2 4 4"])
    assert isinstance(sim.types, Int[Array, "200 30"]) and isinstance(sim.tokens, Int[Array, "200 30 3 8"])
    np.testing.assert_allclose(np.asarray(sim.transition).sum(-1), 1.0, atol=1e-5)
    assert np.all(np.asarray(sim.start_counts).sum(-1) == 3)
    assert np.all(np.asarray(sim.transition_counts).sum((-2, -1)) == 3 * 7)
    # the counts are count_tokens' on the same tokens, and every pair seen has positive probability under its type
    for r in range(5):
        tok = np.asarray(sim.tokens[r]).reshape(90, 8)
        ref = count_tokens(tok, np.ones_like(tok, bool), np.repeat(np.arange(30), 3), 30, 4)
        np.testing.assert_array_equal(np.asarray(sim.start_counts[r]), ref.start)
        np.testing.assert_array_equal(np.asarray(sim.transition_counts[r]), ref.transitions)
        own = np.asarray(sim.transition[r])[np.asarray(sim.types[r])]  # [P, V, V]
        assert np.all(own[ref.transitions > 0] > 0)


def test_types_follow_the_weights(sim):
    share = np.asarray(sim.types == 1).mean(1)
    w = np.asarray(sim.weights[:, 1])
    assert np.abs(share - w).max() < 4 * 0.5 / np.sqrt(30) and np.corrcoef(share, w)[0, 1] > 0.9


def test_prior_draws_have_the_dirichlet_moments(sim):
    """Dirichlet(0.3) over 4 tokens: mean 1/4, variance (1/4)(3/4) / (4 * 0.3 + 1)."""
    t = np.asarray(sim.transition).reshape(-1, 4)
    assert np.abs(t.mean(0) - 0.25).max() < 0.03
    np.testing.assert_allclose(t.var(0), 0.25 * 0.75 / 2.2, rtol=0.2)
    w = np.asarray(sim.weights[:, 0])  # Dirichlet(1, 1): uniform
    assert abs(w.mean() - 0.5) < 0.06 and abs(w.var() - 1 / 12) < 0.02


# --- label-invariant quantities -----------------------------------------------------------


def test_entropy_rate_of_a_two_state_chain():
    a, b = 0.3, 0.6  # p(0 -> 1), p(1 -> 0); stationary (b, a) / (a + b)
    h = lambda p: -(p * np.log(p) + (1 - p) * np.log(1 - p))  # noqa: E731
    exact = (b * h(a) + a * h(b)) / (a + b)
    t = jnp.array([[1 - a, a], [b, 1 - b]])
    assert abs(float(entropy_rate(t)) - exact) < 1e-5


def test_quantities_match_their_definitions_and_ignore_the_labels(rng):
    counts = count_tokens(rng.integers(0, 3, (8, 6)), np.ones((8, 6), bool), np.repeat(np.arange(4), 2), 4, 3)
    draws = _draws(rng, 5)
    q = invariant_quantities(counts, draws, heldout_counts(3))
    assert set(q) == set(QUANTITIES)
    w, s, t = (np.asarray(draws[k], np.float64) for k in ("weights", "start", "transition"))
    np.testing.assert_allclose(q["max_weight"], w.max(1), rtol=1e-6)
    np.testing.assert_allclose(q["marginal_start[0]"], (w * s[:, :, 0]).sum(1), rtol=1e-5)
    np.testing.assert_allclose(q["marginal_transition[1,2]"], (w * t[:, :, 1, 2]).sum(1), rtol=1e-5)
    pt = type_probabilities(counts, draws)
    np.testing.assert_allclose(q["co_type[1]"], (np.asarray(pt)[:, 1] * np.asarray(pt)[:, 0]).sum(-1), rtol=1e-5)
    np.testing.assert_allclose(q["log_likelihood"], np.asarray(participant_log_likelihood(counts, draws)).sum(1),
                               rtol=1e-5)
    held = np.log((w * s[:, :, 0] * t[:, :, 0, 1] * t[:, :, 1, 2] * t[:, :, 2, 0]).sum(1))  # the sequence 0 1 2 0
    np.testing.assert_allclose(invariant_quantities(counts, draws, heldout_counts(3, length=4))["heldout_log_likelihood"],
                               held, rtol=1e-5)
    # stationary distribution by power iteration, entropy rate weighted by w
    rate = np.zeros_like(w)
    for d, k in itertools.product(range(5), range(2)):
        pi = np.linalg.matrix_power(t[d, k], 200)[0]
        rate[d, k] = -(pi[:, None] * t[d, k] * np.log(t[d, k])).sum()
    np.testing.assert_allclose(q["entropy_rate"], (w * rate).sum(1), rtol=1e-4)
    swapped = {k: v[:, ::-1] for k, v in draws.items()}  # the other labelling of every draw
    q2 = invariant_quantities(counts, swapped, heldout_counts(3))
    for name in QUANTITIES:
        np.testing.assert_allclose(q2[name], q[name], rtol=1e-5, atol=1e-6, err_msg=name)


# --- the pipeline -------------------------------------------------------------------------


def test_types_sbc_runs_vmapped_with_ranks_in_range():
    """The docstring example's sizes (one compiled program for both when they share a process)."""
    r = types_sbc(num_replications=8, num_participants=6, num_sequences=2, length=6, warmup=40, draws=20, seed=1)
    assert isinstance(r, SBCResult) and set(r.ranks) == set(QUANTITIES) and r.num_draws == 20
    for name in QUANTITIES:
        assert r.ranks[name].shape == (8,) and r.truth[name].shape == (8,)
        assert 0 <= r.ranks[name].min() and r.ranks[name].max() <= 20
        assert 0.0 <= r.chi2_p[name] <= 1.0 and 0.0 <= r.ks_p[name] <= 1.0
    assert np.all((r.truth["max_weight"] >= 0.5) & (r.truth["max_weight"] <= 1.0))
    assert np.all(np.isfinite(r.truth["log_likelihood"]))


def test_types_sbc_refuses_bad_sizes():
    with pytest.raises(InputError):
        types_sbc(num_replications=0)
    with pytest.raises(InputError):
        types_sbc(num_types=1)
    with pytest.raises(InputError):
        types_sbc(num_tokens=2)


@pytest.mark.slow
def test_types_sbc_is_calibrated_and_the_wrong_prior_fails():
    """150 replications of 12 participants x 3 sequences x 10 tokens (K = 2, V = 4), 100 draws each.

    The right model (the pipeline's default ``Dirichlet(1)`` rows and weights) must have its
    smallest p-value over 8 quantities x 2 tests above 0.01. The 16 p-values are not
    independent (the chi-square and KS tests read the same ranks, the quantities are
    correlated), and by Bonferroni a calibrated fit fails this with probability at most
    16 x 0.01; the seed is fixed, so the test is deterministic, and a failure with another
    seed is a reason to look, not proof of a bug.

    The negative control draws the chains' rows from ``Dirichlet(10)`` (near uniform) and fits
    the same ``Dirichlet(1)`` model (the same compiled sampler): the fit spreads the rows
    out, so the true entropy rate sits at the top of the posterior draws.
    """
    good = types_sbc(num_replications=150, warmup=150, draws=100, thin=1, seed=0)
    assert good.min_p() > 0.01, (good.chi2_p, good.ks_p)
    wrong = types_sbc(num_replications=150, warmup=150, draws=100, thin=1, concentration=10.0, fit_concentration=1.0,
                      seed=0)
    assert wrong.min_p() < 1e-3, (wrong.chi2_p, wrong.ks_p)
    assert max(wrong.chi2_p["entropy_rate"], wrong.ks_p["entropy_rate"]) < 1e-6
    assert np.mean(wrong.ranks["entropy_rate"] > 90) > 0.5  # the truth above 90 of the 100 draws, most of the time


def _miscalibrated_bins(p_same, same, num_replications, rng, draws=400):
    """Bins of the likelier forecast whose mean p lies outside 3 bootstrap sd (over replications) of the share right."""
    p = np.maximum(p_same, 1 - p_same).reshape(num_replications, -1)
    right = ((p_same > 0.5) == same).reshape(num_replications, -1)
    edges = [0.5, 0.7, 0.9, 1.0001]
    bad = []
    for lo, hi in zip(edges[:-1], edges[1:]):
        inside = (p >= lo) & (p < hi)
        share = lambda idx: right[idx][inside[idx]].mean()  # noqa: E731
        boot = [share(rng.integers(0, num_replications, num_replications)) for _ in range(draws)]
        all_ = np.arange(num_replications)
        if abs(share(all_) - p[inside].mean()) > 3 * np.std(boot):
            bad.append((lo, hi))
    return bad


@pytest.mark.slow  # about a minute; the second CI step (make test-slow)
def test_types_reliability_is_calibrated_and_an_overconfident_forecast_is_not():
    r = types_reliability(num_replications=150, num_participants=12, length=8, warmup=300, draws=300, seed=3)
    rng = np.random.default_rng(0)
    assert _miscalibrated_bins(r.p_same, r.same, 150, rng) == []
    # the negative control: the same forecasts pushed towards 0 and 1 (odds cubed)
    odds = (r.p_same / np.clip(1 - r.p_same, 1e-12, None)) ** 3
    assert len(_miscalibrated_bins(odds / (1 + odds), r.same, 150, rng)) >= 2
