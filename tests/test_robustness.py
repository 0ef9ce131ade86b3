"""The robustness study (thesis Sec. 5.7.1, Fig. 5-5): exact evaluation against brute force, and a reduced study.

`tree_value` is checked against `decision_values` (a fixed robot) and against a plain recursive
enumeration of the user's branches (a belief-tracking robot whose belief moves); the
cross-training robot's loss on written-out users (the thesis's prior knowledge off the demonstrated path, a
deviation of the user's own demonstrations) and no loss from a pause with every hole full (once a rewarded
loop); a reduced study (6 participants of whom 2
are left out in turn, hard EM, three eps values) against what the thesis's figure shows, as far
as it holds in this simulation (the assertions' comments and the module docstring of
`coadapt.studies.robustness` say what holds and what does not).
"""

import jax
import numpy as np
import pytest

from coadapt.errors import InputError
from coadapt.logs import sessions_from_arrays
from coadapt.models import mental_model
from coadapt.models.drill_rewards import drill_features
from coadapt.planning import fixed_policy, qmdp_policy
from coadapt.planning.types_momdp import type_momdp
from coadapt.robots import decision_values, replaying_user
from coadapt.studies.robustness import (MEASURES, PLACING, ROBOTS, _names, cross_training_policy, interval,
                                        learned_rewards, robustness_study, tree_value)
from coadapt.tasks import decisions, expert_rewards, get_task, simulate_demonstrations
from coadapt.tasks.drill import EMPTY, PLACED, STATUS, WAIT

TASK = get_task("place-and-drill")
D = decisions(TASK)
EPS = (0.0, 0.25, 0.5)


def _drill_first_placed(d):
    """int ``[Z]``: drill the first hole that is placed after the human's action, else wait (the efficient rule)."""
    out = np.full(d.num_states, WAIT)
    for z in range(d.num_states):
        x, h = int(d.state[z]), int(d.human[z])
        if x < 0:
            continue
        holes = STATUS[x].copy()
        if h != WAIT and holes[h] == EMPTY:
            holes[h] = PLACED
        placed = np.flatnonzero(holes == PLACED)
        out[z] = placed[0] if len(placed) else WAIT
    return out


@pytest.fixture(scope="module")
def user():
    """A safe participant's three demonstrations, hole order C, A, B (written out, no simulation)."""
    labels = ["EEE", "EEP", "PEP", "PPP", "PPD", "DPD"]  # C placed, then A, then B; then drilled C, A, B
    states = [TASK.state_labels.index(v) for v in labels]
    robot, human = [WAIT, WAIT, WAIT, 2, 0, 1], [2, 0, 1, WAIT, WAIT, WAIT]
    return sessions_from_arrays([states] * 3, [robot] * 3, [human] * 3, [[True] * 6] * 3, [0, 0, 0], TASK)


# ------------------------------------------------------------------ exact evaluation


def test_tree_value_of_a_fixed_robot_is_decision_values(user):
    robot = _drill_first_placed(D)
    m = type_momdp(TASK, np.full((1, 8), 1 / 8), np.full((1, 8, 8), 1 / 8), np.zeros((1, D.num_states, 4)), [1.0])
    rewards = np.stack([np.repeat(expert_rewards(D)[1][:, :, None], 4, axis=2), D.reward])
    for eps in (0.0, 0.4):
        probs = replaying_user(D, user, eps, random_actions=PLACING)
        values, bound = tree_value(fixed_policy(m, robot), D, probs, rewards)
        exact = [decision_values(D, robot, probs, reward=r)[D.start] for r in rewards]
        np.testing.assert_allclose(values, exact, atol=1e-5)
        np.testing.assert_array_equal(bound, 0.0)  # placing-only deviations: a finite tree


def _brute_force(act, update, d, probs, reward, state, z, depth, discount_now):
    """Sum over every branch history to ``depth`` levels, no merging: the plain recursion `tree_value` unrolls."""
    if depth == 0 or d.terminal[z]:
        return 0.0
    a = int(act(state, z))
    step = 1.0 if d.state[z] < 0 else d.discount
    total = 0.0
    for h in np.flatnonzero(probs[z, a] > 0):
        nxt = update(state, z, a, int(h), 0)
        total += probs[z, a, h] * (discount_now * reward[z, a] + _brute_force(
            act, update, d, probs, reward, nxt, int(d.successor[z, a, h]), depth - 1, discount_now * step))
    return total


def test_tree_value_tracks_a_moving_belief_as_the_recursion_does(user):
    """QMDP on two types whose chains differ, prior 50:50, so the belief (and the action) moves along the tree."""
    rng = np.random.default_rng(0)
    start = rng.dirichlet(np.ones(8), size=2)
    transition = rng.dirichlet(np.ones(8) * 0.5, size=(2, 8))
    reward = expert_rewards(D)
    m = type_momdp(TASK, start, transition, reward, [0.5, 0.5])
    policy = qmdp_policy(m)
    probs = replaying_user(D, user, 0.3, random_actions=PLACING)
    depth = 7
    value, bound = tree_value(policy, D, probs, reward[1], max_depth=depth, tol=0.0)
    brute = _brute_force(jax.jit(policy.act), jax.jit(policy.update), D, probs, reward[1], policy.start(policy.init()),
                         D.start, depth, 1.0)
    assert value == pytest.approx(brute, abs=1e-5)
    assert bound >= 0


def test_tree_value_bounds_what_it_cuts_off():
    """A robot that always waits never finishes: the truncated value plus the bound brackets the exact one."""
    m = type_momdp(TASK, np.full((1, 8), 1 / 8), np.full((1, 8, 8), 1 / 8), np.zeros((1, D.num_states, 4)), [1.0])
    wait = np.full(D.num_states, WAIT)
    probs = np.where(D.human_valid, 1.0, 0.0)
    probs = np.where(probs.any(-1, keepdims=True), probs / np.maximum(probs.sum(-1, keepdims=True), 1), 0.25)
    exact = decision_values(D, wait, probs)[D.start]
    value, bound = tree_value(fixed_policy(m, wait), D, probs, D.reward, max_depth=30)
    assert bound > 0 and abs(value - exact) <= bound + 1e-6
    with pytest.raises(InputError, match="reward"):
        tree_value(fixed_policy(m, wait), D, probs, D.reward[:, :2])


def _safe_rule(d):
    """int ``[Z]``: wait while a hole was empty at the start of the step, then drill the first placed one."""
    out = _drill_first_placed(d)
    for z in range(d.num_states):
        if d.state[z] >= 0 and (STATUS[d.state[z]] == EMPTY).any():
            out[z] = WAIT
    return out


def test_cross_training_replays_a_deviation_of_its_own_demonstrations():
    """The mechanism behind the cross-training robot's drop in the study: one of the user's three demonstrations had
    a deviation (the demonstrator drilled B as soon as it was placed, A still empty); the cross-training MDP rewards
    that drill, and once the user's random placing reaches that state (B placed first) the robot drills unsafely.
    A robot that acts on the type's preference (here the safe rule itself) is not affected."""
    labels = {"clean": ["EEE", "PEE", "PPE", "PPP", "DPP", "DDP"], "deviated": ["EEE", "EDE", "PDE", "PDP", "DDP"]}
    x_clean = [TASK.state_labels.index(v) for v in labels["clean"]]
    r_clean, h_clean = [WAIT, WAIT, WAIT, 0, 1, 2], [0, 1, 2, WAIT, WAIT, WAIT]
    x_odd = [TASK.state_labels.index(v) for v in labels["deviated"]] + [0]  # padded to 6 steps
    r_odd, h_odd = [1, WAIT, WAIT, 0, 2, 0], [1, 0, 2, WAIT, WAIT, 0]
    logs = sessions_from_arrays([x_clean, x_clean, x_odd], [r_clean, r_clean, r_odd], [h_clean, h_clean, h_odd],
                                [[True] * 6, [True] * 6, [True] * 5 + [False]], [0, 0, 0], TASK)
    _, cross = mental_model.solve(mental_model.from_demonstrations(D, logs, initial_reward="task"), D)
    cross = np.asarray(cross, np.int64)
    assert TASK.robot_actions[cross[D.labels.index("EEE|place_B")]] == "drill_B"
    safe = np.repeat(expert_rewards(D)[1][:, :, None], 4, axis=2)
    users = [replaying_user(D, logs, eps, random_actions=PLACING) for eps in EPS]
    value = {name: [decision_values(D, robot, u, reward=safe)[D.start] for u in users]
             for name, robot in (("cross", cross), ("rule", _safe_rule(D)))}
    np.testing.assert_allclose(value["rule"], value["rule"][0], atol=1e-9)  # a policy of the state: flat
    assert value["cross"][0] == pytest.approx(value["rule"][0], abs=1e-9)  # no deviation: the same execution
    assert np.all(np.diff(value["cross"]) < -0.05)  # falls with eps: the unsafe drill costs the safe user 3


def _clean_user(kind: str, order):
    """One participant's three demonstrations without deviations (the simulator with ``deviation=0``)."""
    logs, _ = simulate_demonstrations(TASK, [kind], jax.random.PRNGKey(0), 3, deviation=0.0, order=[order])
    return logs


def _values(robot, logs, kind: int):
    """The robot's return under the user's true type's expert reward, per eps of `EPS`."""
    pref = np.repeat(expert_rewards(D)[kind][:, :, None], 4, axis=2)
    return np.array([decision_values(D, robot, replaying_user(D, logs, e, random_actions=PLACING), reward=pref)[D.start]
                     for e in EPS])


def test_cross_training_with_the_thesis_prior_acts_on_it_off_the_demonstrated_path():
    """Fig. 5-5's mechanism: the thesis's cross-training prior is "clearly different from the participant's
    preference" (Sec. 4.2.3). An efficient user's robot starts from the safe expert's reward: on the user's own
    path the demonstrations (r = 5 each) win and it matches the efficient rule; once a random placing leaves the
    path it waits as the safe type would, and loses more as eps grows. With the team reward as prior (the
    ``cross-task`` robot) the unexplored states already favour drilling at once: flat. A safe user's robot
    (prior: the efficient expert's reward) does not lose: drilling while a hole is empty would leave the rewarded
    demonstrated states for good, so waiting is worth more there, which is the safe preference."""
    eff = _clean_user("efficient", [0, 1, 2])
    rule = _values(_drill_first_placed(D), eff, 0)
    np.testing.assert_allclose(rule, rule[0], atol=1e-9)
    contrary = _values(cross_training_policy(D, eff, 0), eff, 0)
    assert contrary[0] == pytest.approx(rule[0], abs=1e-9)
    assert np.all(np.diff(contrary) < -0.1)
    np.testing.assert_allclose(_values(cross_training_policy(D, eff, 0, "task", 1.0, None), eff, 0), rule, atol=1e-9)
    safe = _clean_user("safe", [2, 0, 1])
    np.testing.assert_allclose(_values(cross_training_policy(D, safe, 1), safe, 1), _values(_safe_rule(D), safe, 1),
                               atol=1e-9)
    with pytest.raises(InputError, match="cross_reward"):
        cross_training_policy(D, eff, 0, "expert")


def test_a_pause_with_every_hole_full_is_no_rewarded_loop():
    """Regression (the thesis-protocol robot never finished for 8 of 72 simulated users): in one of a safe
    user's three demonstrations the drill of A was put off by one step (both waited, all holes full). That wait is a
    standstill (the robot's wait leads back to the same decision state, the person can only wait), and rewarding it
    with r = 5, larger than the step's cost, made ``R(PPD|wait, wait) = -1 + 5`` a self-loop worth more than
    finishing: the robot never drilled A. `mental_model.rotation_update` no longer rewards standstills (its
    docstring says why), so the robot drills A as the demonstrations then did, under either prior, and loses
    nothing against the safe rule at any eps."""
    labels = ["EEE", "EEP", "PEP", "PPP", "PPD", "DPD", "DPD"]
    x = [[TASK.state_labels.index(v) for v in labels[:6]] + [0], [TASK.state_labels.index(v) for v in labels]]
    x[1][5] = TASK.state_labels.index("PPD")  # the put-off step: still PPD
    r_clean, h_clean = [WAIT, WAIT, WAIT, 2, 0, 1, 0], [2, 0, 1, WAIT, WAIT, WAIT, 0]
    r_late, h_late = [WAIT, WAIT, WAIT, 2, WAIT, 0, 1], [2, 0, 1, WAIT, WAIT, WAIT, WAIT]
    mask = [[True] * 6 + [False], [True] * 7]
    logs = sessions_from_arrays([x[0], x[0], x[1]], [r_clean, r_clean, r_late], [h_clean, h_clean, h_late],
                                [mask[0], mask[0], mask[1]], [0, 0, 0], TASK)
    z = D.labels.index("PPD|wait")
    assert D.successor[z, WAIT, WAIT] == z  # a self-loop: the person can only wait once every hole is full
    rule = _values(_safe_rule(D), logs, 1)
    for robot in (cross_training_policy(D, logs, 1), cross_training_policy(D, logs, 1, "task", 1.0, None)):
        assert TASK.robot_actions[robot[z]] == "drill_A"
        np.testing.assert_allclose(_values(robot, logs, 1), rule, atol=1e-9)


# ------------------------------------------------------------------ pieces


def test_learned_rewards_are_the_features_on_valid_actions_and_worst_elsewhere():
    w = np.array([[-1.0, 0.5, -3.0, -0.5], [-2.0, 0.0, 0.0, 1.0]])
    r = learned_rewards(D, w)
    valid = np.broadcast_to(D.robot_valid, r.shape)
    np.testing.assert_allclose(r[valid], np.einsum("zrf,kf->kzr", drill_features(D), w)[valid])
    span = r[valid].max() - r[valid].min()
    assert np.all(r[~valid] < r[valid].min() - span / (1 - D.discount))


def test_types_are_named_by_their_members_majority():
    assert _names(np.array([0, 0, 1, 1, 1]), np.array([1, 1, 1, 1, 0])).tolist() == [1, 1]  # both mostly safe: as is
    truth = np.array([0, 0, 1, 1, 1])
    assert _names(np.array([1, 1, 0, 0, 0]), truth).tolist() == [1, 0]
    assert _names(np.zeros(5, int), truth).tolist() == [1, 0]  # an empty type takes the name left over


def test_interval_is_student_t():
    mean, (lo, hi) = interval([1.0, 2.0, 4.0, 5.0])
    half = 3.182446305284263 * np.std([1.0, 2.0, 4.0, 5.0], ddof=1) / 2
    assert mean == 3.0 and lo == pytest.approx(3 - half) and hi == pytest.approx(3 + half)


BAD_OPTIONS = [({"types_method": "nuts"}, "types_method"), ({"cross_reward": "expert"}, "cross_reward"),
               ({"cross_discount": 1.5}, "cross_discount"), ({"eps_grid": (0.0, 1.5)}, "eps"),
               ({"num_participants": 3}, "num_participants"), ({"human_model": "bam"}, "human_model"),
               ({"evaluation": "mc"}, "evaluation"), ({"folds": (0, 6)}, "folds"), ({"folds": (1, 1)}, "folds")]


@pytest.mark.parametrize("kwargs, match", BAD_OPTIONS)
def test_options_are_checked(kwargs, match):
    with pytest.raises(InputError, match=match):
        robustness_study(**{"num_participants": 6, **kwargs})


# ------------------------------------------------------------------ a reduced study


NUM_P, FOLDS = 6, (0, 1)  # an efficient and a safe user left out in turn (the benchmark runs all 18)


@pytest.fixture(scope="module")
def study():
    return robustness_study(NUM_P, eps_grid=EPS, types_method="hard-em", seed=0, folds=FOLDS)


def test_study_layout(study):
    assert study["eps"] == list(EPS) and study["robots"] == list(ROBOTS) and study["measures"] == list(MEASURES)
    for measure in MEASURES:
        for robot in ROBOTS:
            row = study["results"][measure][robot]
            assert np.shape(row["values"]) == (len(FOLDS), len(EPS)) and np.shape(row["ci95"]) == (len(EPS), 2)
            assert np.isfinite(row["values"]).all()
            np.testing.assert_allclose(row["mean"], np.mean(row["values"], axis=0))
            np.testing.assert_array_equal(row["error"], 0.0)  # exact: the trees are finite
            lo, hi = np.asarray(row["ci95"]).T
            assert np.all(lo <= np.asarray(row["mean"]) + 1e-12) and np.all(np.asarray(row["mean"]) <= hi + 1e-12)
    folds = study["participants"]["folds"]
    assert [f["participant"] for f in folds] == list(FOLDS)
    assert all(f["assigned_right"] and f["train_right"] == 1.0 for f in folds)  # every type found and named right
    assert len(study["participants"]["type"]) == NUM_P
    assert study["seconds"]["total"] > 0


def test_study_shape(study):
    """What Fig. 5-5 shows, measured by the user's true type's preference reward."""
    pref = {r: np.asarray(study["results"]["preference"][r]["values"]) for r in ROBOTS}
    # the hand-coded MOMDP is flat in eps: the type's optimal policy is a policy of the state, whatever the order
    np.testing.assert_allclose(pref["hand-coded"], pref["hand-coded"][:, :1].repeat(len(EPS), 1), atol=1e-5)
    # the learned MOMDP is as good as the hand-coded one, at eps = 0 and after (IRL's rewards give the same policy)
    np.testing.assert_allclose(pref["learned"], pref["hand-coded"], atol=1e-5)
    # the cross-training robot (the thesis's protocol: a prior contrary to the user's preference) can only lose
    # against the type's own policy, and it does lose as the user deviates: the efficient user (fold 0) is led into
    # states their demonstrations never visited, where the robot waits as the safe prior says
    assert np.all(pref["cross-training"] <= pref["hand-coded"] + 1e-5)
    assert np.all(np.diff(np.mean(pref["cross-training"], axis=0)) <= 1e-9)
    assert np.all(np.diff(pref["cross-training"][0]) < -0.05)
    # the earlier reading (team reward as prior, r = 1) matches them on the user's own demonstrations and loses at
    # most a little (here: nothing; in the full study 9 of 72 users lose, 0.06 on average by eps 0.5)
    np.testing.assert_allclose(pref["cross-task"][:, 0], pref["hand-coded"][:, 0], atol=1e-5)
    assert np.all(pref["cross-task"] <= pref["hand-coded"] + 1e-5)
    assert np.all(np.diff(np.mean(pref["cross-task"], axis=0)) <= 1e-9)
    # the team reward: the two MOMDPs act alike; placing-only deviations do not lower it for a robot that acts on the
    # type's preference (nor for cross-task), but the thesis-protocol robot's waiting costs the efficient user steps
    team = {r: np.asarray(study["results"]["team"][r]["values"]) for r in ROBOTS}
    np.testing.assert_allclose(team["learned"], team["hand-coded"], atol=1e-5)
    for r in ROBOTS:
        if r != "cross-training":
            assert np.all(team[r][:, 1:] >= team[r][:, :1] - 1e-5)
    assert np.all(np.diff(team["cross-training"][0]) < 0)
