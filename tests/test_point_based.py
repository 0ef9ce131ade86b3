"""Point-based value iteration against brute force: backups, the fast informed bound, sawtooth,
bounds that bracket exact optima, and agreement with the grid solver."""

import itertools
import json

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from coadapt.planning import MOMDP, solve, tiger_momdp, validate_momdp
from coadapt.planning.bounds import fast_informed_bound, point_tables, sawtooth
from coadapt.planning.mdp import arrays_only, mdp_values
from coadapt.planning.point_based import LowerSet, UpperSet, backup, insert_lower, insert_upper, point_based

from test_planning import belief_tree_value, infinite_bracket, tiger_exact_value, tiny_pomdp, tiny_static_momdp


def random_momdp(seed, num_x=3, num_a=2, num_k=2, num_y=3, num_o=2, discount=0.7):
    """A random MOMDP with a moving hidden value, several branches and observations (X > 1)."""
    rng = np.random.default_rng(seed)
    succ = np.stack([np.stack([rng.permutation(num_x)[:num_k] for _ in range(num_a)]) for _ in range(num_x)]).astype(np.int32)
    bp = np.moveaxis(rng.dirichlet(np.ones(num_k), size=(num_x, num_a, num_y)), -1, 2)  # [X, A, K, Y]
    trans = rng.dirichlet(np.ones(num_y) * 0.7, size=(num_x, num_a, num_k, num_y))
    trans[trans < 0.1] = 0.0  # some sparsity for the row-sparse tables
    trans /= trans.sum(-1, keepdims=True)
    obs = rng.dirichlet(np.ones(num_o), size=(num_x, num_a, num_y))
    m = MOMDP(successor=jnp.asarray(succ), branch_prob=jnp.asarray(bp), observation=jnp.asarray(obs),
              reward=jnp.asarray(rng.uniform(-1, 1, (num_x, num_a, num_y))), terminal=jnp.zeros(num_x, bool),
              discount=jnp.asarray(discount), initial_state=jnp.asarray(0, jnp.int32),
              initial_belief=jnp.asarray(rng.dirichlet(np.ones(num_y))), hidden_transition=jnp.asarray(trans))
    validate_momdp(m)
    return m


def f64(m):
    """The same MOMDP in float64 (run under the ``x64`` fixture)."""
    return jax.tree_util.tree_map(lambda v: jnp.asarray(v, jnp.float64) if jnp.issubdtype(jnp.asarray(v).dtype, jnp.floating) else v, m)


def joint(m, x, a, k, o):
    """``[Y, Y']`` ``P(k, y', o | x, a, y)`` in NumPy."""
    bp = np.asarray(m.branch_prob, np.float64)[x, a, k]
    t = np.eye(m.num_hidden) if m.hidden_transition is None else np.asarray(m.hidden_transition, np.float64)[x, a, k]
    ob = np.asarray(m.observation, np.float64)[int(m.successor[x, a, k]), a, :, o]
    return bp[:, None] * t * ob[None, :]


def brute_lower_backup(m, alphas, x, b):
    """Best (alpha, value) over every action and EVERY assignment of stored alphas to the (k, o) pairs."""
    g = float(m.discount)
    best = (None, -np.inf, -1)
    pairs = list(itertools.product(range(m.num_branches), range(m.num_observations)))
    for a in range(m.num_actions):
        cands = [[joint(m, x, a, k, o) @ al for al in alphas[int(m.successor[x, a, k])]] for k, o in pairs]
        for choice in itertools.product(*[range(len(c)) for c in cands]):
            vec = np.asarray(m.reward, np.float64)[x, a] + g * sum(c[i] for c, i in zip(cands, choice))
            if vec @ b > best[1] + 1e-12:
                best = (vec, float(vec @ b), a)
    return best


def brute_upper(q, points, x, b):
    """Sawtooth over the fast informed bound, by its definition."""
    corner = q[x].max(0)
    value = min(float((q[x] @ b).max()), float(b @ corner))
    for bi, vi in points[x]:
        supp = bi > 0
        value = min(value, float(b @ corner + (vi - bi @ corner) * np.min(b[supp] / bi[supp])))
    return value


def brute_upper_backup(m, q, points, x, b):
    g = float(m.discount)
    out = -np.inf
    for a in range(m.num_actions):
        val = float(np.asarray(m.reward, np.float64)[x, a] @ b)
        for k in range(m.num_branches):
            for o in range(m.num_observations):
                beta = b @ joint(m, x, a, k, o)
                p = beta.sum()
                if p > 0:
                    val += g * p * brute_upper(q, points, int(m.successor[x, a, k]), beta / p)
        out = max(out, val)
    return out


def random_sets(m, rng, q, n_alpha=3, n_points=3, slots=8):
    """Random alpha sets (plan values need not be real here) and upper points above the lower values."""
    num_x, num_y = m.num_states, m.num_hidden
    alphas = [rng.uniform(-2, 2, (rng.integers(1, n_alpha + 1), num_y)) for _ in range(num_x)]
    lower = LowerSet(jnp.zeros((num_x, slots, num_y)), jnp.zeros((num_x, slots), jnp.int32), jnp.zeros(num_x, jnp.int32),
                     jnp.zeros((num_x, slots, num_y)), jnp.full((num_x, slots, m.num_branches, m.num_observations), -1, jnp.int32))
    for x, al in enumerate(alphas):
        lower, _ = insert_lower(lower, jnp.full(len(al), x), jnp.asarray(al), jnp.zeros(len(al), jnp.int32),
                                jnp.full((len(al), num_y), 1.0 / num_y), jnp.ones(len(al), bool))
    corner = q.max(1)
    upper = UpperSet(jnp.zeros((num_x, slots, num_y)), jnp.zeros((num_x, slots)), jnp.zeros(num_x, jnp.int32),
                     jnp.zeros((num_x, slots, num_y)), jnp.zeros((num_x, slots)), jnp.asarray(q), jnp.asarray(corner))
    points = []
    for x in range(num_x):
        bs = rng.dirichlet(np.ones(num_y) * 0.5, size=n_points)
        bs[0, 0] = 0.0  # a point with a smaller support
        bs[0] /= bs[0].sum()
        vs = bs @ corner[x] - rng.uniform(0, 1, n_points)
        upper, _ = insert_upper(upper, jnp.full(n_points, x), jnp.asarray(bs), jnp.asarray(vs), jnp.ones(n_points, bool))
        points.append(list(zip(bs, vs)))
    return alphas, lower, upper, points


@pytest.mark.parametrize("make", [lambda: tiny_pomdp(3, discount=0.8), lambda: random_momdp(0), lambda: random_momdp(1, num_x=2, num_k=1)])
def test_backups_match_brute_force(make, rng, x64):
    m = f64(make())
    t = point_tables(m, jnp.float64)
    q = np.asarray(mdp_values(arrays_only(m)).q) - rng.uniform(0, 0.5, (m.num_states, m.num_actions, m.num_hidden))
    alphas, lower, upper, points = random_sets(m, rng, q)
    for _ in range(4):
        x = int(rng.integers(m.num_states))
        b = rng.dirichlet(np.ones(m.num_hidden))
        vec, act, lval, uval = backup(t, lower, upper, jnp.asarray(x), jnp.asarray(b))
        want_vec, want_val, want_act = brute_lower_backup(m, alphas, x, b)
        assert float(lval) == pytest.approx(want_val, abs=1e-9)
        np.testing.assert_allclose(np.asarray(vec), want_vec, atol=1e-9)
        assert int(act) == want_act
        assert float(uval) == pytest.approx(brute_upper_backup(m, q, points, x, b), abs=1e-9)


def test_sawtooth_matches_its_definition_and_is_homogeneous(rng, x64):
    m = random_momdp(2)
    q = np.asarray(mdp_values(arrays_only(m)).q)
    _, _, upper, points = random_sets(m, rng, q, n_points=4)
    for x in range(m.num_states):
        b = rng.dirichlet(np.ones(m.num_hidden))
        got = sawtooth(jnp.asarray(b), upper.q[x], upper.corner[x], upper.inv[x], upper.excess[x])
        assert float(got) == pytest.approx(brute_upper(q, points, x, b), abs=1e-9)
        twice = sawtooth(jnp.asarray(2 * b), upper.q[x], upper.corner[x], upper.inv[x], upper.excess[x])
        assert float(twice) == pytest.approx(2 * float(got), abs=1e-9)
        b[0] = 0.0  # a zero where a stored point has none, and one where it has one (bs[0, 0] = 0)
        b /= b.sum()
        got = sawtooth(jnp.asarray(b), upper.q[x], upper.corner[x], upper.inv[x], upper.excess[x])
        assert float(got) == pytest.approx(brute_upper(q, points, x, b), abs=1e-9)


@pytest.mark.parametrize("make", [lambda: tiny_pomdp(0), lambda: random_momdp(3)])
def test_fast_informed_bound_matches_numpy_and_lies_between(make, x64):
    m = f64(make())
    mm = arrays_only(m)
    q_mdp = np.asarray(mdp_values(mm, tol=1e-12).q)
    q, _, _ = fast_informed_bound(point_tables(mm, jnp.float64), jnp.asarray(q_mdp), tol=1e-12)
    q = np.asarray(q)
    g = float(m.discount)
    ref = np.asarray(m.reward, np.float64).copy()  # one FIB sweep at the fixed point, by hand
    for x, a in itertools.product(range(m.num_states), range(m.num_actions)):
        for k, o in itertools.product(range(m.num_branches), range(m.num_observations)):
            ref[x, a] += g * (joint(m, x, a, k, o) @ q[int(m.successor[x, a, k])].T).max(axis=1)
    np.testing.assert_allclose(q, ref, atol=1e-9)
    assert np.all(q <= q_mdp + 1e-9)
    lo, hi = infinite_bracket(m, 8) if m.num_states == 1 else (-np.inf, np.inf)
    assert float((q[0] @ np.asarray(m.initial_belief)).max()) >= lo - 1e-9


def horizon_momdp(m, horizon):
    """A plain POMDP (X = 1) run for ``horizon`` steps: the observed state counts the steps."""
    rep = lambda a: jnp.repeat(jnp.asarray(a, jnp.float64), horizon + 1, axis=0)
    obs = np.asarray(m.observation, np.float64)
    m = m._replace(observation=obs / obs.sum(-1, keepdims=True))  # float32's 0.85 + 0.15 is not 1 in float64
    succ = np.minimum(np.arange(horizon + 1) + 1, horizon)[:, None, None] * np.ones((1, m.num_actions, 1), np.int32)
    term = np.zeros(horizon + 1, bool)
    term[horizon] = True
    return m._replace(successor=jnp.asarray(succ, jnp.int32), branch_prob=rep(m.branch_prob), observation=rep(m.observation),
                      reward=rep(m.reward), terminal=jnp.asarray(term), hidden_transition=rep(m.hidden_transition))


def test_bounds_bracket_short_horizon_tiger_and_close(x64):
    m = horizon_momdp(tiger_momdp(), 4)
    exact = belief_tree_value(m, 4)
    r = point_based(m, time_limit=60, gap_tol=1e-7, dtype=jnp.float64, progress=False, trajectories=8, slots=64)
    assert r.lower_bound - 1e-9 <= exact <= r.upper_bound + 1e-9
    assert r.upper_bound - r.lower_bound < 1e-5  # a finite tree: both bounds reach the optimum


@pytest.mark.slow
def test_tiger_bounds_bracket_the_exact_optimum_and_agree_with_the_grid():
    exact = tiger_exact_value()
    r = point_based(tiger_momdp(), time_limit=60, gap_tol=1e-3, progress=False, trajectories=16, slots=512)
    assert r.lower_bound - 1e-3 <= exact <= r.upper_bound + 1e-3  # float32 rounding
    assert r.upper_bound - r.lower_bound < 1e-3 * abs(exact) + 1e-3
    grid = solve(tiger_momdp(), resolution=50, progress=False, method="grid")
    assert r.lower_bound <= grid.upper_bound + 1e-3 and grid.lower_bound <= r.upper_bound + 1e-3


@pytest.mark.slow
@pytest.mark.parametrize("make", [lambda: tiny_pomdp(2, discount=0.5), lambda: tiny_static_momdp()])
def test_bounds_bracket_brute_force_optimum(make):
    m = make()
    if m.num_states == 1:
        lo, hi = infinite_bracket(m, 8)
    else:  # static hidden value: the belief tree has few distinct nodes
        vh, tail = belief_tree_value(m, 12), 0.5**12 / 0.5
        lo, hi = vh - tail, vh + tail
    r = point_based(m, time_limit=60, gap_tol=1e-5, progress=False, trajectories=8, slots=16)
    assert r.lower_bound <= hi + 1e-4 and r.upper_bound >= lo - 1e-4
    assert r.upper_bound - r.lower_bound < 1e-3


def test_sparse_known_state_values_match_the_dense_ones(x64):
    from coadapt.planning.bounds import known_state_values
    from coadapt.planning.mdp import policy_values

    m = f64(random_momdp(4))
    pols = jnp.asarray([[0, 1, 0], [1, 1, 0]], jnp.int32)
    q, v = known_state_values(point_tables(m, jnp.float64), pols, tol=1e-12)
    np.testing.assert_allclose(np.asarray(q), np.asarray(mdp_values(arrays_only(m), tol=1e-12).q), atol=1e-8)
    np.testing.assert_allclose(np.asarray(v), np.asarray(policy_values(arrays_only(m), pols, tol=1e-12)), atol=1e-8)


def hallway_sized(path, seed=0, num_y=60, num_a=5, num_o=21):
    """A random POMDP of Hallway's size (60 states, 5 actions, 21 observations; sparse moves) written as .pomdp."""
    from coadapt.planning.formats import write_model

    rng = np.random.default_rng(seed)
    trans = np.zeros((num_a, num_y, num_y))
    for a, y in itertools.product(range(num_a), range(num_y)):
        nxt = rng.choice(num_y, size=3, replace=False)
        trans[a, y, nxt] = rng.dirichlet(np.ones(3))
    obs = rng.dirichlet(np.ones(num_o) * 0.3, size=(num_a, num_y))
    m = MOMDP(successor=np.zeros((1, num_a, 1), np.int32), branch_prob=np.ones((1, num_a, 1, num_y)), observation=obs[None],
              reward=rng.uniform(-1, 1, (1, num_a, num_y)), terminal=np.zeros(1, bool), discount=np.asarray(0.95),
              initial_state=np.asarray(0, np.int32), initial_belief=np.full(num_y, 1.0 / num_y), hidden_transition=trans[None, :, None])
    write_model(m, path, "pomdp")
    return path


def test_hallway_sized_grid_is_refused_at_once_saying_what_to_use(tmp_path, capsys):
    from coadapt.cli import main

    path = hallway_sized(tmp_path / "hallway_sized.pomdp")
    assert main(["solve", str(path), "--method", "grid", "--grid-resolution", "4", "--quiet"]) == 2
    err = capsys.readouterr().err
    assert "595,665 points" in err and "use method='point'" in err and "\n" not in err.strip()


@pytest.mark.slow  # end to end: compiles the point-based program
def test_hallway_sized_auto_goes_point_based_with_estimate_and_progress(tmp_path, capsys):
    from coadapt.cli import main

    path = hallway_sized(tmp_path / "hallway_sized.pomdp")
    assert main(["solve", str(path), "--time-limit", "15", "--episodes", "64", "--json"]) == 0
    captured = capsys.readouterr()
    report = json.loads(captured.out)
    assert report["method"] == "point" and report["lower_bound"] <= report["upper_bound"]
    assert "point-based estimate" in captured.err and "[coadapt solve/point] round" in captured.err


@pytest.mark.parametrize("wanted,slots", [(None, 8), ([10], 16), ([27], 64)])
def test_lower_set_grows_to_hold_what_a_round_wanted_to_add(wanted, slots):
    """A set that filled in the middle of a round dropped that round's later improvements: it
    grows until the alphas the round wanted to add fit beside the ones pruning keeps."""
    from coadapt.planning.point_based import _make_room, plain_root

    num_y, n = 6, 8
    eye = np.eye(num_y)  # alpha i is best at its witness belief e_i: pruning keeps all six
    lower = LowerSet(jnp.asarray(np.concatenate([eye, np.zeros((n - num_y, num_y))])[None]), jnp.zeros((1, n), jnp.int32),
                     jnp.asarray([num_y], jnp.int32), jnp.asarray(np.concatenate([eye, np.zeros((n - num_y, num_y))])[None]),
                     jnp.full((1, n, 1, 1), -1, jnp.int32))
    upper = UpperSet(jnp.zeros((1, n, num_y)), jnp.zeros((1, n)), jnp.zeros(1, jnp.int32), jnp.zeros((1, n, num_y)),
                     jnp.zeros((1, n)), jnp.ones((1, 2, num_y)), jnp.ones((1, num_y)))
    b0 = jnp.full(num_y, 1.0 / num_y)
    grown, _ = _make_room(lower, upper, plain_root([0], [1.0], b0), 1 << 10, 256, successor=np.zeros((1, 2, 1), np.int32),
                          wanted=None if wanted is None else np.asarray(wanted))
    assert grown.vectors.shape[1] == slots and int(grown.count[0]) == num_y
    np.testing.assert_array_equal(np.asarray(grown.vectors[0, :num_y]), eye)
    assert not np.asarray(grown.vectors[0, num_y:]).any()


def test_point_solution_saves_and_loads_with_its_sets(tmp_path):
    from coadapt.planning import alpha_policy
    from coadapt.planning.point_based import PointBounds
    from coadapt.planning.store import load_solution, save_solution

    m = tiger_momdp(discount=0.75)
    sol = solve(m, method="point", time_limit=5, progress=False)
    save_solution(sol, m, tmp_path / "tiger.npz")
    back = load_solution(tmp_path / "tiger.npz")
    assert back.method == "point" and isinstance(back.nodes, PointBounds)
    assert isinstance(back.nodes.lower, LowerSet) and isinstance(back.nodes.upper, UpperSet)
    assert back.nodes.rounds == sol.nodes.rounds and back.lower_bound == sol.lower_bound
    for a, b in zip(jax.tree_util.tree_leaves(sol.nodes), jax.tree_util.tree_leaves(back.nodes)):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
    pol, pol_back = alpha_policy(sol, m), alpha_policy(back, m)
    state = pol.init()
    for obs in (0, 1, 1, 0):  # listen and hear left, right, right, left
        assert int(pol.act(state, 0)) == int(pol_back.act(state, 0))
        state = pol.update(state, 0, 0, 0, obs)


def test_pruning_keeps_every_alpha_a_kept_plan_continues_with():
    """Alphas best at no stored belief are dropped, but not one that a kept alpha's plan goes on
    with (else the policy that acts by the best alpha could fall below the lower bound: on
    RockSample(7, 8) it achieved 18.7 against a bound of 20.7); the slots are renumbered."""
    from coadapt.planning.point_based import _make_room, plain_root

    num_y, n = 2, 8
    # state 0: alpha 0 best at its witness, continuing with slot 2 of state 1; alpha 1 dominated, unreferenced
    # state 1: alpha 0 unwitnessed and unreferenced; alpha 1 unwitnessed, referenced by slot 2; alpha 2 referenced by state 0's alpha 0
    vec = np.zeros((2, n, num_y))
    vec[0, 0], vec[0, 1] = [1.0, 1.0], [0.5, 0.5]
    vec[1, 0], vec[1, 1], vec[1, 2] = [-5.0, -5.0], [-4.0, -4.0], [3.0, 3.0]
    succ = np.full((2, n, 1, 1), -1, np.int32)
    succ[0, 0], succ[1, 2] = 2, 1
    act = np.zeros((2, n), np.int32)
    successor = np.asarray([[[1]], [[1]]], np.int32)  # [X, A, K]: every branch goes to state 1
    bel = np.full((2, n, num_y), 0.5)
    lower = LowerSet(jnp.asarray(vec), jnp.asarray(act), jnp.asarray([2, 3], jnp.int32), jnp.asarray(bel), jnp.asarray(succ))
    upper = UpperSet(jnp.zeros((2, n, num_y)), jnp.zeros((2, n)), jnp.zeros(2, jnp.int32), jnp.zeros((2, n, num_y)),
                     jnp.zeros((2, n)), jnp.ones((2, 1, num_y)), jnp.ones((2, num_y)))
    # the root in state 1 sees its alpha 2 as best there anyway: put it in state 0
    kept, _ = _make_room(lower, upper, plain_root([0], [1.0], jnp.asarray([0.5, 0.5])), 64, 64, successor=successor)
    assert np.asarray(kept.count).tolist() == [1, 2]
    np.testing.assert_array_equal(np.asarray(kept.vectors[0, 0]), [1.0, 1.0])
    # state 1 keeps [-4, -4] (referenced by [3, 3]) and [3, 3], in that order; [-5, -5] goes
    np.testing.assert_array_equal(np.asarray(kept.vectors[1, :2]), [[-4.0, -4.0], [3.0, 3.0]])
    assert int(kept.successors[0, 0, 0, 0]) == 1 and int(kept.successors[1, 1, 0, 0]) == 0


def test_the_alpha_policy_achieves_the_lower_bound_after_pruning():
    from coadapt.planning import alpha_policy, evaluate_policy

    m = random_momdp(3, num_x=4, num_a=3, num_k=2, num_y=4, num_o=3, discount=0.9)
    r = point_based(m, time_limit=20, gap_tol=1e-6, progress=False, trajectories=8, slots=8, max_slots=64, max_upper=16)
    assert r.bounds.lower.vectors.shape[1] <= 64
    from coadapt.planning.solve import Solution

    sol = Solution("point", r.bounds.upper.values, None, None, r.lower_bound, r.upper_bound, r.lower_bound,
                   r.upper_bound - r.lower_bound, r.bounds.rounds, r.seconds, r.bounds)
    pv = evaluate_policy(m, alpha_policy(sol, m), jax.random.PRNGKey(0), 4096)
    assert pv.ci95[1] >= r.lower_bound - 1e-4, (pv, r.lower_bound)
