"""Human types by hard EM over Markov chains (thesis Sec. 5.4): counts, likelihood, EM, BIC.

References are independent: hand counts, a per-step loop, numpy M-steps over every assignment.
Sequences come straight from numpy Markov chains; no task simulator is involved.
"""

import itertools

import jax.numpy as jnp
import numpy as np
import pytest

from coadapt.errors import ConvergenceWarning, ImpossibleObservation, InputError
from coadapt.logs import sessions_from_arrays
from coadapt.models.types_data import JointCounts, count_tokens, joint_counts, token_labels
from coadapt.models.types_em import (EMResult, bic, hard_em, m_step, num_parameters, select_num_types,
                                     type_log_likelihood, type_probabilities)
from coadapt.tasks import table_carrying

V = 8


# --- simulated demonstrations ------------------------------------------------------------------


def _chain(shift, stay=0.9, num_tokens=V):
    """Token ``u`` goes to ``u + shift`` with probability ``stay``, elsewhere uniformly."""
    matrix = np.full((num_tokens, num_tokens), (1 - stay) / (num_tokens - 1))
    matrix[np.arange(num_tokens), (np.arange(num_tokens) + shift) % num_tokens] = stay
    return matrix


def _simulate(rng, chains, types, per=3, lengths=(6, 12)):
    """``per`` sequences for each participant of ``types`` from ``chains[type]`` (uniform start)."""
    num_tokens = chains[0].shape[0]
    participant = np.repeat(np.arange(len(types)), per)
    size = rng.integers(lengths[0], lengths[1] + 1, participant.size)
    tokens = np.zeros((participant.size, size.max()), np.int64)
    for i, (p, n) in enumerate(zip(participant, size)):
        tokens[i, 0] = rng.integers(num_tokens)
        for j in range(1, n):
            tokens[i, j] = rng.choice(num_tokens, p=chains[types[p]][tokens[i, j - 1]])
    mask = np.arange(tokens.shape[1]) < size[:, None]
    return tokens, mask, participant


def _counts(rng, chains, types, **kw):
    tokens, mask, participant = _simulate(rng, chains, types, **kw)
    return count_tokens(tokens, mask, participant, len(types), chains[0].shape[0])


def _same_partition(a, b):
    a, b = np.asarray(a), np.asarray(b)
    return np.array_equal(a[:, None] == a[None], b[:, None] == b[None])


# --- joint_counts ------------------------------------------------------------------------------


def test_joint_counts_by_hand():
    task = table_carrying()  # H = R = 2: tokens 0, 1 human (cw, ccw), 2, 3 robot
    human = [[0, 1, 0, 1], [1, 1, 1, 1], [1, 0, 0, 1]]
    robot = [[1, 1, 0, 0], [0, 1, 0, 0], [0, 0, 1, 1]]  # padding holds valid junk
    mask = [[1, 1, 1, 0], [1, 1, 0, 0], [1, 1, 1, 1]]
    sessions = sessions_from_arrays(np.full((3, 4), 4), robot, human, mask, [0, 1, 0], task)
    counts = joint_counts(sessions, task)
    # p0: 0 3 1 3 0 2 and 1 2 0 2 0 3 1 3; p1: 1 2 1 3
    expected = {0: {(0, 3): 2, (3, 1): 2, (1, 3): 2, (3, 0): 1, (0, 2): 2, (1, 2): 1, (2, 0): 2},
                1: {(1, 2): 1, (2, 1): 1, (1, 3): 1}}
    transitions = np.zeros((2, 4, 4))
    for p, pairs in expected.items():
        for (u, v), n in pairs.items():
            transitions[p, u, v] = n
    np.testing.assert_array_equal(counts.transitions, transitions)
    np.testing.assert_array_equal(counts.start, [[1, 1, 0, 0], [0, 1, 0, 0]])
    np.testing.assert_array_equal(counts.sequences, [2, 1])
    assert counts.num_tokens == 4 and counts.num_participants == 2
    assert token_labels(task) == ("human:cw", "human:ccw", "robot:cw", "robot:ccw")


def test_joint_counts_refuses_bad_indices():
    task = table_carrying()
    sessions = sessions_from_arrays([[4]], [[2]], [[0]], [[True]], [0], task)
    with pytest.raises(InputError, match="robot_action index"):
        joint_counts(sessions, task)
    with pytest.raises(InputError, match="participant index"):
        count_tokens([[0, 1]], [[True, True]], [3], 2, 2)


# --- the likelihood ------------------------------------------------------------------------------


def test_type_log_likelihood_equals_a_step_loop(rng, x64):
    types = [0, 1, 0, 1, 1]
    tokens, mask, participant = _simulate(rng, [_chain(1, 0.6), _chain(3, 0.6)], types)
    counts = count_tokens(tokens, mask, participant, len(types), V)
    start = rng.dirichlet(np.ones(V), 3)
    transition = rng.dirichlet(np.ones(V), (3, V))
    expected = np.zeros((len(types), 3))
    for seq, real, p in zip(tokens, mask, participant):
        seq = seq[real]
        for k in range(3):
            expected[p, k] += np.log(start[k, seq[0]])
            for a, b in zip(seq[:-1], seq[1:]):
                expected[p, k] += np.log(transition[k, a, b])
    got = type_log_likelihood(counts, jnp.asarray(start), jnp.asarray(transition))
    assert got.dtype == jnp.float64
    np.testing.assert_allclose(np.asarray(got), expected, rtol=1e-12)


def test_zero_probability_gives_minus_inf_not_nan():
    counts = count_tokens([[0, 1], [0, 0]], [[True, True], [True, True]], [0, 1], 2, 2)
    ll = np.asarray(type_log_likelihood(counts, jnp.array([[1.0, 0.0]]), jnp.array([[[1.0, 0.0], [0.5, 0.5]]])))
    assert ll[0, 0] == -np.inf and ll[1, 0] == 0.0
    fit = hard_em(counts, 1, restarts=1, smoothing=0.0)  # plain counts: 0 -> 1 and 0 -> 0 both seen
    held_out = count_tokens([[1, 1]], [[True, True]], [0], 1, 2)  # 1 opens no sequence of the fit
    with pytest.raises(ImpossibleObservation, match="probability zero under every type"):
        type_probabilities(held_out, fit)


def test_long_sequences_stay_finite(rng, x64):
    types = [0, 1, 0, 1]
    tokens, mask, participant = _simulate(rng, [_chain(1), _chain(3)], types, per=1, lengths=(10_000, 10_000))
    counts = count_tokens(tokens, mask, participant, len(types), V)
    fit = hard_em(counts, 2, seed=0, restarts=4)
    ll = np.asarray(type_log_likelihood(counts, fit.start, fit.transition))
    assert np.all(np.isfinite(ll)) and np.isfinite(float(fit.log_likelihood))
    assert _same_partition(fit.assignment, types)
    seq = tokens[0]
    steps = np.asarray(fit.transition)[fit.assignment[0], seq[:-1], seq[1:]]
    assert np.prod(steps) == 0.0  # a product of probabilities underflows, the sum of logs does not
    reference = np.log(np.asarray(fit.start)[fit.assignment[0], seq[0]]) + np.log(steps).sum()
    np.testing.assert_allclose(ll[0, fit.assignment[0]], reference, rtol=1e-10)


# --- hard EM ---------------------------------------------------------------------------------------


def _np_classification(counts, z, num_types, smoothing):
    """Thesis Eq. 5.2 for assignment ``z`` with its smoothed M-step, in numpy float64."""
    with np.errstate(divide="ignore", invalid="ignore"):
        return _np_classification_terms(counts, z, num_types, smoothing)


def _np_classification_terms(counts, z, num_types, smoothing):
    total = 0.0
    for k in range(num_types):
        members = z == k
        if not members.any():
            continue
        start = counts.start[members].sum(0) + smoothing
        transition = counts.transitions[members].sum(0) + smoothing
        rows = transition.sum(1, keepdims=True)
        transition = np.where(rows > 0, transition / np.where(rows > 0, rows, 1), 1 / V)
        for p in np.flatnonzero(members):
            total += np.log(members.mean())
            total += np.sum(np.where(counts.start[p] > 0, counts.start[p] * np.log(start / start.sum()), 0))
            total += np.sum(np.where(counts.transitions[p] > 0, counts.transitions[p] * np.log(transition), 0))
    return total


@pytest.mark.parametrize("smoothing", [0.0, 0.1])
def test_hard_em_reaches_the_brute_force_optimum(rng, x64, smoothing):
    chains = [_chain(1, 0.3), _chain(2, 0.3)]  # barely separated: plain hard EM stalls about once in ten
    for _ in range(6):
        counts = _counts(rng, chains, [0, 0, 0, 1, 1, 1], per=2)
        best = max(_np_classification(counts, np.array(z), 2, smoothing) for z in itertools.product([0, 1], repeat=6))
        fit = hard_em(counts, 2, seed=int(rng.integers(2**31)), restarts=20, smoothing=smoothing)
        assert bool(fit.converged)
        np.testing.assert_allclose(float(fit.log_likelihood), best, rtol=1e-10)
        mine = _np_classification(counts, np.asarray(fit.assignment), 2, smoothing)
        np.testing.assert_allclose(float(fit.log_likelihood), mine, rtol=1e-10)


def test_plain_hard_em_stops_at_a_fixed_point(rng, x64):
    counts = _counts(rng, [_chain(1, 0.3), _chain(2, 0.3)], [0, 0, 0, 0, 1, 1, 1, 1])
    fit = hard_em(counts, 2, seed=3, refine=False)
    start, transition, weights = m_step(counts, fit.assignment, 2)
    scores = np.asarray(type_log_likelihood(counts, start, transition)) + np.log(np.asarray(weights))
    own = scores[np.arange(8), fit.assignment]
    assert bool(fit.converged) and np.all(own >= scores.max(axis=1))  # nobody would move
    refined = hard_em(counts, 2, seed=3)
    assert float(refined.log_likelihood) >= float(fit.log_likelihood) - 1e-9


def test_recovers_the_partition_and_bic_picks_two(rng):
    types = np.repeat([0, 1], 9)
    rng.shuffle(types)
    counts = _counts(rng, [_chain(1), _chain(3)], types)  # 18 participants x 3 sequences of 6-12 tokens
    fit = hard_em(counts, 2, seed=1)
    assert isinstance(fit, EMResult) and bool(fit.converged) and fit.num_nonempty == 2
    assert _same_partition(fit.assignment, types)
    np.testing.assert_allclose(np.asarray(fit.weights), [0.5, 0.5])
    np.testing.assert_allclose(np.asarray(fit.transition).sum(-1), 1.0, rtol=1e-5)
    chosen, criterion = select_num_types(counts, k_max=5, seed=2)
    assert sorted(criterion) == [1, 2, 3, 4, 5]
    assert chosen.num_types == 2 and max(criterion, key=criterion.get) == 2
    assert _same_partition(chosen.assignment, types)
    probs = np.asarray(type_probabilities(counts, chosen))
    np.testing.assert_allclose(probs.sum(1), 1.0, rtol=1e-5)
    assert np.all(probs[np.arange(18), chosen.assignment] > 0.99)


def test_fixed_weights_are_the_thesis_e_step(rng):
    types = np.repeat([0, 1], 6)
    counts = _counts(rng, [_chain(1), _chain(3)], types)
    fit = hard_em(counts, 2, seed=0, mixing_weights=False, smoothing=0.0)
    assert _same_partition(fit.assignment, types)
    np.testing.assert_allclose(np.asarray(fit.weights), [0.5, 0.5])
    assert num_parameters(2, V, mixing_weights=False) == 2 * V * (V - 1) + 2 * (V - 1)  # transitions, starts
    assert num_parameters(2, V) == num_parameters(2, V, mixing_weights=False) + 1
    expected = float(fit.log_likelihood) - num_parameters(2, V, mixing_weights=False) / 2 * np.log(36)
    assert bic(counts, fit, mixing_weights=False) == pytest.approx(expected)  # n = 12 x 3 sequences
    assert bic(counts, fit, sample_size=12, mixing_weights=False) > expected


def test_reproducible_and_canonically_labelled(rng):
    types = np.array([1, 1, 0, 1, 0, 1, 1, 0, 1, 1])  # seven of type 1, three of type 0
    counts = _counts(rng, [_chain(1), _chain(3)], types)
    a = hard_em(counts, 2, seed=5)
    b = hard_em(counts, 2, seed=5)
    c = hard_em(counts, 2, seed=6, init="random")
    for x, y in zip(a, b):
        np.testing.assert_array_equal(np.asarray(x), np.asarray(y))
    np.testing.assert_array_equal(a.assignment, c.assignment)
    np.testing.assert_array_equal(a.assignment, 1 - types)  # the larger type is labelled 0
    assert a.restart_log_likelihood.shape == (20,)
    start, transition, weights = m_step(counts, a.assignment, 2)
    np.testing.assert_allclose(np.asarray(transition), np.asarray(a.transition), rtol=1e-6)


def test_identical_participants_drop_the_spare_type():
    tokens = np.tile([0, 1, 2, 3, 0, 1], (6, 1))
    counts = count_tokens(tokens, np.ones_like(tokens, bool), np.arange(6), 6, 4)
    fit = hard_em(counts, 2, seed=0, restarts=3)
    assert bool(fit.converged) and int(fit.reseeds) == 1
    assert fit.num_nonempty == 1 and fit.weights.tolist() == [1.0, 0.0]
    np.testing.assert_array_equal(fit.assignment, 0)


def test_the_cap_on_iterations_is_reported(rng):
    counts = _counts(rng, [_chain(1), _chain(3)], np.repeat([0, 1], 9))
    with pytest.warns(ConvergenceWarning, match="no fixed point"):
        fit = hard_em(counts, 2, seed=0, init="random", max_iterations=1, refine=False)
    assert not bool(fit.converged) and int(fit.iterations) == 1


def test_bad_arguments_are_input_errors():
    counts = JointCounts(np.ones((3, 2)), np.ones((3, 2, 2)), np.ones(3), 2)
    for kwargs in ({"num_types": 4}, {"num_types": 0}, {"num_types": 2, "smoothing": -1.0},
                   {"num_types": 2, "init": "kmeans"}, {"num_types": 2, "restarts": 0}):
        with pytest.raises(InputError):
            hard_em(counts, **kwargs)
    with pytest.raises(InputError):
        select_num_types(counts, k_max=2, k_min=3)
