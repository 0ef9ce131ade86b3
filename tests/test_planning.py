"""The planner's kernels against brute force: grid interpolation, policy trees, belief trees."""

import functools
import itertools

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from coadapt.planning import (
    MOMDP,
    evaluate_exact,
    evaluate_policy,
    find_lattice,
    grid_points,
    interpolate,
    mdp_values,
    num_grid_points,
    prior_from_posterior,
    qmdp_policy,
    solution_policy,
    solve,
    tiger_momdp,
    validate_momdp,
)
from coadapt.planning.mdp import arrays_only
from coadapt.planning.policy import belief_update, make_step

KEY = jax.random.PRNGKey(20261214)  # fixed: the conftest's per-test key uses Python's salted hash

# --- tiny models ---------------------------------------------------------------------------


def tiny_pomdp(seed, discount=0.3):
    """A random POMDP with 2 hidden states, 2 actions, 2 observations (X = K = 1)."""
    rng = np.random.default_rng(seed)
    trans = rng.dirichlet([1, 1], size=(2, 2))  # [A, Y, Y']
    obs = rng.dirichlet([1, 1], size=(2, 2))  # [A, Y', O]
    reward = rng.uniform(-1, 1, size=(2, 2))  # [A, Y]
    m = MOMDP(
        successor=jnp.zeros((1, 2, 1), jnp.int32),
        branch_prob=jnp.ones((1, 2, 1, 2), jnp.float32),
        observation=jnp.asarray(obs[None], jnp.float32),
        reward=jnp.asarray(reward[None], jnp.float32),
        terminal=jnp.zeros((1,), bool),
        discount=jnp.asarray(discount, jnp.float32),
        initial_state=jnp.asarray(0, jnp.int32),
        initial_belief=jnp.asarray([0.4, 0.6], jnp.float32),
        hidden_transition=jnp.asarray(trans[None, :, None], jnp.float32),
    )
    validate_momdp(m)
    return m


def tiny_static_momdp(discount=0.5, prior=(0.3, 0.7)):
    """X = 3 (state 2 terminal), A = 2, K = 2, Y = 2, static y; two informative likelihoods."""
    succ = np.array([[[1, 0], [2, 1]], [[0, 2], [1, 0]], [[2, 2], [2, 2]]], np.int32)
    bp = np.zeros((3, 2, 2, 2))
    bp[:, 0, 0] = [0.8, 0.3]  # action 0 is informative
    bp[:, 1, 0] = [0.5, 0.5]  # action 1 is not
    bp[:, :, 1] = 1 - bp[:, :, 0]
    bp[2] = 0.0
    bp[2, :, 0] = 1.0
    succ[2] = 2
    reward = np.array([[[0.0, 1.0], [0.6, 0.2]], [[1.0, -0.5], [0.3, 0.3]], [[0.0, 0.0], [0.0, 0.0]]])
    m = MOMDP(
        successor=jnp.asarray(succ),
        branch_prob=jnp.asarray(bp, jnp.float32),
        observation=jnp.ones((3, 2, 2, 1), jnp.float32),
        reward=jnp.asarray(reward, jnp.float32),
        terminal=jnp.asarray([False, False, True]),
        discount=jnp.asarray(discount, jnp.float32),
        initial_state=jnp.asarray(0, jnp.int32),
        initial_belief=jnp.asarray(prior, jnp.float32),
    )
    validate_momdp(m)
    return m


def np_model(m):
    f = lambda a: None if a is None else np.asarray(a, np.float64)
    return dict(succ=np.asarray(m.successor), bp=f(m.branch_prob), obs=f(m.observation), r=f(m.reward),
                term=np.asarray(m.terminal), g=float(m.discount), T=f(m.hidden_transition))


def np_step(mm, x, b, a, k, o):
    """``(P(k, o | x, b, a), b')`` by hand."""
    joint = b * mm["bp"][x, a, k]
    if mm["T"] is not None:
        joint = joint @ mm["T"][x, a, k]
    joint = joint * mm["obs"][mm["succ"][x, a, k], a, :, o]
    p = joint.sum()
    return p, (joint / p if p > 0 else b)


def belief_tree_value(m, horizon):
    """Exact finite-horizon optimum by expanding every (action, branch, observation) history."""
    mm = np_model(m)
    num_a, num_k, num_o = m.num_actions, m.num_branches, m.num_observations

    @functools.lru_cache(maxsize=None)
    def v(x, bkey, h):
        b = np.array(bkey)
        if h == 0 or mm["term"][x]:
            return 0.0
        best = -np.inf
        for a in range(num_a):
            q = b @ mm["r"][x, a]
            for k in range(num_k):
                for o in range(num_o):
                    p, nb = np_step(mm, x, b, a, k, o)
                    if p > 0:
                        q += mm["g"] * p * v(int(mm["succ"][x, a, k]), tuple(np.round(nb, 12)), h - 1)
            best = max(best, q)
        return best

    return v(int(m.initial_state), tuple(np.asarray(m.initial_belief, np.float64)), horizon)


def policy_tree_value(m, horizon):
    """Max over every policy tree of depth ``horizon`` (X = K = 1): enumerate, evaluate, maximise."""
    mm = np_model(m)
    num_a, num_o = m.num_actions, m.num_observations
    nodes = [list(itertools.product(range(num_o), repeat=d)) for d in range(horizon)]
    slots = [h for d in nodes for h in d]

    def value(tree, b, hist):
        if len(hist) == horizon:
            return 0.0
        a = tree[hist]
        q = b @ mm["r"][0, a]
        for o in range(num_o):
            p, nb = np_step(mm, 0, b, a, 0, o)
            if p > 0:
                q += mm["g"] * p * value(tree, nb, hist + (o,))
        return q

    b0 = np.asarray(m.initial_belief, np.float64)
    return max(value(dict(zip(slots, acts)), b0, ()) for acts in itertools.product(range(num_a), repeat=len(slots)))


def infinite_bracket(m, horizon):
    """``[lo, hi]`` holding the infinite-horizon optimum, from the depth-``horizon`` optimum."""
    vh = belief_tree_value(m, horizon)
    g = float(m.discount)
    r = np.asarray(m.reward, np.float64)
    tail = g**horizon / (1 - g)
    return vh + tail * min(0.0, r.min()), vh + tail * max(0.0, r.max())


# --- the grid --------------------------------------------------------------------------------


@pytest.mark.parametrize("num_hidden,resolution", [(2, 1), (2, 7), (3, 4), (5, 6)])
def test_interpolation_weights_are_barycentric(num_hidden, resolution, rng):
    pts = grid_points(num_hidden, resolution)
    assert pts.shape == (num_grid_points(num_hidden, resolution), num_hidden)
    assert len({tuple(p) for p in np.round(pts * resolution).astype(int)}) == len(pts)
    beliefs = np.concatenate([rng.dirichlet(np.full(num_hidden, 0.7), size=300), pts, np.eye(num_hidden)])
    for b in beliefs:
        idx, w = interpolate(jnp.asarray(b, jnp.float32), resolution)
        idx, w = np.asarray(idx), np.asarray(w, np.float64)
        assert np.all(w >= -1e-7) and abs(w.sum() - 1) < 1e-6
        np.testing.assert_allclose(w @ pts[idx], b, atol=2e-6)
    # a grid point interpolates to itself with weight one
    for j, p in enumerate(pts):
        idx, w = interpolate(jnp.asarray(p, jnp.float32), resolution)
        assert float(np.asarray(w)[np.asarray(idx) == j].sum()) == pytest.approx(1.0, abs=1e-6)


def test_interpolation_of_convex_function_is_an_upper_bound(rng):
    f = lambda b: np.max(b @ rng_vectors.T, axis=-1)
    rng_vectors = rng.normal(size=(6, 3))
    pts = grid_points(3, 5)
    for b in rng.dirichlet(np.ones(3), size=200):
        idx, w = interpolate(jnp.asarray(b, jnp.float32), 5)
        assert np.asarray(w) @ f(pts[np.asarray(idx)]) >= f(b) - 1e-5


# --- brute force ------------------------------------------------------------------------------


@pytest.mark.parametrize("seed", [0, 1])
def test_belief_tree_equals_policy_tree_enumeration(seed):
    m = tiny_pomdp(seed)
    assert belief_tree_value(m, 3) == pytest.approx(policy_tree_value(m, 3), abs=1e-9)


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_grid_solver_matches_brute_force_on_tiny_pomdps(seed):
    m = tiny_pomdp(seed)
    lo, hi = infinite_bracket(m, 8)
    sol = solve(m, resolution=200, progress=False, tol=1e-7)
    assert sol.method == "grid"
    assert sol.upper_bound >= lo - 1e-4  # certified upper bound
    assert sol.upper_bound <= hi + 2e-3  # and tight at a fine grid
    assert lo - 2e-3 <= sol.lower_bound <= hi + 1e-5  # the alpha-vector lower bound of V*: certified, and tight
    pv = evaluate_policy(m, solution_policy(sol, m), KEY, 4000)
    assert pv.ci95[0] <= sol.upper_bound + 1e-4
    assert pv.mean == pytest.approx((lo + hi) / 2, abs=0.05)


def test_lattice_solver_matches_brute_force_on_tiny_momdp():
    m = tiny_static_momdp()
    lat = find_lattice(m, cap=8)
    assert lat is not None and lat.num_dims == 2
    lo, hi = infinite_bracket(m, 10)
    sol = solve(m, method="lattice", cap=24, progress=False, gap_tol=0.0, tol=1e-7)
    assert sol.lower_bound <= hi + 1e-5 and sol.upper_bound >= lo - 1e-5
    assert sol.upper_bound - sol.lower_bound < 2e-3
    exact = evaluate_exact(m, sol)
    assert sol.lower_bound - 1e-5 <= exact.mean <= sol.upper_bound + 1e-5
    grid = solve(m, resolution=100, method="grid", progress=False, tol=1e-7)
    assert grid.upper_bound >= sol.lower_bound - 1e-5
    assert grid.upper_bound == pytest.approx((lo + hi) / 2, abs=2e-3)
    sim = evaluate_policy(m, solution_policy(sol, m), KEY, 20000)
    assert abs(sim.mean - exact.mean) <= 4 * sim.stderr


def observed_static_momdp():
    """`tiny_static_momdp` with a y-dependent observation of two values after action 1 (more likelihood classes)."""
    m = tiny_static_momdp()
    obs = np.ones((3, 2, 2, 2)) * 0.5  # [X', A, Y, O]
    obs[:, 1] = [[0.9, 0.1], [0.25, 0.75]]
    return m._replace(observation=jnp.asarray(obs, jnp.float32))


@pytest.mark.parametrize("make", [tiny_static_momdp, observed_static_momdp])
@pytest.mark.parametrize("chunks", [1, 2])
def test_lattice_backup_matches_the_per_node_definition(make, chunks):
    from coadapt.planning.lattice import likelihoods
    from coadapt.planning.lattice_vi import lattice_q, lattice_tables

    m = make()
    validate_momdp(m)
    lat = find_lattice(m, cap=4, max_dims=8)
    x, y = m.num_states, m.num_hidden
    tables = lattice_tables(m, lat, np.zeros((x, y)), np.zeros((1, x, y)), jnp.float32, num_states=4)
    v = np.random.default_rng(0).normal(size=(2, 4, lat.counts.shape[0]))
    q = np.asarray(lattice_q(tables, jnp.asarray(v, jnp.float32), chunks))  # [H, X, A, N]
    # the definition, node by node: Q(x, n, a) = b_n.R + gamma sum_{k,o} P(k, o | x, a, b_n) V(x'_k, shift_c(n))
    lik, b = likelihoods(m), np.asarray(lat.beliefs, np.float64)
    shift, classes, succ = np.asarray(lat.shift), np.asarray(lat.classes), np.asarray(m.successor)
    g, reward = float(m.discount), np.asarray(m.reward, np.float64)
    fixed = np.asarray(m.terminal)[:, None] | np.asarray(lat.overflow)[None, :]
    checked = 0
    for xi, ai, ni in itertools.product(range(x), range(m.num_actions), range(len(b))):
        if fixed[xi, ni]:
            continue
        want = b[ni] @ reward[xi, ai] + g * sum(
            (lik[xi, ai, ki, oi] @ b[ni]) * v[:, succ[xi, ai, ki], shift[classes[xi, ai, ki, oi], ni]]
            for ki in range(m.num_branches) for oi in range(m.num_observations))
        np.testing.assert_allclose(q[:, xi, ai, ni], want, rtol=1e-5, atol=1e-5)
        checked += 1
    assert checked > 20


def test_lattice_counts_index_the_exact_belief():
    m = tiny_static_momdp()
    lat = find_lattice(m, cap=6)
    mm = np_model(m)
    b = np.asarray(m.initial_belief, np.float64)
    counts = np.zeros(2, int)
    rng = np.random.default_rng(3)
    x = 0
    for _ in range(6):
        a, k = int(rng.integers(2)), int(rng.integers(2))
        if mm["term"][x]:
            break
        c = int(lat.classes[x, a, k, 0])
        if c:
            counts[c - 1] += 1
        _, b = np_step(mm, x, b, a, k, 0)
        x = int(mm["succ"][x, a, k])
        node = int((np.asarray(lat.counts) == counts).all(axis=1).argmax())
        np.testing.assert_allclose(np.asarray(lat.beliefs[node]), b, atol=1e-5)


def test_upper_bounds_dominate_policy_values():
    for m in (tiny_pomdp(4), tiny_static_momdp(), tiger_momdp()):
        sol = solve(m, resolution=20, progress=False, tol=1e-5)
        pols = (solution_policy(sol, m), qmdp_policy(m)) if m.num_states > 1 else (qmdp_policy(m),)
        for pol in pols:
            pv = evaluate_policy(m, pol, KEY, 2000, tail=1e-2)
            assert pv.ci95[0] <= sol.upper_bound + 1e-4


def test_residual_bound_and_monotone_upper_bound():
    m = tiny_pomdp(5, discount=0.8)
    ref = solve(m, resolution=50, progress=False, tol=1e-7).upper_bound
    early = solve(m, resolution=50, progress=False, tol=0.0, max_sweeps=5)
    g = float(m.discount)
    assert early.upper_bound >= ref - 1e-5  # every iterate is an upper bound
    assert abs(early.upper_bound - ref) <= g * early.residual / (1 - g) + 1e-5


def test_tiger_value_at_uniform_belief():
    m = tiger_momdp()
    sol = solve(m, resolution=100, progress=False, tol=1e-6)
    assert sol.method == "grid"
    assert sol.value == pytest.approx(19.37, abs=0.1)
    assert sol.lower_bound <= 19.3713 + 1e-3 and sol.lower_bound == pytest.approx(19.37, abs=0.01)
    assert sol.gap < 1e-3
    assert float(mdp_values(arrays_only(m)).v[0, 0]) == pytest.approx(200.0, abs=1e-3)


def tiger_exact_value(discount=0.95, accuracy=0.85, depth=60):
    """Tiger's optimum at the uniform belief, exactly: after listening the belief depends only on
    ``n`` = (hear-left) - (hear-right), and opening resets it, so the belief MDP is an MDP on ``n``."""
    n = np.arange(-depth, depth + 1)
    left = 1.0 / (1.0 + ((1 - accuracy) / accuracy) ** n)  # P(tiger left | n)
    hear_left = accuracy * left + (1 - accuracy) * (1 - left)
    up, down = np.minimum(np.arange(len(n)) + 1, len(n) - 1), np.maximum(np.arange(len(n)) - 1, 0)
    v = np.zeros(len(n))
    for _ in range(5000):
        listen = -1 + discount * (hear_left * v[up] + (1 - hear_left) * v[down])
        open_best = np.maximum(-100 * left + 10 * (1 - left), 10 * left - 100 * (1 - left)) + discount * v[depth]
        v_new = np.maximum(listen, open_best)
        if np.abs(v_new - v).max() < 1e-13:
            break
        v = v_new
    return float(v[depth])


def test_tiger_bounds_bracket_the_exact_optimum():
    exact = tiger_exact_value()
    assert exact == pytest.approx(19.3713684, abs=1e-6)
    from pathlib import Path

    from coadapt.planning.formats import read_model

    model = read_model(Path(__file__).parent / "data" / "tiger.pomdp")  # float64 tables, as written
    sol = solve(model, resolution=200, progress=False, tol=1e-10, dtype=jnp.float64)
    assert sol.lower_bound - 1e-9 <= exact <= sol.upper_bound + 1e-9
    assert sol.upper_bound - sol.lower_bound < 1e-4


@pytest.mark.parametrize("make", [lambda: tiny_pomdp(1, discount=0.8), lambda: tiny_static_momdp(), lambda: tiger_momdp()])
def test_alpha_lower_bound_unrolled_and_batched_kernels_agree(make, monkeypatch):
    from coadapt.planning import alpha

    m = make()
    fast = solve(m, resolution=6, method="grid", progress=False, tol=1e-6)
    monkeypatch.setattr(alpha, "_UNROLL", 0)
    batched = solve(m, resolution=6, method="grid", progress=False, tol=1e-6)
    assert fast.lower_bound == pytest.approx(batched.lower_bound, abs=1e-5)
    assert fast.lower_bound <= fast.upper_bound + 1e-5
    # and the bound improves on committing to the best belief-independent policy at the start
    commit = solve(m, resolution=6, method="grid", progress=False, tol=1e-6, max_sweeps=1)
    assert fast.lower_bound >= commit.lower_bound - 1e-6


def test_tiger_belief_update_by_hand():
    m = tiger_momdp()
    b = np.exp(np.asarray(belief_update(m, jnp.log(jnp.array([0.5, 0.5])), 0, 0, 0, 1)))
    np.testing.assert_allclose(b, [0.15, 0.85], atol=1e-6)
    b = np.exp(np.asarray(belief_update(m, jnp.log(jnp.array([0.9, 0.1])), 0, 1, 0, 0)))  # opening resets
    np.testing.assert_allclose(b, [0.5, 0.5], atol=1e-6)


def test_float64_on_request():
    m = tiny_pomdp(0)
    s32 = solve(m, resolution=40, progress=False, tol=1e-6)
    s64 = solve(m, resolution=40, progress=False, tol=1e-10, dtype=jnp.float64)
    assert s64.upper.dtype == jnp.float64 and s32.upper.dtype == jnp.float32
    assert s64.upper_bound == pytest.approx(s32.upper_bound, abs=1e-4)


def test_progress_goes_to_stderr(capsys):
    solve(tiger_momdp(), resolution=10, progress=True, progress_every=50, tol=1e-4)
    err = capsys.readouterr().err
    assert "sweep    50" in err and "residual" in err


def test_step_function_and_no_recompilation():
    m = tiger_momdp()
    pol = qmdp_policy(m)
    step = make_step(pol, m)
    state, x, a = step(pol.init(), 0, 0, 0, 0)
    size = step.jitted._cache_size()
    state, x, a = step(state, x, a, 0, 1)
    state, x, a = step(state, 0, 1, 0, 0)
    assert step.jitted._cache_size() == size


# --- priors from posteriors ----------------------------------------------------------------------


def test_prior_from_posterior_pooled_and_predictive():
    grid = [0.0, 0.25, 0.5, 0.75, 1.0]
    draws = np.array([[0.05, 0.3, 0.3, 0.9], [0.1, 0.6, 0.99, 0.2]])
    np.testing.assert_allclose(prior_from_posterior(draws, grid), [2 / 8, 3 / 8, 1 / 8, 0, 2 / 8])
    # predictive: Beta(mean c, (1 - mean) c) integrated over the cells, averaged over draws
    post = {"alpha_mean": np.array([0.5, 0.5]), "alpha_concentration": np.array([2.0, 2.0]), "alpha": draws}
    np.testing.assert_allclose(prior_from_posterior(post, grid), [0.125, 0.25, 0.25, 0.25, 0.125], atol=1e-6)
    assert prior_from_posterior(post, grid, method="pooled").tolist() == prior_from_posterior(draws, grid).tolist()
    # Beta(2, 2) by quadrature
    post = {"alpha_mean": np.array([0.5]), "alpha_concentration": np.array([4.0])}
    x = np.linspace(0, 1, 200001)
    pdf = 6 * x * (1 - x)
    edges = [0, 0.125, 0.375, 0.625, 0.875, 1.0]
    want = [np.trapezoid(pdf[(x >= lo) & (x <= hi)], x[(x >= lo) & (x <= hi)]) for lo, hi in zip(edges[:-1], edges[1:])]
    np.testing.assert_allclose(prior_from_posterior(post, grid), want, atol=1e-4)
    with pytest.raises(ValueError):
        prior_from_posterior(np.array([1.5]), grid)


def test_prior_from_arviz_posterior():
    az = pytest.importorskip("arviz")
    rng = np.random.default_rng(0)
    idata = az.from_dict(posterior={"alpha": rng.uniform(size=(2, 50, 3)), "alpha_mean": rng.uniform(0.2, 0.8, size=(2, 50)),
                                    "alpha_concentration": rng.uniform(1, 10, size=(2, 50))})
    p = prior_from_posterior(idata, [0.0, 0.5, 1.0])
    assert p.shape == (3,) and p.sum() == pytest.approx(1.0) and np.all(p > 0)


# --- scale: chunked sweeps and sharded tables ------------------------------------------------


def test_chunked_and_sharded_sweeps_agree_with_plain_ones():
    from coadapt.planning import bam_momdp
    from coadapt.tasks import table_carrying

    assert jax.device_count() == 2  # conftest: two host devices
    m = bam_momdp(table_carrying())
    plain = solve(m, progress=False)
    for kw in (dict(chunks=3), dict(devices="all"), dict(chunks=2, devices="all")):
        other = solve(m, progress=False, **kw)
        np.testing.assert_allclose(np.asarray(other.upper), np.asarray(plain.upper), atol=1e-5)
        np.testing.assert_allclose(np.asarray(other.lower), np.asarray(plain.lower), atol=1e-5)
        assert other.upper.shape == plain.upper.shape
    small = tiny_static_momdp()
    plain = solve(small, resolution=8, method="grid", progress=False, tol=1e-6)
    for kw in (dict(chunks=2), dict(devices="all"), dict(memory_budget=20), dict(memory_budget=1000)):  # one-stage; two-stage in blocks
        other = solve(small, resolution=8, method="grid", progress=False, tol=1e-6, **kw)
        np.testing.assert_allclose(np.asarray(other.upper), np.asarray(plain.upper), atol=1e-5)


def test_grid_points_are_every_composition_even_for_many_hidden_values():
    import itertools

    from coadapt.planning.grid import grid_points

    for y, m in ((1, 3), (3, 4), (4, 5), (5, 1)):
        brute = sorted(c for c in itertools.product(range(m + 1), repeat=y) if sum(c) == m)
        assert sorted(map(tuple, np.rint(grid_points(y, m) * m).astype(int))) == brute
    # Hallway's 60 hidden values: the 60 vertices at once (filtering 2^60 tuples never finished);
    # Hallway2's 92 at resolution 2, past the int64 range of the binomial table
    assert sorted(map(tuple, grid_points(60, 1))) == sorted(map(tuple, np.eye(60)))
    points = grid_points(92, 2)
    assert points.shape == (4278, 92) and len({tuple(p) for p in points}) == 4278


def test_a_time_limited_evaluation_equals_the_full_one_and_stops_past_its_limit():
    from coadapt.planning.builders import tiger_momdp
    from coadapt.planning.evaluate import FIRST_BATCH, evaluate_policy
    from coadapt.planning.policy import qmdp_policy

    m = tiger_momdp()
    pol = qmdp_policy(m)
    key = jax.random.PRNGKey(3)
    full = evaluate_policy(m, pol, key, 1000)
    batched = evaluate_policy(m, pol, key, 1000, time_limit=1e9)
    assert batched.episodes == full.episodes == 1000 and abs(batched.mean - full.mean) < 1e-9
    cut = evaluate_policy(m, pol, key, 1000, time_limit=0.0)   # stops after the first batch
    assert cut.episodes == FIRST_BATCH and np.isfinite(cut.mean) and cut.ci95[1] - cut.ci95[0] > full.ci95[1] - full.ci95[0]
