"""The place-and-drill task: its tables by hand, the demonstrators, logs and the joint validity check."""

import doctest
import time

import jax
import numpy as np
import pytest

import coadapt.tasks.drill as drill
from coadapt.logs import LogError, read_logs, validate_logs, write_logs
from coadapt.tasks import Task, get_task, joint_sequence, place_and_drill, simulate_demonstrations, table_carrying

TASK = place_and_drill()
X = TASK.state_labels.index
H = TASK.human_actions.index
R = TASK.robot_actions.index
HEADER = "session,participant,step,state,robot_action,human_action"


def step(state, human, robot, task=TASK):
    """(next state label, reward, valid) of one joint action, by labels."""
    x, r, h = X(state), R(robot), H(human)
    return task.state_labels[task.next_state[x, r, h]], float(task.reward[x, r, h]), bool(task.valid[x, r, h])


# ---------------------------------------------------------------- the task


def test_registered_and_shaped():
    task = get_task("place-and-drill")
    assert isinstance(task, Task) and task.name == "place-and-drill"
    assert len(task.state_labels) == 27 and len(set(task.state_labels)) == 27
    assert task.state_labels[task.start_state] == "EEE"
    assert task.human_actions == ("place_A", "place_B", "place_C", "wait")
    assert task.robot_actions == ("drill_A", "drill_B", "drill_C", "wait")
    assert task.next_state.shape == task.reward.shape == task.valid.shape == (27, 4, 4)
    assert np.flatnonzero(task.terminal).tolist() == [X("DDD")]
    assert task.goal_state("done") == X("DDD") and task.discount == 0.95


@pytest.mark.parametrize("state, human, robot, expected", [
    ("EEE", "place_A", "drill_A", ("DEE", -1.0, True)),    # placed then drilled in the same step
    ("EEE", "place_B", "wait", ("EPE", -1.0, True)),
    ("PEE", "place_C", "drill_A", ("DEP", -1.0, True)),
    ("PPP", "wait", "drill_B", ("PDP", -1.0, True)),
    ("DDP", "wait", "drill_C", ("DDD", -1.0, True)),        # the step that reaches the goal still costs
    ("EEE", "wait", "drill_A", ("EEE", -2.0, False)),       # drilling an empty hole: no effect, a cost
    ("DEE", "wait", "drill_A", ("DEE", -2.0, False)),       # ... or a drilled one
    ("PEE", "place_A", "wait", ("PEE", -2.0, False)),       # placing on a non-empty hole
    ("DEE", "place_A", "drill_B", ("DEE", -3.0, False)),    # both invalid: both cost
    ("PEE", "place_A", "drill_A", ("DEE", -2.0, False)),    # the human's no-op; the robot's drill applies
    ("EEE", "place_A", "drill_B", ("PEE", -2.0, False)),
    ("EEE", "wait", "wait", ("EEE", -1.0, True)),
])
def test_transitions_by_hand(state, human, robot, expected):
    assert step(state, human, robot) == expected


def test_ddd_is_absorbing_and_free():
    x = X("DDD")
    assert (TASK.next_state[x] == x).all() and (TASK.reward[x] == 0).all()
    assert TASK.valid[x].tolist() == [[False] * 4] * 3 + [[False] * 3 + [True]]   # only wait / wait


def test_reward_options():
    task = place_and_drill(step_cost=0.5, invalid_cost=4.0, goal_reward=10.0, discount=0.9)
    assert step("EEE", "wait", "drill_A", task) == ("EEE", -4.5, False)
    assert step("DDP", "wait", "drill_C", task) == ("DDD", 9.5, True)
    assert task.discount == 0.9


def test_modes_are_empty_and_harmless():
    assert TASK.modes == () and TASK.preferred_mode == -1
    assert TASK.human_mode_action.shape == TASK.robot_mode_action.shape == (0, 27)
    assert (TASK.human_action_mode == -1).all() and TASK.human_action_mode.shape == (27, 4)
    assert (TASK.robot_action_mode == -1).all() and TASK.robot_action_mode.shape == (27, 4)
    with pytest.raises(ValueError, match="has no modes"):
        TASK.mode_index("goal1")


def test_other_tasks_keep_working():
    carrying = table_carrying()
    assert carrying.valid is None and carrying.joint_valid.all() and carrying.joint_valid.shape == (11, 2, 2)
    assert carrying.mode_index("goal2") == 1


@pytest.mark.parametrize("module", [drill])
def test_docstring_examples_run(module):
    result = doctest.testmod(module)
    assert result.attempted > 0 and result.failed == 0


# ---------------------------------------------------------------- demonstrations


def labels(row, n, vocab):
    return [vocab[a] for a in row[:n]]


def follows(kind, humans, robots, order):
    """The type's definition, written out: efficient places and drills each hole in one step;
    safe places all three, then drills them, in the same order."""
    holes = ["ABC"[i] for i in order]
    if kind == 0:
        return humans == [f"place_{c}" for c in holes] and robots == [f"drill_{c}" for c in holes]
    return (humans == [f"place_{c}" for c in holes] + ["wait"] * 3
            and robots == ["wait"] * 3 + [f"drill_{c}" for c in holes])


@pytest.mark.parametrize("order", ["random", "per-participant"])
def test_demonstrations_without_deviation_follow_their_type(key, order):
    types = np.array([0, 1] * 20)
    logs, truth = simulate_demonstrations(TASK, types, key, num_demonstrations=3, deviation=0.0, order=order)
    assert logs.num_sessions == 120 and logs.num_participants == 40
    assert logs.round.tolist() == [0, 1, 2] * 40 and not truth.deviated.any()
    for s in range(logs.num_sessions):
        kind, n = types[s // 3], int(logs.lengths[s])
        assert n == (3 if kind == 0 else 6)
        humans = labels(logs.human_action[s], n, TASK.human_actions)
        robots = labels(logs.robot_action[s], n, TASK.robot_actions)
        assert follows(kind, humans, robots, truth.order[s]), (s, humans, robots)
        assert TASK.state_labels[truth.final_state[s]] == "DDD"
        assert TASK.state_labels[logs.state[s, 0]] == "EEE"
    orders = truth.order.reshape(40, 3, 3)
    same = (orders == orders[:, :1]).all(axis=(1, 2))
    assert same.all() if order == "per-participant" else not same.all()
    assert len({tuple(o) for o in truth.order}) == 6   # every order of the holes occurs


def test_given_orders_and_type_names(key):
    logs, truth = simulate_demonstrations(TASK, ["safe", "efficient"], key, num_demonstrations=2, deviation=0.0,
                                          order=[[2, 0, 1], [1, 2, 0]])
    assert truth.type.tolist() == [1, 0] and truth.order.tolist() == [[2, 0, 1]] * 2 + [[1, 2, 0]] * 2
    assert labels(logs.robot_action[2], 3, TASK.robot_actions) == ["drill_B", "drill_C", "drill_A"]


def test_logged_states_follow_the_tables(key):
    logs, _ = simulate_demonstrations(TASK, np.arange(200) % 2, key, deviation=0.3)
    for s in range(logs.num_sessions):
        n = int(logs.lengths[s])
        x, r, h = logs.state[s, :n], logs.robot_action[s, :n], logs.human_action[s, :n]
        assert TASK.valid[x, r, h].all()
        assert (TASK.next_state[x[:-1], r[:-1], h[:-1]] == x[1:]).all()
        assert not TASK.terminal[x].any()


@pytest.mark.parametrize("deviation", [0.05, 0.3])
def test_deviation_share_matches_the_probability(key, deviation):
    logs, truth = simulate_demonstrations(TASK, np.arange(2000) % 2, key, deviation=deviation, max_steps=60)
    steps = int(logs.mask.sum())
    share = truth.deviated[logs.mask].sum() / steps
    assert abs(share - deviation) < 4 * np.sqrt(deviation * (1 - deviation) / steps)
    assert not truth.deviated[~logs.mask].any()
    # a deviating step never repeats what the type would have done there
    s_idx = np.nonzero(truth.deviated)[0]
    demo_h, demo_r = jax.vmap(drill.demonstrated_action)(
        drill.STATUS[logs.state[truth.deviated]], truth.type[s_idx // 3], truth.order[s_idx])
    same = (np.asarray(demo_h) == logs.human_action[truth.deviated]) & (np.asarray(demo_r) == logs.robot_action[truth.deviated])
    assert len(s_idx) > 0 and not same.any()


def test_bad_options_are_refused(key):
    for kwargs, says in [({"deviation": 1.5}, "deviation"), ({"num_demonstrations": 0}, "num_demonstrations"),
                         ({"order": "sorted"}, "order"), ({"order": [[0, 0, 1]]}, "permutations"),
                         ({"max_steps": 0}, "max_steps")]:
        with pytest.raises(ValueError, match=says):
            simulate_demonstrations(TASK, [0], key, **kwargs)
    with pytest.raises(ValueError, match="unknown demonstration type"):
        simulate_demonstrations(TASK, ["careful"], key)
    with pytest.raises(ValueError, match="0 \\(efficient\\) or 1 \\(safe\\)"):
        simulate_demonstrations(TASK, [2], key)


def test_reproducible_with_the_key(key):
    a, _ = simulate_demonstrations(TASK, [0, 1, 1], key)
    b, _ = simulate_demonstrations(TASK, [0, 1, 1], key)
    assert a.human_action.tolist() == b.human_action.tolist() and a.robot_action.tolist() == b.robot_action.tolist()


def test_joint_sequence_interleaves_human_then_robot(key):
    logs, _ = simulate_demonstrations(TASK, [1], key, num_demonstrations=1, deviation=0.0, order=[[0, 1, 2]])
    actions, mask = joint_sequence(logs)
    names = [(TASK.human_actions if i % 2 == 0 else TASK.robot_actions)[a] for i, a in enumerate(actions[0])]
    assert names[:4] == ["place_A", "wait", "place_B", "wait"] and names[-2:] == ["wait", "drill_C"]
    assert mask.shape == (1, 12) and mask.all()


def test_ten_thousand_participants(key):
    start = time.perf_counter()
    logs, truth = simulate_demonstrations(TASK, np.arange(10_000) % 2, key, num_demonstrations=3)
    seconds = time.perf_counter() - start
    print(f"10,000 x 3 demonstrations simulated in {seconds:.2f} s")
    assert logs.num_sessions == 30_000 and logs.num_participants == 10_000
    assert (TASK.state_labels[truth.final_state[0]], truth.deviated.shape) == ("DDD", logs.mask.shape)
    assert (truth.final_state == X("DDD")).mean() > 0.999


# ---------------------------------------------------------------- logs


def assert_sessions_equal(a, b):
    for name in a._fields:
        x, y = getattr(a, name), getattr(b, name)
        assert np.asarray(x).tolist() == np.asarray(y).tolist(), name


@pytest.mark.parametrize("fmt", ["csv", "jsonl", "parquet"])
def test_written_logs_read_back_identically(tmp_path, key, fmt):
    logs, _ = simulate_demonstrations(TASK, np.arange(30) % 2, key, deviation=0.2)
    path = tmp_path / f"logs.{fmt}"
    write_logs(logs, path)
    assert_sessions_equal(read_logs(path, TASK), logs)


def test_invalid_joint_actions_are_refused_naming_file_row_and_column(tmp_path):
    path = tmp_path / "logs.csv"
    path.write_text("\n".join([
        HEADER,
        "s1,p1,0,EEE,drill_A,place_A",   # fine: placed, then drilled
        "s1,p1,1,DEE,drill_B,place_B",   # fine
        "s1,p1,2,DDE,drill_B,place_C",   # robot: B is drilled
        "s2,p1,0,EEE,drill_A,wait",      # robot: A is empty
        "s2,p1,1,PEE,wait,place_A",      # human: A is not empty
        "s2,p1,2,PEE,drill_B,place_A",   # human (the robot's is judged after it)
        "s2,p1,3,PEE,cw,place_B",        # an unknown label: no joint check on this row
    ]) + "\n")
    problems = [p.replace(str(path), "logs.csv") for p in validate_logs(path, TASK)]
    assert problems == [
        "logs.csv:4: column 'robot_action': action 'drill_B' is invalid in state 'DDE' with human action 'place_C' "
        "for task place-and-drill (valid there: drill_C, wait)",
        "logs.csv:5: column 'robot_action': action 'drill_A' is invalid in state 'EEE' with human action 'wait' "
        "for task place-and-drill (valid there: wait)",
        "logs.csv:6: column 'human_action': action 'place_A' is invalid in state 'PEE' for task place-and-drill "
        "(valid there: place_B, place_C, wait)",
        "logs.csv:7: column 'human_action': action 'place_A' is invalid in state 'PEE' for task place-and-drill "
        "(valid there: place_B, place_C, wait)",
        "logs.csv:8: column 'robot_action': unknown label 'cw' for task place-and-drill "
        "(expected one of: drill_A, drill_B, drill_C, wait)",
    ]
    with pytest.raises(LogError) as info:
        read_logs(path, TASK)
    assert len(info.value.problems) == 5


def test_tasks_without_a_validity_table_accept_every_joint_action(tmp_path):
    path = tmp_path / "logs.csv"
    path.write_text(HEADER + "\ns1,p1,0,4,cw,ccw\ns1,p1,1,4,ccw,cw\n")
    assert validate_logs(path, table_carrying()) == []


def test_require_modes_says_bam_does_not_apply():
    with pytest.raises(ValueError, match="task place-and-drill has no modes: BAM does not apply"):
        TASK.require_modes("BAM")
    table_carrying().require_modes("BAM")
