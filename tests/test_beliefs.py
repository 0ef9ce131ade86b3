"""Beliefs that become impossible (SPEC section 6): -inf, never NaN; an error naming the step."""

import jax.numpy as jnp
import numpy as np
import pytest

from coadapt.errors import ImpossibleObservation, InputError
from coadapt.models import bam
from coadapt.planning import bam_momdp, belief_update, make_step, qmdp_policy, replay_beliefs, solution_policy, solve
from coadapt.planning.policy import is_impossible
from coadapt.tasks import table_carrying

GRID = jnp.array([0.0, 0.25, 0.5, 0.75, 1.0])


def path_to_dead_branch(m):
    """``(actions, branches, (x, a, k))``: possible steps from the start to a state with a
    branch that no hidden value allows (breadth first), and that branch."""
    live = np.asarray(m.branch_prob).max(axis=-1) > 0  # [X, A, K]
    succ = np.asarray(m.successor)
    paths, frontier = {int(m.initial_state): []}, [int(m.initial_state)]
    while frontier:
        x = frontier.pop(0)
        dead = np.argwhere(~live[x])
        if len(dead) and paths[x]:
            a, k = (int(v) for v in dead[0])
            steps = paths[x]
            return [s[0] for s in steps], [s[1] for s in steps], (x, a, k)
        for a, k in np.argwhere(live[x]):
            nxt = int(succ[x, a, k])
            if nxt not in paths:
                paths[nxt] = paths[x] + [(int(a), int(k))]
                frontier.append(nxt)
    raise AssertionError("no dead branch after a first step")


@pytest.fixture(scope="module")
def eps0():
    """The BAM MOMDP with eps = 0, its lattice policy, and a path to a branch no alpha allows."""
    m = bam_momdp(table_carrying(), eps=0.0)
    return m, solution_policy(solve(m, progress=False), m), path_to_dead_branch(m)


def test_bam_update_of_an_impossible_action_is_minus_inf_not_nan():
    # eps = 0 and m_h == m_r: the other action has probability zero for every alpha
    lb = bam.belief_update(jnp.log(jnp.full(5, 0.2)), GRID, 0.0, 1, 1, 0, num_actions=2)
    assert np.all(np.isneginf(np.asarray(lb)))
    again = bam.belief_update(lb, GRID, 0.05, 1, 0, 1, num_actions=2)  # it stays impossible
    assert np.all(np.isneginf(np.asarray(again)))


def test_bam_update_that_rules_out_some_values_stays_normalised():
    lb = bam.belief_update(jnp.log(jnp.full(5, 0.2)), GRID, 0.0, 1, 0, 0, num_actions=2)  # followed the robot
    b = np.exp(np.asarray(lb))
    assert b[0] == 0.0 and b.sum() == pytest.approx(1.0)


def test_check_belief_raises_impossible_observation_naming_the_place():
    lb = bam.belief_update(jnp.log(jnp.array([1.0, 0.0])), jnp.array([0.0, 1.0]), 0.0, 1, 0, 0, num_actions=2)
    with pytest.raises(ImpossibleObservation, match="session s1, step 3: .*probability zero"):
        bam.check_belief(lb, "session s1, step 3")
    bam.check_belief(jnp.log(jnp.array([0.5, 0.5])), "fine")


def test_empty_history_refuses_k_below_one():
    with pytest.raises(InputError, match="k must be >= 1"):
        bam.empty_history(0)


def test_planner_belief_of_an_impossible_step_is_minus_inf_for_good(eps0):
    m, pol, (_, _, (x, a, k)) = eps0
    b = belief_update(m, jnp.log(m.initial_belief), x, a, k)
    assert np.all(np.isneginf(np.asarray(b)))
    state = pol.update(pol.init(), x, a, k)
    assert bool(is_impossible(state)) and not bool(is_impossible(pol.init()))
    assert bool(is_impossible(pol.update(state, x, a, 1 - k)))


def test_control_loop_step_raises_naming_the_step(eps0):
    m, pol, (actions, branches, (x_dead, a, k)) = eps0
    step = make_step(pol, m)
    state, x = pol.init(), 0
    for a_t, k_t in zip(actions, branches):
        state, x, _ = step(state, x, a_t, k_t)
    assert int(x) == x_dead
    t = len(actions)
    with pytest.raises(ImpossibleObservation, match=rf"^step {t}: branch {k} and observation 0 after action {a} in observed state {x_dead}"):
        step(state, x, a, k)
    assert step.steps == t + 1


def test_control_loop_step_is_fine_on_possible_steps():
    m = bam_momdp(table_carrying())
    pol = qmdp_policy(m)
    step = make_step(pol, m)
    state, x, a = pol.init(), 0, 0
    for t in range(6):
        state, x, a = step(state, x, a, t % 2)
    assert np.isfinite(np.asarray(state.log_belief)).any() and step.steps == 6


def test_replay_raises_naming_the_step_index(eps0):
    m, pol, (actions, branches, (_, a, k)) = eps0
    good = replay_beliefs(pol, m, actions, branches)
    assert good.shape == (len(actions) + 1, m.num_hidden) and np.all(np.isfinite(np.asarray(good)))
    with pytest.raises(ImpossibleObservation, match=rf"^step {len(actions)}: branch {k}"):
        replay_beliefs(pol, m, actions + [a, a], branches + [k, 1 - k])
