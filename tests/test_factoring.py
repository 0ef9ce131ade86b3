"""The observed part of flat models: the classes, the factored MOMDP, and solving through them."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from coadapt.planning import alpha_policy, evaluate_policy, solve, validate_momdp
from coadapt.planning.classic import tag_momdp
from coadapt.planning.factoring import observed_classes, point_based_flat, prepare_flat
from coadapt.planning.formats.joint import flatten_momdp
from coadapt.planning.point_based import point_based

from test_planning import infinite_bracket
from test_point_based import random_momdp


def merged_flat(seed=0, num_x=3, num_y=2, discount=0.5):
    """A flat model whose observations reveal the observed state except one, shared by every
    state (as Tag's "yes"), started uniformly over two observed states: its start spans classes."""
    m = random_momdp(seed, num_x=num_x, num_a=2, num_k=1, num_y=num_y, num_o=2, discount=discount)
    flat = flatten_momdp(jax.tree_util.tree_map(np.asarray, m))
    obs = np.asarray(flat.observation)  # [1, A, S, X O]: observation x' * 2 + o
    shared = obs[..., 0::2].sum(-1, keepdims=True)  # o = 0 of every x' becomes one observation
    obs = np.concatenate([shared, obs[..., 1::2]], axis=-1)
    b0 = np.zeros(flat.num_hidden)
    b0[:2 * num_y] = 1.0 / (2 * num_y)
    flat = flat._replace(observation=obs, initial_belief=b0, observation_labels=())
    validate_momdp(flat)
    return flat


def closed(m, cls):
    """Brute force: from every class, action and observation, the reachable states lie in one class."""
    trans = np.asarray(m.hidden_transition)[0, :, 0] > 0
    obs = np.asarray(m.observation)[0] > 0
    for c in np.unique(cls):
        for a in range(m.num_actions):
            for o in range(m.num_observations):
                reach = trans[a][cls == c].any(0) & obs[a, :, o]
                if len(np.unique(cls[reach])) > 1:
                    return False
    return True


def test_classes_are_closed_and_the_finest_such():
    flat = flatten_momdp(tag_momdp())
    cls = observed_classes(flat)
    assert closed(flat, cls)
    x_of = np.repeat(np.arange(30), 29)  # the builder's observed state of each flat state
    assert all(len(np.unique(x_of[cls == c])) == 1 for c in np.unique(cls))  # never coarser than the robot's cell
    # the finest: merging nothing more is needed, and splitting any class breaks closure
    rng = np.random.default_rng(0)
    for c in rng.choice(np.nonzero(np.bincount(cls) > 1)[0], 5, replace=False):
        split = cls.copy()
        members = np.nonzero(cls == c)[0]
        split[members[: len(members) // 2]] = cls.max() + 1
        assert not closed(flat, split)


def test_a_model_whose_observations_hide_where_it_goes_is_not_factored():
    m = random_momdp(0, num_x=3, num_a=2, num_k=2, num_y=2, num_o=2)  # two observed successors per step
    flat = flatten_momdp(jax.tree_util.tree_map(np.asarray, m))
    assert len(np.unique(observed_classes(flat))) == 3  # its observations name the observed state
    blind = flat._replace(observation=np.ones_like(np.asarray(flat.observation))[..., :1], observation_labels=())
    assert len(np.unique(observed_classes(blind))) == 1  # without them nothing stays known
    assert prepare_flat(blind) is None


def test_the_factored_model_is_a_valid_momdp_with_the_flat_tables():
    flat = merged_flat()
    fs = prepare_flat(flat)
    f = fs.factored
    validate_momdp(f.momdp)
    # every flat state's reward and observations reappear at its (class, position)
    rew = np.asarray(flat.reward)[0]
    np.testing.assert_allclose(f.momdp.reward[f.state_class, :, f.position], rew.T)
    # the root's successors and the rest carry the whole mass of each first action
    reward, x, b, rest_lo, rest_up, _ = f.root
    assert np.all(rest_lo <= rest_up + 1e-12)
    assert np.any(rest_up != 0)  # the shared observation leaves the class unknown
    mass = b.sum((1, 2))
    assert np.all(mass <= 1 + 1e-6) and np.any(mass < 0.99)  # the rest spans classes


def test_bounds_through_the_classes_bracket_the_flat_optimum_and_agree_with_the_flat_solve(x64):
    flat = merged_flat(seed=1)
    lo, hi = infinite_bracket(flat, 7)
    r = point_based_flat(prepare_flat(flat, jnp.float64), time_limit=60, max_rounds=1, gap_tol=1e-6, dtype=jnp.float64,
                         progress=False, trajectories=8, slots=16)
    assert r.bounds.rounds > 0 and r.lower_bound <= hi + 1e-9 and r.upper_bound >= lo - 1e-9
    plain = point_based(flat, time_limit=60, max_rounds=1, gap_tol=1e-6, dtype=jnp.float64, progress=False, trajectories=8,
                        slots=16)
    assert r.lower_bound <= plain.upper_bound + 1e-9 and plain.lower_bound <= r.upper_bound + 1e-9
    # the start's successors that span classes are bounded by the blind policies and the fast
    # informed bound (`coadapt.planning.factoring`): a little looser than the flat solve here
    assert r.lower_bound >= plain.lower_bound - 1e-3 and r.upper_bound - r.lower_bound < 5e-3


def test_the_flat_policy_achieves_the_bound_and_solve_says_it_factors(capsys):
    flat = merged_flat(seed=1)
    sol = solve(flat, method="point", time_limit=5, gap_tol=1e-4)
    err = capsys.readouterr().err
    assert "observed classes" in err and "point-based estimate" in err
    assert sol.nodes.lower.vectors.shape[2] == flat.num_hidden
    v = evaluate_policy(flat, alpha_policy(sol, flat), jax.random.PRNGKey(0), 8192)
    assert v.mean + 3 * v.stderr >= sol.lower_bound - 1e-3
    assert sol.lower_bound <= sol.upper_bound


@pytest.mark.slow
def test_flat_tag_with_an_unknown_start_solves_through_its_classes():
    """The builder's Tag, flattened and started anywhere (as SARSOP's TagAvoid.pomdp): a
    certified lower bound near -6 after 60 s (-6.02 on two quiet cores; the known start reaches
    about -5.83, and solved flat, without its classes, the bound stays near -9)."""
    flat = flatten_momdp(tag_momdp())
    b0 = np.zeros(flat.num_hidden)
    b0[: 29 * 29] = 1.0 / (29 * 29)
    r = point_based_flat(prepare_flat(flat._replace(initial_belief=b0)), time_limit=60, progress=False)
    assert -6.3 < r.lower_bound < r.upper_bound  # margin for a shared machine


def test_a_solution_through_the_classes_saves_and_loads_and_acts_the_same(tmp_path):
    from coadapt.planning.store import load_solution, save_solution

    flat = merged_flat(seed=1)
    sol = solve(flat, method="point", time_limit=2, progress=False)
    save_solution(sol, flat, tmp_path / "flat.npz")
    back = load_solution(tmp_path / "flat.npz")
    assert back.lower_bound == sol.lower_bound and back.upper_bound == sol.upper_bound
    for a, b in zip(jax.tree_util.tree_leaves(sol.nodes), jax.tree_util.tree_leaves(back.nodes)):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
    pol, pol_back = alpha_policy(sol, flat), alpha_policy(back, flat)
    v, v_back = (evaluate_policy(flat, p, jax.random.PRNGKey(3), 256) for p in (pol, pol_back))
    assert v.mean == v_back.mean
