"""The BAM MOMDP: its tables against BAM itself, its solution's bounds, the robot's behaviour."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from coadapt.models import bam
from coadapt.planning import (
    bam_baselines,
    bam_momdp,
    bam_states,
    evaluate_exact,
    evaluate_on_lattice,
    evaluate_policy,
    solution_policy,
    solve,
    state_index,
    validate_momdp,
)
from coadapt.models.bam import DEFAULT_ALPHA_GRID
from coadapt.robots import fixed_robot, mutual_robot
from coadapt.tasks import simulate, table_carrying

KEY = jax.random.PRNGKey(7)


@pytest.fixture(scope="module")
def task():
    return table_carrying()


@pytest.fixture(scope="module")
def model(task):
    return bam_momdp(task, k=3, alpha_grid=DEFAULT_ALPHA_GRID, eps=0.05)


@pytest.fixture(scope="module")
def states(task):
    return bam_states(task, k=3)


@pytest.fixture(scope="module")
def solution(model):
    return solve(model, progress=False)


def hand_dominant(modes, preferred):
    modes = [int(m) for m in modes if m >= 0]
    if not modes:
        return preferred
    best = max(modes.count(m) for m in set(modes))
    return next(m for m in reversed(modes) if modes.count(m) == best)


def test_bam_momdp_tables_follow_bam(task, model, states):
    validate_momdp(model)
    x, a, k, y = model.branch_prob.shape
    assert (x, a, k, y) == (541, 2, 2, 5)
    assert int(model.initial_state) == 0 and int(states.world[0]) == task.start_state
    assert np.all(np.asarray(states.human_modes[0]) == -1)
    world, hm, rm = (np.asarray(v) for v in (states.world, states.human_modes, states.robot_modes))
    succ, bp = np.asarray(model.successor), np.asarray(model.branch_prob)
    alphas = np.asarray(DEFAULT_ALPHA_GRID)
    for i in range(x):
        if task.terminal[world[i]]:
            assert np.all(succ[i] == i)
            continue
        act_h = task.human_mode_action[hand_dominant(hm[i], task.preferred_mode), world[i]]
        act_r = task.human_mode_action[hand_dominant(rm[i], task.preferred_mode), world[i]]
        for ar in range(a):
            for ah in range(k):
                # the branch probability is BAM's equation (SPEC section 3), by hand
                want = 0.95 * (alphas * (ah == act_r) + (1 - alphas) * (ah == act_h)) + 0.05 / 2
                np.testing.assert_allclose(bp[i, ar, ah], want, atol=1e-6)
                j = succ[i, ar, ah]
                assert world[j] == task.next_state[world[i], ar, ah]
                assert hm[j].tolist() == hm[i, 1:].tolist() + [ah] and rm[j].tolist() == rm[i, 1:].tolist() + [ar]
    # expected reward: reaching Goal 1 (10) or Goal 2 (5) in one joint step
    nine = int(np.argmax((world == 9) & (hm[:, -1] == 0)))
    np.testing.assert_allclose(np.asarray(model.reward[nine, 0]), 10 * bp[nine, 0, 0], rtol=1e-6)


def test_every_state_is_reachable_and_indexed(task, model, states):
    succ = np.asarray(model.successor)
    seen, frontier = {0}, [0]
    while frontier:
        frontier = [j for i in frontier for j in succ[i].ravel() if j not in seen and not seen.add(j)]
    assert len(seen) == model.num_states
    for i in range(model.num_states):
        hist = bam.History(states.human_modes[i], states.robot_modes[i])
        assert int(state_index(states, states.world[i], hist)) == i
    assert int(state_index(states, 10, bam.empty_history(3))) == -1  # never happens: sessions start at 4


def test_policy_belief_update_is_bams(task, model, solution):
    pol = solution_policy(solution, model)
    tables = bam.task_tables(task)
    grid = jnp.asarray(DEFAULT_ALPHA_GRID)
    rng = np.random.default_rng(0)
    for _ in range(5):
        state, x_m, hist, s = pol.init(), 0, bam.empty_history(3), task.start_state
        log_b = jnp.log(jnp.full(5, 0.2))
        for _ in range(12):
            if task.terminal[s]:
                break
            a_r, a_h = int(rng.integers(2)), int(rng.integers(2))
            mh, mr = bam.mode_actions(tables, hist, s, task.preferred_mode)
            log_b = bam.belief_update(log_b, grid, 0.05, mh, mr, a_h, num_actions=2)
            state = pol.update(state, x_m, a_r, a_h, 0)
            np.testing.assert_allclose(np.exp(np.asarray(state.log_belief)), np.exp(np.asarray(log_b)), atol=1e-5)
            hist = bam.observe(tables, hist, s, a_r, a_h)
            x_m, s = int(model.successor[x_m, a_r, a_h]), int(task.next_state[s, a_r, a_h])


def test_default_model_gap_under_a_tenth_of_a_percent(model, solution):
    assert solution.method == "lattice"
    assert solution.upper_bound >= solution.lower_bound
    assert solution.gap < 1e-3
    exact = evaluate_exact(model, solution)
    assert solution.lower_bound - 1e-4 <= exact.mean <= solution.upper_bound + 1e-4
    sim = evaluate_policy(model, solution_policy(solution, model), KEY, 8000)
    assert abs(sim.mean - exact.mean) <= 4 * sim.stderr


def test_lattice_and_grid_solvers_agree_within_bounds(model, solution):
    grid = solve(model, resolution=4, method="grid", progress=False, tol=1e-4)
    assert grid.upper_bound >= solution.lower_bound - 1e-4  # both bound the same optimum
    assert grid.lower_bound <= solution.upper_bound + 1e-4 and grid.lower_bound >= solution.lower_bound - 0.02
    assert grid.upper_bound - solution.upper_bound < 0.1  # a coarse grid is a looser upper bound
    pv = evaluate_on_lattice(model, solution_policy(grid, model), cap=30)  # the grid policy, exactly
    assert pv.ci95[0] <= solution.upper_bound + 1e-4 and pv.ci95[1] <= grid.upper_bound + 1e-4
    assert pv.ci95[1] >= solution.lower_bound - 0.01  # and it is a good policy


def test_simulator_agrees_with_the_momdp_value(task, model, solution):
    """The robot in `coadapt.tasks.simulate` against BAM humans drawn from the prior earns V."""
    n = 4000
    alpha = np.asarray(DEFAULT_ALPHA_GRID)[np.arange(n) % 5]
    people = bam.Params.create(alpha=alpha, eps=0.05, preferred_mode=task.preferred_mode)
    _, out = simulate(task, mutual_robot(task, solution, model), bam.human_policy(task, k=3), people, KEY, max_steps=200)
    ret = np.asarray(out.discounted_return)[:, 0]
    assert abs(ret.mean() - solution.lower_bound) <= 4 * ret.std() / np.sqrt(n) + 1e-3


def test_robot_behaviour_as_in_the_paper(task, model, solution):
    """BAM paper Fig. 2 and 5: insist on Goal 1 first; comply with a non-adaptive human; lead an adaptive one."""
    people = bam.Params.create(alpha=[0.0, 1.0], eps=0.0, preferred_mode=task.preferred_mode)
    _, out = simulate(task, mutual_robot(task, solution, model), bam.human_policy(task, k=3), people, KEY)
    final = np.asarray(out.final_state)[:, 0]
    assert final.tolist() == [0, 10]
    stubborn = np.asarray(out.robot_action[0, 0])[np.asarray(out.mask[0, 0])]
    adaptive = np.asarray(out.robot_action[1, 0])[np.asarray(out.mask[1, 0])]
    assert stubborn[0] == 0 and stubborn[1] == 0  # insists on cw (Goal 1) at first ...
    assert stubborn[-1] == 1  # ... then complies (ccw, Goal 2)
    assert np.all(adaptive == 0)  # keeps to Goal 1 with the adaptive human
    # its belief moves the right way
    pol = solution_policy(solution, model)
    st, x = pol.init(), 0
    for _ in range(3):
        st = pol.update(st, x, 0, 1, 0)
        x = int(model.successor[x, 0, 1])
    assert int(jnp.argmax(st.log_belief)) == 0


def test_policy_beats_the_baselines(task, model, states, solution):
    for name, pol in bam_baselines(task, model, states).items():
        pv = evaluate_policy(model, pol, KEY, 4000, tail=1e-3)
        assert pv.mean - 4 * pv.stderr <= solution.upper_bound, name
        assert pv.mean <= solution.lower_bound + 4 * pv.stderr, name
        if name != "fixed":  # (the Fixed robot's interval is wide: stubborn humans push it past the cap)
            exact = evaluate_on_lattice(model, pol, cap=30)
            assert exact.ci95[1] - exact.ci95[0] < 0.01, name
            assert exact.ci95[0] - 4 * pv.stderr <= pv.mean <= exact.ci95[1] + 4 * pv.stderr, name
            assert exact.ci95[1] <= solution.upper_bound + 1e-4, name
    fixed = bam_baselines(task, model, states)["fixed"]
    assert evaluate_policy(model, fixed, KEY, 2000, tail=1e-3).mean < solution.lower_bound - 0.5
    # the MOMDP Fixed policy is the Fixed robot
    people = bam.Params.create(alpha=[0.5], eps=0.0, preferred_mode=task.preferred_mode)
    _, out = simulate(task, fixed_robot(task), bam.human_policy(task, k=3), people, KEY)
    assert np.all(np.asarray(out.robot_action)[np.asarray(out.mask)] == 0)


def test_long_horizon_variant_within_a_tenth_of_a_percent():
    task = table_carrying(num_angles=43, start_state=19, discount=0.95 ** (1 / 3))
    m = bam_momdp(task, k=3)
    sol = solve(m, progress=False)
    assert sol.method == "lattice" and sol.gap < 1e-3


def test_prior_changes_the_plan(task):
    """A population believed stubborn makes the robot comply at once."""
    m = bam_momdp(task, k=3, prior=[0.96, 0.01, 0.01, 0.01, 0.01])
    sol = solve(m, progress=False)
    assert int(solution_policy(sol, m).act(solution_policy(sol, m).init(), 0)) == 1


@pytest.mark.parametrize("kw", [dict(eps=0.0), dict(eps=0.0, alpha_grid=(0.0, 1.0)), dict(prior=[0.5, 0.0, 0.0, 0.0, 0.5])])
def test_zero_likelihoods_and_zero_prior_mass_stay_finite(task, kw):
    m = bam_momdp(task, k=3, **kw)
    sol = solve(m, progress=False)
    assert np.all(np.isfinite(np.asarray(sol.q))) and np.all(np.isfinite(np.asarray(sol.upper)))
    exact = evaluate_exact(m, sol)
    assert sol.lower_bound - 1e-4 <= exact.mean <= sol.upper_bound + 1e-4
    assert sol.gap < 1e-3


def test_history_two_acts_like_history_one(task):
    """With two modes, the most frequent of two steps (ties to the most recent) is the most recent."""
    v1 = solve(bam_momdp(task, k=1), progress=False)
    v2 = solve(bam_momdp(task, k=2), progress=False)
    assert v1.lower_bound == pytest.approx(v2.lower_bound, abs=1e-5)
    assert v1.upper_bound == pytest.approx(v2.upper_bound, abs=1e-5)


def test_robot_carries_its_belief_across_sessions(task, model, solution):
    people = bam.Params.create(alpha=[0.0], eps=0.0, preferred_mode=task.preferred_mode)
    first = lambda out, j: np.asarray(out.robot_action[0, j])[np.asarray(out.mask[0, j])]
    _, out = simulate(task, mutual_robot(task, solution, model), bam.human_policy(task, k=3), people, KEY, num_sessions=2)
    assert first(out, 0)[0] == 0 and np.all(first(out, 1) == 1)  # learned: complies from the start of round 2
    _, out = simulate(task, mutual_robot(task, solution, model, carry_belief=False), bam.human_policy(task, k=3), people, KEY,
                      num_sessions=2)
    assert first(out, 1)[0] == 0  # forgot: insists again


def test_default_cap_grows_until_the_gap_is_met(model):
    from coadapt.planning import default_cap

    sol = solve(model, progress=False, gap_tol=5e-5)
    assert sol.nodes.cap > default_cap(float(model.discount))
    assert sol.gap <= 5e-5 or sol.nodes.cap == 64
