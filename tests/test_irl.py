"""Inverse RL (coadapt.models.irl) and the rewards per place-and-drill type (coadapt.models.drill_rewards).

References are independent of the code under test: NumPy float64 policy enumeration, a NumPy
soft value iteration, forward propagation of state distributions, finite differences, and a
brute-force nearest point over every subset of a point set. On place-and-drill, a decision
step *matches* when the demonstrated robot action is among the optimal actions of the learned
reward (``Q`` within 1e-6 of the best): demonstrators pick holes in a random order, so several
actions can be optimal; `MatchReport.unique_rate` says how often just one is.
"""

import itertools
import warnings

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from jaxtyping import Array, Bool, Float

from coadapt.errors import ConvergenceWarning, InputError
from coadapt.models import drill_rewards as dr
from coadapt.models import irl
from coadapt.tasks import place_and_drill, simulate_demonstrations
from coadapt.tasks.decisions import decision_steps, decisions
from coadapt.tasks.drill import ROBOT_ACTIONS

# --- tiny MDPs and their NumPy float64 twins ---------------------------------------------------


def _random_mdp(rng, num_s=3, num_a=2, num_f=2, gamma=0.9):
    """States 0 .. S-2 live, the last terminal; action 1 invalid in state 1."""
    p = rng.dirichlet(np.ones(num_s), size=(num_s, num_a))
    phi = rng.normal(size=(num_s, num_a, num_f))
    valid = np.ones((num_s, num_a), bool)
    valid[1, 1] = False
    terminal = np.zeros(num_s, bool)
    terminal[-1] = True
    initial = rng.dirichlet(np.ones(num_s))
    return irl.FiniteMDP(p, phi, gamma, initial, terminal, valid)


def _np_reward(mdp, w):
    r = np.einsum("saf,f->sa", np.asarray(mdp.features, np.float64), np.asarray(w, np.float64))
    return np.where(np.asarray(mdp.terminal)[:, None], 0.0, r)


def _np_policy_value(mdp, w, actions):
    """``V^pi`` of a deterministic policy by a float64 linear solve (terminal rows zero)."""
    p = np.asarray(mdp.transition, np.float64)
    live = ~np.asarray(mdp.terminal)
    s = np.arange(p.shape[0])
    p_pi = p[s, actions] * live[:, None]
    r_pi = _np_reward(mdp, w)[s, actions] * live
    return np.linalg.solve(np.eye(len(s)) - float(mdp.discount) * p_pi, r_pi)


def _np_soft_vi(mdp, w, sweeps=5000):
    p = np.asarray(mdp.transition, np.float64)
    r = _np_reward(mdp, w)
    valid, live = np.asarray(mdp.valid), ~np.asarray(mdp.terminal)
    v = np.zeros(p.shape[0])
    for _ in range(sweeps):
        q = r + float(mdp.discount) * p @ v
        m = np.where(valid, q, -np.inf).max(axis=1)
        v = np.where(live, m + np.log(np.where(valid, np.exp(q - m[:, None]), 0.0).sum(axis=1)), 0.0)
    q = r + float(mdp.discount) * p @ v
    return q, v, np.where(valid & live[:, None], np.exp(q - v[:, None]), 0.0)


def _chain_mdp():
    """0 -> 1 -> 2 (terminal) by "go" (feature 1); "stay" keeps the state (feature 0)."""
    p = np.zeros((3, 2, 3))
    p[0, 0, 1] = p[1, 0, 2] = p[2, :, 2] = 1.0
    p[0, 1, 0] = p[1, 1, 1] = 1.0
    phi = np.zeros((3, 2, 2))
    phi[:2, 0, 0] = 1.0
    phi[:2, 1, 1] = 1.0
    return irl.FiniteMDP(p, phi, 0.8, np.array([1.0, 0.0, 0.0]), np.array([False, False, True]), np.ones((3, 2), bool))


def _chain_demos():
    """Go, go; stay once then go, go; go, stay, go: every action seen, every row ends in state 2."""
    return irl.Trajectories(np.array([[0, 1, 0, 0], [0, 0, 1, 0], [0, 1, 1, 0]]),
                            np.array([[0, 0, 0, 0], [1, 0, 0, 0], [0, 1, 0, 0]]),
                            np.array([[True, True, False, False], [True, True, True, False], [True, True, True, False]]))


# --- value iteration, soft value iteration, visitation ------------------------------------------


def test_value_iteration_equals_the_best_of_every_deterministic_policy(rng, x64):
    for _ in range(3):
        mdp = _random_mdp(rng)
        w = rng.normal(size=2)
        choices = [np.flatnonzero(row) for row in np.asarray(mdp.valid)]
        values = np.stack([_np_policy_value(mdp, w, np.array(a)) for a in itertools.product(*choices)])
        best = values.max(axis=0)  # one policy is optimal in every state at once
        out = irl.value_iteration(mdp, w, tol=1e-12)
        assert isinstance(out.q, Float[Array, "3 2"]) and isinstance(out.converged, Bool[Array, ""])
        np.testing.assert_allclose(out.v, best, atol=1e-9)
        greedy = np.argmax(np.asarray(out.policy), axis=1)
        np.testing.assert_allclose(_np_policy_value(mdp, w, greedy), best, atol=1e-9)
        assert np.isneginf(out.q[1, 1]) and float(out.v[2]) == 0.0


def test_value_iteration_float32_within_1e_4(rng):
    mdp = _random_mdp(rng)
    w = rng.normal(size=2)
    choices = [np.flatnonzero(row) for row in np.asarray(mdp.valid)]
    best = np.stack([_np_policy_value(mdp, w, np.array(a)) for a in itertools.product(*choices)]).max(axis=0)
    mdp32 = mdp._replace(transition=mdp.transition.astype(np.float32), features=mdp.features.astype(np.float32),
                         initial=mdp.initial.astype(np.float32))
    out = irl.value_iteration(mdp32, w.astype(np.float32))
    assert out.v.dtype == jnp.float32
    np.testing.assert_allclose(out.v, best, atol=1e-4)


def test_soft_value_iteration_matches_numpy(rng, x64):
    mdp = _random_mdp(rng, num_a=3)
    w = rng.normal(size=2)
    q_ref, v_ref, pi_ref = _np_soft_vi(mdp, w)
    out = irl.soft_value_iteration(mdp, w, tol=1e-13)
    assert bool(out.converged)
    np.testing.assert_allclose(out.v, v_ref, atol=1e-10)
    valid = np.asarray(mdp.valid) & ~np.asarray(mdp.terminal)[:, None]
    np.testing.assert_allclose(np.where(valid, out.q, 0.0), np.where(valid, q_ref, 0.0), atol=1e-10)
    assert (np.asarray(out.q)[-1] == 0).all()  # terminal: zero reward, nothing follows
    np.testing.assert_allclose(out.policy[:-1], pi_ref[:-1], atol=1e-10)
    np.testing.assert_allclose(out.policy.sum(axis=1), 1.0, atol=1e-12)


def test_visitation_equals_forward_propagation(rng, x64):
    mdp = _random_mdp(rng, num_a=3, num_f=3)
    valid, live = np.asarray(mdp.valid), ~np.asarray(mdp.terminal)
    pi = rng.dirichlet(np.ones(3), size=3) * valid
    pi /= pi.sum(axis=1, keepdims=True)
    p = np.asarray(mdp.transition)
    dist, d = np.asarray(mdp.initial, np.float64), np.zeros(3)
    for t in range(800):  # sum_t gamma^t P(s_t = s), nothing leaves the terminal state
        d += float(mdp.discount) ** t * dist
        dist = np.einsum("s,sa,sat->t", dist * live, pi, p)
    out = irl.visitation(mdp, pi)
    np.testing.assert_allclose(out.state, d, atol=1e-12)
    sa = d[:, None] * pi * live[:, None]
    np.testing.assert_allclose(out.state_action, sa, atol=1e-12)
    np.testing.assert_allclose(out.features, np.einsum("sa,saf->f", sa, mdp.features), atol=1e-12)
    # mu . w is the policy's value from the start distribution (a deterministic policy)
    w = rng.normal(size=3)
    actions = np.array([2, 0, 1])
    value = np.asarray(mdp.initial) @ _np_policy_value(mdp, w, actions)
    np.testing.assert_allclose(irl.visitation(mdp, actions).features @ w, value, atol=1e-12)


def test_batches_do_not_interfere_and_nothing_recompiles(rng):
    mdp = irl.check_mdp(_random_mdp(rng))
    weights = jnp.asarray(rng.normal(size=(4, 2)), jnp.float32)
    batched = jax.vmap(lambda w: irl.soft_value_iteration(mdp, w).v)(weights)
    for w, v in zip(weights, batched):
        np.testing.assert_allclose(irl.soft_value_iteration(mdp, w).v, v, atol=1e-5)
    size = irl._soft_jit._cache_size()
    irl.soft_value_iteration(mdp, weights[0] + 1.0, max_iterations=77)  # new weights, new cap: same program
    assert irl._soft_jit._cache_size() == size


# --- maximum entropy IRL ------------------------------------------------------------------------


def test_maxent_gradient_agrees_with_jax_grad_and_finite_differences(rng, x64):
    mdp = _random_mdp(rng, gamma=0.85)  # the chain MDP's shapes: the programs compiled here serve the next tests
    w = rng.normal(size=2)
    mu = rng.uniform(0.5, 2.0, size=2)
    direction = rng.normal(size=mdp.transition.shape)

    def objective(w, t, gamma, l2):  # also moves the transitions along `direction` and the discount
        moved = mdp._replace(transition=mdp.transition + t * direction, discount=gamma)
        return irl.maxent_objective(moved, w, mu, l2=l2, tol=1e-14)

    h = 1e-5
    for l2 in (0.0, 0.3):
        auto_w, auto_t, auto_g = jax.grad(objective, argnums=(0, 1, 2))(jnp.asarray(w), 0.0, 0.85, l2)
        analytic = irl.maxent_gradient(mdp, w, mu, l2=l2, tol=1e-14)
        fd = np.array([(objective(w + h * e, 0.0, 0.85, l2) - objective(w - h * e, 0.0, 0.85, l2)) / (2 * h)
                       for e in np.eye(2)])
        np.testing.assert_allclose(auto_w, analytic, atol=1e-10)
        np.testing.assert_allclose(auto_w, fd, atol=1e-7)
        # the custom VJP also gives the derivatives in the transitions and the discount
        np.testing.assert_allclose(auto_t, (objective(w, h, 0.85, l2) - objective(w, -h, 0.85, l2)) / (2 * h), atol=1e-7)
        np.testing.assert_allclose(auto_g, (objective(w, 0.0, 0.85 + h, l2) - objective(w, 0.0, 0.85 - h, l2)) / (2 * h),
                                   atol=1e-7)


def test_dual_is_the_demonstrations_log_likelihood_when_transitions_are_deterministic(rng, x64):
    mdp, demos = _chain_mdp(), _chain_demos()
    mdp = mdp._replace(initial=irl.initial_distribution(3, demos))
    mu = irl.empirical_feature_expectations(mdp, demos)
    by_hand = np.zeros(2)  # Eq. 5.5 step by step
    for s_row, a_row, m_row in zip(*demos):
        for t, (s, a, m) in enumerate(zip(s_row, a_row, m_row)):
            by_hand += m * 0.8 ** t * np.asarray(mdp.features)[s, a]
    np.testing.assert_allclose(mu, by_hand / 3, atol=1e-12)
    for w in (np.zeros(2), rng.normal(size=2)):
        ll = irl.demo_log_likelihood(mdp, w, demos, tol=1e-14)
        np.testing.assert_allclose(ll, irl.maxent_objective(mdp, w, mu, tol=1e-14), atol=1e-10)
        grad_ll = jax.grad(lambda v: irl.demo_log_likelihood(mdp, v, demos, tol=1e-14))(jnp.asarray(w))
        np.testing.assert_allclose(grad_ll, irl.maxent_gradient(mdp, w, mu, tol=1e-14), atol=1e-9)


def test_maxent_matches_the_feature_expectations(x64):
    mdp, demos = _chain_mdp(), _chain_demos()
    mdp = mdp._replace(initial=irl.initial_distribution(3, demos))
    out = irl.maxent_irl(mdp, demos, gtol=1e-8)
    assert bool(out.converged) and int(out.iterations) < 100
    np.testing.assert_allclose(out.mu_model, out.mu_demo, atol=1e-8)
    # "go" is demonstrated more often than the uniform policy would: it gets the larger weight
    assert float(out.weights[0]) > float(out.weights[1])
    adam = irl.maxent_irl(mdp, demos, optimizer="adam", learning_rate=0.3, gtol=1e-5, max_iterations=2000)
    assert bool(adam.converged)
    np.testing.assert_allclose(adam.mu_model, out.mu_demo, atol=1e-5)


# --- projection (Abbeel and Ng, thesis Sec. 5.5.3) --------------------------------------------------


def _brute_nearest(points):
    """The nearest point to 0 of the hull of ``points``: the best affine minimiser over every subset."""
    best = np.inf
    for k in range(1, points.shape[1] + 2):
        for subset in itertools.combinations(range(points.shape[0]), k):
            q = points[list(subset)]
            kkt = np.block([[q @ q.T, np.ones((k, 1))], [np.ones((1, k)), np.zeros((1, 1))]])
            alpha = np.linalg.lstsq(kkt, np.r_[np.zeros(k), 1.0], rcond=None)[0][:k]
            if (alpha >= -1e-12).all():
                best = min(best, float(np.linalg.norm(alpha @ q)))
    return best


def test_min_norm_point_equals_brute_force(rng):
    for _ in range(20):
        points = rng.normal(loc=rng.normal(size=3), size=(int(rng.integers(1, 8)), 3))
        lam = irl.min_norm_point(points)
        assert (lam >= 0).all() and abs(lam.sum() - 1) < 1e-12
        np.testing.assert_allclose(np.linalg.norm(lam @ points), _brute_nearest(points), atol=1e-9)


@pytest.mark.parametrize("hull", irl.HULLS)
def test_projection_on_a_deterministic_demonstrator(hull, key):
    mdp, demos = _chain_mdp(), irl.Trajectories(np.array([[0, 1]]), np.array([[0, 0]]), np.array([[True, True]]))
    out = irl.projection_irl(mdp, demos, key, eps=1e-6, hull=hull)
    assert out.converged and out.distance[-1] <= 1e-6
    # the output is the mean of w^(i) over the second half of the iterations that made a policy
    m = out.iterations
    expected = out.weight_history[m // 2:m].mean(axis=0) if m else out.weight_history[0]
    np.testing.assert_allclose(out.weights, expected)
    moved = out.distance > 0  # w^(i) = (mu_hat - mu_bar) / t, a unit vector unless t = 0
    np.testing.assert_allclose(np.linalg.norm(out.weight_history[moved], axis=1), 1.0, atol=1e-12)
    assert abs(out.mixture.sum() - 1) < 1e-12
    np.testing.assert_allclose(np.linalg.norm(out.mixture @ out.mu_policies - out.mu_demo), out.distance[-1], atol=1e-9)
    if hull == "exact":
        assert (np.diff(out.distance) <= 1e-12).all()
    assert irl.match_rate(mdp, out.weights, demos).rate == 1.0


def test_projection_warns_when_it_stops_short(key):
    mdp, demos = _chain_mdp(), _chain_demos()
    with pytest.warns(ConvergenceWarning, match="projection_irl: t = "):
        out = irl.projection_irl(mdp, demos, key, eps=0.0, max_iterations=3)
    assert not out.converged and out.iterations <= 3


# --- bad input ----------------------------------------------------------------------------------


def test_bad_input_names_what_and_where():
    mdp, demos = _chain_mdp(), _chain_demos()
    bad_rows = mdp.transition.copy()
    bad_rows[1, 0, 2] = 0.5
    cases = [
        (lambda: irl.value_iteration(mdp._replace(transition=bad_rows), np.zeros(2)), r"transition\[1, 0\]: sums to 0.5"),
        (lambda: irl.value_iteration(mdp._replace(features=np.zeros((3, 2))), np.zeros(2)), "FiniteMDP.features"),
        (lambda: irl.value_iteration(mdp, np.zeros(3)), r"weights must have shape \[F\] = \(2,\)"),
        (lambda: irl.value_iteration(mdp._replace(valid=np.array([[False, False], [True, True], [True, True]])),
                                     np.zeros(2)), r"valid\[0\]: a non-terminal state without a valid action"),
        (lambda: irl.empirical_feature_expectations(mdp, demos._replace(action=demos.action + 5)), r"action\[0, 0\]"),
        (lambda: irl.empirical_feature_expectations(mdp, demos._replace(mask=np.array([[True, False, True, False]] * 3))),
         "prefix"),
        (lambda: irl.maxent_irl(mdp, demos, optimizer="sgd"), "optimizer 'sgd'"),
        (lambda: irl.projection_irl(mdp, demos, jax.random.PRNGKey(0), hull="qp"), "hull 'qp'"),
        (lambda: irl.visitation(mdp, np.array([[0.5, 0.4], [1, 0], [1, 0]])), r"policy\[0\] is not a distribution"),
    ]
    for call, message in cases:
        with pytest.raises(InputError, match=message):
            call()
    valid = np.ones((3, 2), bool)
    valid[0, 1] = False
    with pytest.raises(InputError, match=r"Trajectories.action\[1, 0\]: action 1 is not valid in state 0"):
        irl.empirical_feature_expectations(mdp._replace(valid=valid), demos)


# --- place-and-drill ----------------------------------------------------------------------------


@pytest.fixture(scope="module")
def drill():
    """18 participants of each type, 3 demonstrations each, random hole orders, 5% deviations."""
    task = place_and_drill()
    logs, truth = simulate_demonstrations(task, np.repeat([0, 1], 18), jax.random.PRNGKey(20240815), 3, deviation=0.05)
    d = decisions(task)
    deviated = np.zeros(logs.mask.shape, bool)
    deviated[:, :truth.deviated.shape[1]] = truth.deviated
    # decision step l >= 1 holds the robot action of logged step l - 1; step 0 is the opening
    clean = ~np.concatenate([np.zeros((logs.num_sessions, 1), bool), deviated], axis=1)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        fits = {
            "maxent": dr.fit_type_rewards(task, logs, truth.type, jax.random.PRNGKey(1), method="maxent", l2=0.01),
            "projection": dr.fit_type_rewards(task, logs, truth.type, jax.random.PRNGKey(1), method="projection"),
            "nearest": dr.fit_type_rewards(task, logs, truth.type, jax.random.PRNGKey(1), method="projection",
                                           output="nearest"),
        }
    rows = [truth.type[np.asarray(logs.participant)] == k for k in (0, 1)]
    return task, d, logs, truth, clean, rows, fits


def _clean_matches(drill, method):
    """Per type: the `MatchReport` over the demonstrators' own (not deviated) decisions."""
    _, _, _, _, clean, rows, fits = drill
    out = fits[method]
    return [irl.match_rate(out.mdps[k], out.weights[k], out.trajectories[k],
                           where=clean[rows[k]][:, :out.trajectories[k].mask.shape[1]]) for k in (0, 1)]


@pytest.mark.parametrize("method", ["maxent", "projection", "nearest"])
def test_drill_rewards_make_each_type_optimal(drill, method):
    """The learned reward's optimal actions contain the demonstrated action in >= 95% of the decision steps.

    Counted: every decision step with a choice (two or more valid robot actions) that was the
    demonstrator's own (not a simulated deviation). ``projection`` is the thesis's rule (the
    mean of w over the second half); with the default eps it met 95% on both types in 18 of 20
    simulated studies (the safe type failed twice, at ~50%); ``nearest`` in 20 of 20, maxent too.
    """
    reports = _clean_matches(drill, method)
    fits = drill[-1][method]
    for k, rep in enumerate(reports):
        assert rep.steps > 100
        assert rep.rate >= 0.95, (method, k, rep, fits.weights[k])
        assert rep.distinct_rate >= 0.9, (method, k, rep)
    # the efficient demonstrators have nearly one optimal action per step, the safe ones often
    # several (which screw to drill first once all are placed)
    assert reports[0].unique_rate > 0.9 and 0.5 < reports[1].unique_rate < 0.8
    if method == "maxent":
        assert all(bool(f.converged) for f in fits.fits)
    else:
        assert all(f.converged for f in fits.fits)


def test_drill_rewards_differ_between_types(drill):
    """Each type's reward is wrong for the other type: its optimal policy misses most of the other's steps."""
    _, _, _, _, clean, rows, fits = drill
    for method in ("maxent", "projection"):
        out = fits[method]
        for k in (0, 1):
            other = 1 - k
            traj = out.trajectories[other]
            rep = irl.match_rate(out.mdps[other], out.weights[k], traj,
                                 where=clean[rows[other]][:, :traj.mask.shape[1]])
            assert rep.rate < 0.7, (method, k, rep)
        unit = out.weights / np.linalg.norm(out.weights, axis=1, keepdims=True)
        unsafe = dr.FEATURES.index("unsafe")
        assert unit[1, unsafe] < unit[0, unsafe] - 0.2  # the safe type pays more for an unsafe drill


def test_drill_features_by_hand(drill):
    _, d, _, _, _, _, _ = drill
    phi = dr.drill_features(d)
    assert phi.shape == (109, 4, len(dr.FEATURES))
    f = dict(zip(dr.FEATURES, range(4)))
    z = d.labels.index("PPE|place_C")  # the last screw goes in; A and B wait
    assert phi[z, ROBOT_ACTIONS.index("drill_C"), f["unsafe"]] == 1  # C was empty at the start of the step
    assert phi[z, ROBOT_ACTIONS.index("wait"), f["idle"]] == 1
    z = d.labels.index("DPD|wait")
    assert phi[z, ROBOT_ACTIONS.index("drill_B")].tolist() == [1, 1, 0, 0]
    assert phi[z, ROBOT_ACTIONS.index("wait")].tolist() == [1, 0, 0, 1]
    assert not phi[d.start].any() and not phi[d.terminal].any()


def test_type_mdp_follows_the_human_model(drill):
    task, d, logs, _, _, rows, _ = drill
    z, r, h, mask = decision_steps(d, logs)
    probs = dr.human_probs_from_counts(d, z[rows[1]], r[rows[1]], h[rows[1]], mask[rows[1]])
    mdp = dr.type_mdp(d, probs)
    zi = d.labels.index("PEE|place_B")
    for ri in np.flatnonzero(d.robot_valid[zi]):
        expected = np.zeros(d.num_states)
        np.add.at(expected, d.successor[zi, ri], probs[zi, ri])
        np.testing.assert_allclose(mdp.transition[zi, ri], expected)
    # with smoothing 0 the model is the frequency of the next human action in the world state it is taken on
    plain = dr.human_probs_from_counts(d, z[rows[1]], r[rows[1]], h[rows[1]], mask[rows[1]], smoothing=0.0)
    after = d.state[d.successor[z, r, h]][mask & rows[1][:, None]]
    seen = h[mask & rows[1][:, None]]
    x_ppe = task.state_labels.index("PPE")
    freq = np.bincount(seen[after == x_ppe], minlength=4) / (after == x_ppe).sum()
    zi = d.labels.index("PEE|place_B")  # waiting here leaves PPE
    np.testing.assert_allclose(plain[zi, ROBOT_ACTIONS.index("wait")], freq)
    bad = probs.copy()
    bad[zi, 3] = [1.0, 0.0, 0.0, 0.0]  # placing on A, which is full
    with pytest.raises(InputError, match=r"human_probs\[.*PEE\|place_B, robot wait\) puts mass on place_A"):
        dr.type_mdp(d, bad)


def test_maxent_not_converged_warns(drill):
    _, _, _, _, _, _, fits = drill
    out = fits["maxent"]
    size = irl._maxent_fit._cache_size()
    with pytest.warns(ConvergenceWarning, match="maxent_irl: not converged after 2 iterations"):
        early = irl.maxent_irl(out.mdps[1], out.trajectories[1], l2=0.01, max_iterations=2)
    assert not bool(early.converged) and int(early.iterations) == 2 and float(early.grad_norm) > 1e-4
    assert irl._maxent_fit._cache_size() == size  # another cap compiles nothing
