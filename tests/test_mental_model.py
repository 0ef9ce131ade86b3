"""The cross-training mental model, its robot and the rollout over decision states.

Hand-computed counts and rewards on tiny cases; value iteration, the rollout and the
entropy rate against float64 NumPy twins; on place-and-drill, a robot learned from one
simulated user's demonstrations drills as that user's type does and loses reward as the
user deviates (thesis Sec. 5.7.1).
"""

import jax
import numpy as np
import pytest

from coadapt.errors import InputError
from coadapt.logs import sessions_from_arrays
from coadapt.models import bam
from coadapt.models.mental_model import (entropy_rate, forward_update, from_demonstrations, initial_model,
                                         next_action_probs, rotation_update, similarity, solve, standstills,
                                         transition)
from coadapt.robots import cross_training_robot, decision_robot, decision_values, replaying_user, rollout_decisions
from coadapt.tasks import (decisions, expert_rewards, get_task, rollout, simulate, simulate_demonstrations,
                           task_arrays)

CW, CCW = 0, 1
WAIT = 3
PLACING = ["place_A", "place_B", "place_C"]
NUM_EPISODES, MAX_STEPS = 4000, 60  # one rollout program for the whole file


@pytest.fixture(scope="module")
def carrying():
    task = get_task("table-carrying")
    return task, decisions(task)


@pytest.fixture(scope="module")
def drill():
    task = get_task("place-and-drill")
    return task, decisions(task)


def _labels(task, states):
    return [task.state_labels.index(s) for s in states]


# ------------------------------------------------------------------ counts and rewards by hand


def test_counts_and_pre_observation_counts_by_hand(carrying):
    task, d = carrying
    prior = np.zeros((11, 2, 2))
    prior[:, CW] = [0.8, 0.2]
    prior[:, CCW] = [0.2, 0.8]
    logs = sessions_from_arrays([[4, 5, 6], [4, 4, 0]], [[CW, CW, CW], [CW, CCW, 0]], [[CW, CW, CCW], [CCW, CCW, 0]],
                                [[True] * 3, [True, True, False]], [0, 1], task)
    m = forward_update(initial_model(d, prior, pre_observation_count=3.0), d, logs)
    expected = np.zeros((11, 2, 2))
    for z, r, h in [(4, CW, CW), (5, CW, CW), (6, CW, CCW), (4, CW, CCW), (4, CCW, CCW)]:
        expected[z, r, h] += 1
    np.testing.assert_array_equal(m.counts, expected)
    np.testing.assert_allclose(m.prior_counts, 3.0 * prior)
    p = next_action_probs(m)
    np.testing.assert_allclose(p[4, CW], [3.4 / 5, 1.6 / 5])  # (3 * [.8, .2] + [1, 1]) / 5
    np.testing.assert_allclose(p[4, CCW], [0.6 / 4, 3.4 / 4])  # (3 * [.2, .8] + [0, 1]) / 4
    np.testing.assert_allclose(p[7, CW], [0.8, 0.2])  # never seen: the prior
    t = transition(m)
    assert t[4, CW, 5] == pytest.approx(0.68) and t[4, CW, 4] == pytest.approx(0.32)
    assert t[4, CCW, 3] == pytest.approx(0.85) and t[4, CCW, 4] == pytest.approx(0.15)
    np.testing.assert_allclose(t.sum(axis=-1), 1.0)
    # the original is untouched (pure updates)
    assert initial_model(d, prior, 3.0).counts.sum() == 0


def test_uniform_prior_is_over_the_valid_next_human_actions(drill):
    task, d = drill
    m = initial_model(d, pre_observation_count=2.0)
    z = d.labels.index("PEE|place_B")  # holes P P E before the robot acts
    # drill A: DPE, then C may be placed or the human waits
    assert m.prior_counts[z, 0].tolist() == [0.0, 0.0, 1.0, 1.0]
    # wait: PPE, the same two
    assert m.prior_counts[z, WAIT].tolist() == [0.0, 0.0, 1.0, 1.0]
    z = d.labels.index("PPE|place_C")
    assert m.prior_counts[z, WAIT].tolist() == [0.0, 0.0, 0.0, 2.0]  # all placed: only wait
    np.testing.assert_allclose(next_action_probs(m)[z, WAIT], [0, 0, 0, 1])


def test_rotation_update_adds_r_per_demonstration(drill):
    task, d = drill
    states = _labels(task, ["EEE", "PEE", "PPE", "PPP", "DPP", "DDP"])  # safe, A B C
    full = ([states], [[WAIT, WAIT, WAIT, 0, 1, 2]], [[0, 1, 2, WAIT, WAIT, WAIT]], [[True] * 6])
    short = ([states[:2] + [0] * 4], [[WAIT, WAIT] + [0] * 4], [[0, 1] + [0] * 4], [[True, True] + [False] * 4])
    logs = sessions_from_arrays(*(a + b for a, b in zip(full, short)), [0, 0], task)
    m = rotation_update(initial_model(d), d, logs, r=2.5)
    expected = np.zeros_like(m.reward)
    shown = [("EEE|place_A", WAIT)] * 2 + [("PEE|place_B", WAIT)] * 2 + [
        ("PPE|place_C", WAIT), ("PPP|wait", 0), ("DPP|wait", 1), ("DDP|wait", 2)]
    for label, a in shown:
        expected[d.labels.index(label), a] += 2.5
    np.testing.assert_allclose(m.reward, expected)  # the short session's last step counts; the opening does not
    assert m.demonstrated.sum() == 8 and m.demonstrated[d.start].sum() == 0
    assert m.counts.sum() == 0  # rewards only
    # forward counts of the same logs skip the short session's last step (its next action is unknown)
    m = forward_update(m, d, logs)
    assert m.counts.sum() == 7 + 2


def test_from_demonstrations_is_both_updates(drill, learned):
    task, d = drill
    logs = learned["safe"][0]
    m = from_demonstrations(d, logs, pre_observation_count=0.5, r=3.0)
    ref = rotation_update(forward_update(initial_model(d, pre_observation_count=0.5), d, logs), d, logs, r=3.0)
    for a, b in zip(m, ref):
        np.testing.assert_array_equal(a, b)


def _late_drill_demonstrations(task):
    """A safe user's three demonstrations, order C, A, B; in the third the drill of A is put off by one step: both
    wait once with every hole full (PPD), then the robot drills A and B."""
    labels = ["EEE", "EEP", "PEP", "PPP", "PPD", "DPD", "DPD"]
    x_clean = _labels(task, labels[:6]) + [0]
    x_late = _labels(task, labels[:5] + ["PPD", "DPD"])
    r_clean, h_clean = [WAIT, WAIT, WAIT, 2, 0, 1, 0], [2, 0, 1, WAIT, WAIT, WAIT, 0]
    r_late, h_late = [WAIT, WAIT, WAIT, 2, WAIT, 0, 1], [2, 0, 1, WAIT, WAIT, WAIT, WAIT]
    clean_mask = [True] * 6 + [False]
    return sessions_from_arrays([x_clean, x_clean, x_late], [r_clean, r_clean, r_late], [h_clean, h_clean, h_late],
                                [clean_mask, clean_mask, [True] * 7], [0, 0, 0], task)


def _steps_to_goal(d, policy, human_probs, limit: int = 50):
    """Steps from the start to a terminal state along a deterministic person's path (None: not in ``limit``)."""
    z = d.start
    for step in range(limit):
        if d.terminal[z]:
            return step
        r = int(policy[z])
        z = int(d.successor[z, r, int(np.argmax(human_probs[z, r]))])
    return None


def test_standstills_are_the_certain_self_loops(carrying, drill):
    task, d = drill
    stay = standstills(d)
    for z, a in zip(*np.nonzero(stay)):
        valid = d.human_valid[z, a]
        assert not d.terminal[z] and valid.any() and np.all(d.successor[z, a][valid] == z)
    full = [label for label in task.state_labels if "E" not in label and label != "DDD"]
    assert sorted(d.labels[z] for z in np.flatnonzero(stay[:, WAIT])) == sorted(f"{x}|wait" for x in full)
    assert not np.any(stay & d.robot_valid & (np.arange(4) != WAIT))  # a valid drill always moves the task
    # a wait while a hole is empty is no standstill (the human may place next), nor a move at the goal
    assert not stay[d.labels.index("PPE|wait"), WAIT] and not stay[d.terminal].any()
    assert not standstills(carrying[1]).any()  # table carrying: a push of the human can always move the table


@pytest.mark.parametrize("prior, r, discount", [("contrary", 5.0, 0.9), (None, 1.0, None), ("task", 1.0, None)])
def test_a_pause_with_every_hole_full_is_no_rewarded_loop(drill, prior, r, discount):
    """Regression: a demonstration in which both waited one step with every hole full (a standstill: the robot's wait
    brings the team back to the same decision state, the human can only wait) was rewarded as a preference, so
    ``R(PPD|wait, wait) = R0 + r`` on a self-loop, once positive worth more than finishing: the learned robot never
    finished (8 of 72 simulated users of the robustness study, thesis protocol). The pause is not rewarded; the drill
    that followed it is, and the greedy policy reaches the goal from the start as the demonstrations did."""
    task, d = drill
    logs = _late_drill_demonstrations(task)
    initial = expert_rewards(d)[0] if prior == "contrary" else prior  # a safe user: the efficient expert's reward
    m = from_demonstrations(d, logs, r=r, initial_reward=initial)
    _, policy = solve(m, d, discount=discount)
    policy = np.asarray(policy)
    user = replaying_user(d, logs, eps=0.0)
    assert _steps_to_goal(d, policy, user) == 7  # the opening and six steps: place C, A, B, drill C, A, B
    z = d.labels.index("PPD|wait")
    assert task.robot_actions[policy[z]] == "drill_A"
    m0 = initial_model(d, initial_reward=initial)
    assert m.reward[z, WAIT] == m0.reward[z, WAIT] and m.demonstrated[z].tolist() == [3, 0, 0, 0]


# ------------------------------------------------------------------ value iteration


def _numpy_value_iteration(probs, successor, reward, valid, terminal, step_discount):
    """float64 twin of `solve`'s backup, iterated to convergence."""
    v = np.zeros(probs.shape[0])
    for _ in range(5000):
        q = reward + step_discount[:, None] * np.einsum("zrh,zrh->zr", probs, v[successor])
        q[terminal] = 0.0
        q[~valid] = -np.inf
        v_new = q.max(axis=1)
        if np.max(np.abs(v_new - v)) < 1e-12:
            break
        v = v_new
    return q


def test_value_iteration_matches_a_numpy_loop(drill, rng):
    task, d = drill
    m = initial_model(d, pre_observation_count=2.0)
    counts = rng.integers(0, 4, size=m.counts.shape) * np.asarray(d.human_valid)
    m = m._replace(counts=counts.astype(float), reward=rng.normal(size=m.reward.shape))
    q, policy = solve(m, d, discount=0.9)
    step_discount = np.where(d.state < 0, 1.0, 0.9)
    q_ref = _numpy_value_iteration(next_action_probs(m), d.successor, m.reward, d.robot_valid, d.terminal, step_discount)
    q = np.asarray(q)
    assert np.array_equal(np.isinf(q), np.isinf(q_ref))
    finite = np.isfinite(q_ref)
    np.testing.assert_allclose(q[finite], q_ref[finite], atol=2e-4 * np.abs(q_ref[finite]).max())
    policy = np.asarray(policy)
    assert d.robot_valid[np.arange(d.num_states), policy].all()
    gap = q_ref.max(axis=1) - q_ref[np.arange(d.num_states), policy]
    assert gap.max() < 1e-3


def test_ties_go_to_the_most_demonstrated_then_the_lowest_index(carrying):
    task, d = carrying
    m = initial_model(d)  # no reward anywhere: every action ties
    _, policy = solve(m, d)
    assert np.asarray(policy).tolist() == [CW] * 11
    shown = sessions_from_arrays([[6, 6, 7]], [[CCW, CCW, CW]], [[CW, CW, CW]], [[True] * 3], [0], task)
    m = rotation_update(m, d, shown, r=0.0)  # shown, but worth nothing: only the tie-break sees it
    _, policy = solve(m, d)
    assert np.asarray(policy)[[5, 6, 7]].tolist() == [CW, CCW, CW]


def test_solve_does_not_recompile_for_a_new_model(carrying):
    task, d = carrying
    solve(initial_model(d), d)
    size = solve.jitted._cache_size()
    solve(initial_model(d, pre_observation_count=5.0, initial_reward="task"), d)
    assert solve.jitted._cache_size() == size


# ------------------------------------------------------------------ place-and-drill: the learned robot


def _walk(d, policy, human_probs):
    """Robot actions and return along the one path of a deterministic person."""
    z, actions, ret, disc = d.start, [], 0.0, 1.0
    while not d.terminal[z]:
        r = int(policy[z])
        h = int(np.argmax(human_probs[z, r]))
        assert human_probs[z, r, h] == 1.0
        if d.state[z] >= 0:
            actions.append(r)
            ret += disc * d.reward[z, r, h]
            disc *= d.discount
        z = int(d.successor[z, r, h])
    return actions, ret


@pytest.fixture(scope="module")
def learned(drill):
    """Per type: one simulated user's 3 demonstrations (a random order of holes, kept), the model, its policy."""
    task, d = drill
    out = {}
    for i, kind in enumerate(["efficient", "safe"]):
        logs, truth = simulate_demonstrations(task, [kind], jax.random.PRNGKey(10 + i), 3, deviation=0.0,
                                              order="per-participant")
        _, policy = solve(from_demonstrations(d, logs), d)
        out[kind] = (logs, truth.order[0], np.asarray(policy))
    return out


@pytest.mark.parametrize("kind", ["efficient", "safe"])
def test_learned_robot_drills_as_the_type_does(drill, learned, kind):
    task, d = drill
    logs, order, policy = learned[kind]
    user = replaying_user(d, logs, eps=0.0)
    actions, ret = _walk(d, policy, user)
    if kind == "efficient":  # drill the screw just placed
        assert actions == order.tolist()
    else:  # wait until all are placed, then drill in the same order
        assert actions == [WAIT] * 3 + order.tolist()
    gamma = d.discount
    assert ret == pytest.approx(-sum(gamma**t for t in range(len(actions))))
    returns, steps = rollout_decisions(d, policy, user, jax.random.PRNGKey(0), NUM_EPISODES, MAX_STEPS)
    assert np.all(np.asarray(steps) == len(actions))
    np.testing.assert_allclose(np.asarray(returns), ret, rtol=1e-6)


def _policy_evaluation(d, policy, human_probs):
    """float64 twin of `decision_values`: iterative policy evaluation (no linear algebra)."""
    num_z = d.num_states
    rows = np.arange(num_z)
    p = human_probs[rows, policy]
    r = (p * d.reward[rows, policy]).sum(axis=1)
    gamma = np.where(d.state < 0, 1.0, d.discount)
    v = np.zeros(num_z)
    for _ in range(3000):
        v = np.where(d.terminal, 0.0, r + gamma * (p * v[d.successor[rows, policy]]).sum(axis=1))
    return v


@pytest.mark.parametrize("kind", ["efficient", "safe"])
def test_reward_drops_as_the_user_deviates(drill, learned, kind):
    """Thesis Fig. 5-5's shape: the cross-training robot's accumulated reward falls as eps grows from 0 to 0.5.

    With random actions over all valid human actions the drop is the person's: their random waits lengthen
    the task for any robot (a robot with the type's own policy loses exactly as much; next test)."""
    task, d = drill
    logs, _, policy = learned[kind]
    means, halves = [], []
    for i, eps in enumerate([0.0, 0.25, 0.5]):
        user = replaying_user(d, logs, eps)
        returns, _ = rollout_decisions(d, policy, user, jax.random.PRNGKey(i), NUM_EPISODES, MAX_STEPS)
        returns = np.asarray(returns, np.float64)
        mean, half = returns.mean(), 1.96 * returns.std(ddof=1) / np.sqrt(NUM_EPISODES)
        exact = _policy_evaluation(d, policy, user)
        np.testing.assert_allclose(decision_values(d, policy, user), exact, atol=1e-9)
        # the Monte Carlo mean covers the exact value (4 standard errors: a seeded, fixed check)
        assert abs(mean - exact[d.start]) <= max(4 / 1.96 * half, 1e-5)
        means.append(mean)
        halves.append(half)
    assert halves[0] < 1e-6  # eps = 0: every episode replays the demonstration
    for a in range(2):  # each step down is clear of both intervals
        assert means[a] - halves[a] > means[a + 1] + halves[a + 1]
    assert means[0] - means[2] > 0.5


@pytest.mark.parametrize("kind", ["efficient", "safe"])
def test_placing_only_deviations_leave_the_team_reward_unchanged(drill, learned, kind):
    """With the thesis's "random placing action" read as a valid ``place_*`` (no extra waits), the team reward
    does not fall: the learned policy steers back to the demonstrated states, so the drop above comes from
    the person's random waits, not from the robot (recorded for the robustness study)."""
    task, d = drill
    logs, _, policy = learned[kind]
    values = [decision_values(d, policy, replaying_user(d, logs, eps, random_actions=PLACING))[d.start]
              for eps in (0.0, 0.25, 0.5)]
    np.testing.assert_allclose(values, values[0], atol=1e-3)


def test_rollout_matches_exact_evaluation_for_a_stochastic_robot_callable(drill, learned):
    task, d = drill
    logs, _, policy = learned["efficient"]
    user = replaying_user(d, logs, 0.3, random_actions=PLACING)
    robot = decision_robot(policy)
    returns, steps = rollout_decisions(d, robot, user, jax.random.PRNGKey(7), NUM_EPISODES, MAX_STEPS)
    exact = _policy_evaluation(d, policy, user)[d.start]
    half = 1.96 * np.asarray(returns).std() / np.sqrt(NUM_EPISODES)
    assert abs(float(np.asarray(returns).mean()) - exact) <= max(2 * half, 1e-4)
    size = rollout_decisions.jitted._cache_size()
    rollout_decisions(d, decision_robot(np.full(d.num_states, WAIT)), user, jax.random.PRNGKey(8), NUM_EPISODES, MAX_STEPS)
    assert rollout_decisions.jitted._cache_size() == size  # a new robot of the same shape: no recompilation


def test_rollout_stops_at_max_steps(drill):
    task, d = drill
    uniform = np.asarray(d.human_valid, float)
    uniform = uniform / uniform.sum(axis=-1, keepdims=True)
    never = np.full(d.num_states, WAIT)  # the robot never drills: the task cannot finish
    returns, steps = rollout_decisions(d, never, uniform, jax.random.PRNGKey(0), NUM_EPISODES, MAX_STEPS)
    assert np.all(np.asarray(steps) == MAX_STEPS)
    np.testing.assert_allclose(np.asarray(returns), -sum(d.discount**t for t in range(MAX_STEPS)), rtol=1e-5)


def test_replaying_user_reads(drill, learned):
    task, d = drill
    logs, order, _ = learned["safe"]
    exact = replaying_user(d, logs, 0.0)
    first = d.labels.index(f"EEE|{task.human_actions[order[0]]}")
    assert exact[d.start, WAIT].tolist() == [float(i == order[0]) for i in range(4)]
    assert exact[first, WAIT].max() == 1.0  # after the robot's wait at EEE the next placing is the demonstrated one
    # a state never demonstrated: random over the valid actions (wait included unless told otherwise)
    z = d.labels.index("EDE|place_A")  # B drilled first: no safe demonstration gets here
    x_next = [i for i, v in enumerate(d.human_valid[z, 0]) if v]
    np.testing.assert_allclose(exact[z, 0], np.isin(np.arange(4), x_next) / len(x_next))
    placing = replaying_user(d, logs, 0.0, random_actions=PLACING)
    np.testing.assert_allclose(placing[z, 0], [0, 0, 1, 0])  # after drilling A: EDE -> DDE, only C is left to place
    mixed = replaying_user(d, logs, 0.4, random_actions=PLACING)
    np.testing.assert_allclose(mixed[d.start, WAIT], 0.6 * np.eye(4)[order[0]] + 0.4 * np.array([1, 1, 1, 0]) / 3)


# ------------------------------------------------------------------ table carrying: the robot in the simulator


def test_cross_training_robot_in_the_simulator(carrying, key):
    task, d = carrying
    shown = sessions_from_arrays([[4, 5, 6, 7, 8, 9]], [[CW] * 6], [[CW] * 6], [[True] * 6], [0], task)
    _, policy = solve(from_demonstrations(d, shown, initial_reward="task"), d)
    robot = cross_training_robot(policy, d, task)
    people = bam.Params.create(alpha=[1.0, 1.0], eps=0.0, preferred_mode=task.preferred_mode)
    _, out = simulate(task, robot, bam.human_policy(task), people, key)
    assert np.asarray(out.final_state).tolist() == [[10], [10]]
    size = rollout.jitted._cache_size()
    other = cross_training_robot(np.full(11, CCW), d, task)
    rollout(task_arrays(task), other, bam.human_policy(task), people, key, 1, task.max_steps)
    assert rollout.jitted._cache_size() == size


def test_cross_training_robot_refuses_human_first_tasks(drill):
    task, d = drill
    with pytest.raises(InputError, match="human-first"):
        cross_training_robot(np.zeros(d.num_states, int), d, task)


# ------------------------------------------------------------------ entropy rate and similarity


def _cesaro_brute_force(model, d, policy, steps=50000):
    """The restart chain's long-run state shares by averaging many steps of the distribution."""
    t = transition(model)[np.arange(d.num_states), policy]
    chain = t.copy()
    chain[:, d.start] += chain[:, d.terminal].sum(axis=1)
    chain[:, d.terminal] = 0.0
    p = np.zeros(d.num_states)
    p[d.start] = 1.0
    total = np.zeros(d.num_states)
    for _ in range(steps):
        total += p
        p = p @ chain
    mu = total / total.sum()
    with np.errstate(divide="ignore", invalid="ignore"):
        h = -np.where(t > 0, t * np.log(t), 0.0).sum(axis=1)
    return float(mu @ h)


def test_entropy_rate_by_hand_and_against_a_long_average(carrying, drill, learned, rng):
    task, d = carrying
    m = initial_model(d)
    assert entropy_rate(m, d, np.zeros(11, int)) == pytest.approx(np.log(2))
    certain = m._replace(prior_counts=np.zeros_like(m.prior_counts), counts=np.zeros_like(m.counts) + [1.0, 0.0])
    assert entropy_rate(certain, d, np.zeros(11, int)) == pytest.approx(0.0)
    # a robot that never moves the table when the human pushes ccw: the chain loops in 4 forever
    stuck = certain._replace(counts=np.zeros_like(m.counts) + [0.0, 1.0])
    assert entropy_rate(stuck, d, np.zeros(11, int)) == pytest.approx(0.0)
    task, d = drill
    m = initial_model(d, pre_observation_count=1.0)
    m = m._replace(counts=rng.integers(0, 3, size=m.counts.shape) * np.asarray(d.human_valid, float))
    policy = learned["efficient"][2]  # it drills what is placed, so every episode ends
    assert entropy_rate(m, d, policy) == pytest.approx(_cesaro_brute_force(m, d, policy), rel=2e-3)


def test_entropy_rate_falls_with_training(drill, learned):
    task, d = drill
    logs, _, policy = learned["efficient"]
    before = entropy_rate(initial_model(d), d, policy)
    after = entropy_rate(from_demonstrations(d, logs), d, policy)
    assert after < 0.75 * before  # the robot is surer of what the person does next


def test_similarity(carrying, drill, learned):
    task, d = carrying
    notes = sessions_from_arrays([[4, 5, 6, 7], [4, 3, 0, 0]], [[CW, CW, CCW, CW], [CCW, CCW, 0, 0]],
                                 [[CW] * 4, [CCW] * 4], [[True] * 4, [True, True, False, False]], [0, 1], task)
    np.testing.assert_allclose(similarity(d, np.zeros(11, int), notes), [0.75, 0.0])
    task, d = drill
    logs, _, policy = learned["safe"]
    np.testing.assert_allclose(similarity(d, policy, logs), 1.0)  # it learned this user's annotations
    assert similarity(d, learned["efficient"][2], logs).max() < 1.0  # another type's policy differs


# ------------------------------------------------------------------ bad input


def test_bad_input_is_refused(carrying, drill, learned):
    task, d = carrying
    with pytest.raises(InputError, match="shape"):
        initial_model(d, prior_probs=np.full((11, 2, 3), 0.5))
    with pytest.raises(InputError, match="sums to"):
        initial_model(d, prior_probs=np.full((11, 2, 2), 0.4))
    with pytest.raises(InputError, match="pre_observation_count"):
        initial_model(d, pre_observation_count=-1)
    drill_task, dd = drill
    wrong = np.full(dd.successor.shape, 0.25)
    with pytest.raises(InputError, match="invalid human action"):
        initial_model(dd, prior_probs=wrong)
    logs = learned["safe"][0]
    with pytest.raises(InputError, match="not of the decisions' task"):
        forward_update(initial_model(d), d, logs)
    bad = sessions_from_arrays([[0]], [[0]], [[WAIT]], [[True]], [0], drill_task)  # EEE, the human waits: drill A is invalid
    with pytest.raises(InputError, match="step 0.*invalid"):
        rotation_update(initial_model(dd), dd, bad)
    with pytest.raises(InputError, match="eps"):
        replaying_user(dd, logs, 1.5)
    two = sessions_from_arrays([[0], [0]], [[WAIT], [WAIT]], [[0], [1]], [[True], [True]], [0, 1], drill_task)
    with pytest.raises(InputError, match="one participant"):
        replaying_user(dd, two, 0.1)
    with pytest.raises(InputError, match="sums to"):
        rollout_decisions(dd, np.zeros(dd.num_states, int), np.zeros(dd.successor.shape), jax.random.PRNGKey(0), 2, 3)
    with pytest.raises(InputError, match="policy"):
        entropy_rate(initial_model(d), d, np.zeros(3, int))
