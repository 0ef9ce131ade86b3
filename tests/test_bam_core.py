import itertools

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from coadapt.logs import sessions_from_arrays
from coadapt.models import bam
from coadapt.robots import fixed_robot, follow_robot
from coadapt.tasks import simulate, table_carrying


def brute_dominant(modes, preferred):
    """SPEC section 3 by hand: most frequent, ties to the most recent, empty -> preferred."""
    modes = [m for m in modes if m >= 0]
    if not modes:
        return preferred
    counts = {m: modes.count(m) for m in set(modes)}
    best = max(counts.values())
    tied = {m for m, c in counts.items() if c == best}
    for m in reversed(modes):
        if m in tied:
            return m


@pytest.mark.parametrize("k", [1, 2, 3, 4])
def test_dominant_modes_matches_brute_force(k):
    for hist in itertools.product([-1, 0, 1, 2], repeat=k):
        # a real history fills from the right: empties only on the left
        if any(h == -1 for h in hist) and list(hist) != sorted(hist, key=lambda v: v != -1):
            continue
        got = int(bam._dominant(jnp.array(hist), 3, 1))
        assert got == brute_dominant(list(hist), 1), hist


def test_action_probs_equation():
    p = np.asarray(bam.action_probs(0.3, 0.1, 1, 0, 2))
    np.testing.assert_allclose(p, [0.9 * 0.3 + 0.05, 0.9 * 0.7 + 0.05], rtol=1e-6)
    # same mode: alpha has no effect
    np.testing.assert_allclose(bam.action_probs(0.9, 0.1, 0, 0, 3), [0.9 + 0.1 / 3, 0.1 / 3, 0.1 / 3], rtol=1e-6)
    alphas = jnp.linspace(0, 1, 7)
    np.testing.assert_allclose(bam.action_probs(alphas, 0.2, 1, 0, 2).sum(-1), 1.0, rtol=1e-6)


def test_features_match_hand_computation():
    task = table_carrying()
    # robot always cw (0); human: ccw, ccw, cw, ccw
    s = sessions_from_arrays([[4, 4, 4, 5]], [[0, 0, 0, 0]], [[1, 1, 0, 1]], [[True] * 4], [0], task)
    f3 = bam.features(s, task, k=3)
    # step 0 empty -> preferred (goal2/ccw) for both; then m_r = goal1 (cw)
    assert f3.robot_mode_action.tolist() == [[1, 0, 0, 0]]
    # human modes: [] -> ccw; [ccw] -> ccw; [ccw, ccw] -> ccw; [ccw, ccw, cw] -> ccw
    assert f3.human_mode_action.tolist() == [[1, 1, 1, 1]]
    f1 = bam.features(s, task, k=1)
    assert f1.human_mode_action.tolist() == [[1, 1, 1, 0]]


def test_class_counts_agree_with_step_loglik(key):
    task = table_carrying()
    params = bam.Params.create(alpha=jax.random.uniform(key, (7,)), eps=0.1)
    logs, _ = simulate(task, fixed_robot(task), bam.human_policy(task, 3), params, key, num_sessions=2)
    f = bam.features(logs, task, k=3)
    counts = bam.class_counts(f)
    alpha = jnp.linspace(0.1, 0.9, 7)
    per_step = bam.log_likelihood_steps(alpha, 0.1, f)
    by_participant = jax.ops.segment_sum(per_step.sum(1), f.participant, num_segments=7)
    via_counts = (counts * bam.class_log_probs(alpha, 0.1, 2)).sum(-1)
    np.testing.assert_allclose(by_participant, via_counts, rtol=1e-5)


def test_simulator_features_are_the_logs_features(key):
    """The simulator's human and the log features use the same history: replaying the
    simulated logs gives steps whose actions are always possible under eps = 0."""
    task = table_carrying()
    params = bam.Params.create(alpha=jnp.array([0.0, 1.0, 1.0, 0.0]), eps=0.0)
    logs, out = simulate(task, follow_robot(task), bam.human_policy(task, 2), params, key, num_sessions=2)
    f = bam.features(logs, task, k=2)
    ll = bam.log_likelihood_steps(params.alpha, 0.0, f)
    assert np.all(np.isfinite(np.asarray(ll)))


def test_belief_update_matches_bayes_by_hand():
    grid = jnp.array([0.0, 0.25, 0.5, 0.75, 1.0])
    prior = np.full(5, 0.2)
    lb = jnp.log(prior)
    steps = [(1, 0, 1), (1, 0, 0), (0, 0, 0), (1, 0, 1)]
    post = prior.copy()
    for mh, mr, a in steps:
        lb = bam.belief_update(lb, grid, 0.05, mh, mr, a, num_actions=2)
        lik = np.array([np.asarray(bam.action_probs(g, 0.05, mh, mr, 2))[a] for g in np.asarray(grid)])
        post = post * lik / (post * lik).sum()
        np.testing.assert_allclose(np.exp(lb), post, atol=1e-6)


def test_fixed_robot_against_adaptive_and_stubborn(key):
    task = table_carrying()
    params = bam.Params.create(alpha=[0.0, 1.0], eps=0.0)
    _, out = simulate(task, fixed_robot(task), bam.human_policy(task, 3), params, key)
    assert out.final_state.tolist() == [[4], [10]]
    # the adaptive human: one step at empty history (ccw vs cw, stays), then 6 steps to Goal 1
    np.testing.assert_allclose(out.discounted_return[1, 0], 10 * 0.95**6, rtol=1e-6)


def test_mode_oscillation_k1_vs_k3():
    """BAM paper Fig. 6: after an oscillation, the human returns to their own mode. With
    k = 1 that looks like adapting to the robot's last mode (belief moves toward adaptive);
    with k = 3 it is recognised as insisting (belief moves toward non-adaptive)."""
    task = table_carrying()
    robot, human = [0, 0, 1, 0], [1, 1, 0, 1]  # cw = 0 (Goal 1), ccw = 1 (Goal 2)
    s = sessions_from_arrays([[4] * 4], [robot], [human], [[True] * 4], [0], task)
    grid = jnp.array([0.0, 0.25, 0.5, 0.75, 1.0])
    mean_shift = {}
    for k in (1, 3):
        f = bam.features(s, task, k)
        lb = jnp.log(jnp.full(5, 0.2))
        means = []
        for t in range(4):
            lb = bam.belief_update(lb, grid, 0.05, f.human_mode_action[0, t], f.robot_mode_action[0, t], human[t], num_actions=2)
            means.append(float(jnp.exp(lb) @ grid))
        mean_shift[k] = means[3] - means[2]
    assert mean_shift[1] > 0.05
    assert mean_shift[3] < -0.05
