"""Planning against the blend: the best response against brute force, the eta-MOMDP against it,
and the belief robot playing it in the simulator."""

import jax
import numpy as np
import pytest

from coadapt.errors import InputError
from coadapt.models import habit as hb
from coadapt.planning import solve
from coadapt.planning.habit import best_response, blend_momdp
from coadapt.planning.policy import lookahead_q, solution_policy
from coadapt.robots import belief_robot
from coadapt.tasks import get_task, simulate


@pytest.fixture(scope="module")
def setting():
    task = get_task("recipe")
    opt = np.asarray(hb.optimal_probs(hb.optimal(task), eps=0.1))
    study = hb.simulate_study(task, jax.random.PRNGKey(5), np.full(4, 0.5), solo_sessions=5, joint_sessions=0)
    return task, np.asarray(study.params.habit[0]), opt


def _brute_best_response(task, probs):
    x_n, r_n, h_n = task.next_state.shape
    v = np.zeros(x_n)
    for _ in range(5000):
        q = np.zeros((x_n, r_n))
        for x in range(x_n):
            if task.terminal[x]:
                continue
            for r in range(r_n):
                q[x, r] = sum(probs[x, h] * (task.reward[x, r, h] + task.discount * v[task.next_state[x, r, h]])
                              for h in range(h_n))
        v_new = q.max(1)
        if np.abs(v_new - v).max() < 1e-12:
            break
        v = v_new
    return q


@pytest.mark.parametrize("eta", [0.0, 0.6, 1.0])
def test_best_response_matches_brute_force(setting, eta):
    task, habit, opt = setting
    probs = np.asarray(hb.action_probs(eta, habit, opt), np.float64)
    br = best_response(task, probs)
    ref = _brute_best_response(task, probs)
    np.testing.assert_allclose(br.q, ref, atol=2e-4)
    live = ~np.asarray(task.terminal)
    np.testing.assert_allclose(ref[live, br.actions[live]], ref[live].max(1), atol=2e-4)


def test_best_response_earns_its_value_in_the_simulator(setting):
    from coadapt.tasks.robots import state_table_robot

    task, habit, opt = setting
    eta = 0.7
    br = best_response(task, np.asarray(hb.action_probs(eta, habit, opt)))
    people = hb.Params.create(np.full(4000, eta), habit, opt)
    _, out = simulate(task, state_table_robot(br.actions), hb.human_policy(task), people, jax.random.PRNGKey(1))
    ret = np.asarray(out.discounted_return).ravel()
    assert abs(ret.mean() - br.values[task.start_state]) < 3 * ret.std() / np.sqrt(ret.size) + 0.02


def test_eta_momdp_at_a_known_eta_is_the_best_response(setting):
    task, habit, opt = setting
    grid = (0.0, 0.5, 1.0)
    m = blend_momdp(task, habit, opt, eta_grid=grid, prior=[0.0, 1.0, 0.0])
    sol = solve(m, progress=False)
    br = best_response(task, np.asarray(hb.action_probs(0.5, habit, opt)))
    assert sol.lower_bound - 1e-3 <= br.values[task.start_state] <= sol.upper_bound + 1e-3


def test_eta_momdp_is_at_least_the_best_response_to_the_mean(setting):
    """Against a prior over eta, the MOMDP's value is at least the mean-eta best response's value."""
    task, habit, opt = setting
    grid = np.array([0.0, 1.0])
    m = blend_momdp(task, habit, opt, eta_grid=grid, prior=[0.5, 0.5])
    sol = solve(m, progress=False)
    br = best_response(task, np.asarray(hb.action_probs(0.5, habit, opt)))
    # the mean-eta response's value under the prior: average its value against each eta exactly
    values = []
    for eta in grid:
        probs = np.asarray(hb.action_probs(eta, habit, opt), np.float64)
        ref = _brute_best_response(task, probs)  # only used for the shape; evaluate the fixed policy below
        x_n = task.num_states
        v = np.zeros(x_n)
        for _ in range(3000):
            v = np.array([0.0 if task.terminal[x] else sum(
                probs[x, h] * (task.reward[x, br.actions[x], h] + task.discount * v[task.next_state[x, br.actions[x], h]])
                for h in range(probs.shape[1])) for x in range(x_n)])
        values.append(v[task.start_state])
        assert ref.shape == (x_n, len(task.robot_actions))
    assert sol.upper_bound >= np.mean(values) - 1e-3


def test_zero_probability_branches_do_not_break_the_belief_policy(setting):
    """Invalid human actions have probability zero: the lookahead stays finite and the robot acts sensibly."""
    task, habit, opt = setting
    m = blend_momdp(task, habit, opt)
    sol = solve(m, progress=False)
    policy = solution_policy(sol, m)
    from coadapt.planning.mdp import arrays_only

    q = np.asarray(lookahead_q(arrays_only(m), jax.numpy.asarray(sol.upper), sol.nodes.resolution, policy.init().log_belief,
                               task.start_state))
    assert np.isfinite(q).all()
    robot = belief_robot(m, sol)
    people = hb.Params.create(np.array([0.0, 1.0] * 200), habit, opt)
    _, out = simulate(task, robot, hb.human_policy(task), people, jax.random.PRNGKey(0))
    ret = np.asarray(out.discounted_return).ravel()
    assert ret.mean() > 0.9 * sol.lower_bound   # before the fix every action was 0 and the return was negative
    assert np.asarray(out.final_state == task.goal_state("done")).mean() == 1.0


def test_bad_tables_are_refused(setting):
    task, habit, opt = setting
    with pytest.raises(InputError, match="habit"):
        blend_momdp(task, habit[:-1], opt)
    with pytest.raises(InputError, match="eta_grid"):
        blend_momdp(task, habit, opt, eta_grid=(0.5, 1.5))
    with pytest.raises(InputError, match="prior"):
        blend_momdp(task, habit, opt, prior=[1.0])
