"""Object tasks as data: recipe's tables by hand, BFS reachability, brute-force optimal plans, table-setting,
the environment generator, bad descriptions, logs of recipe, and the docs' example."""

import doctest
import itertools
import pathlib

import numpy as np
import pytest

import coadapt.tasks.activities as activities
import coadapt.tasks.objects as objects
from coadapt.errors import InputError
from coadapt.logs import LogError, read_logs, sessions_from_arrays, validate_logs, write_logs
from coadapt.tasks import (Action, Agent, HoldLimit, Item, ObjectTask, compile_task, environments, get_task, object_tables, recipe,
                           table_setting, task_names)

DOC = pathlib.Path(__file__).resolve().parents[1] / "docs" / "object_tasks.md"
RECIPE = get_task("recipe")
HUMAN = ("reach_cup1", "reach_cup2", "pour_cup1", "pour_cup2", "reach_spoon", "stir", "wait")
ROBOT = ("reach_cup1", "reach_cup2", "pour_cup1", "pour_cup2", "wait")


def step(state, human, robot, task=RECIPE):
    """(next state label, reward, human valid, conflict) of one joint action, by labels."""
    x, r, h = task.state_labels.index(state), task.robot_actions.index(robot), task.human_actions.index(human)
    tables = object_tables(task)
    return (task.state_labels[task.next_state[x, r, h]], float(task.reward[x, r, h]), bool(task.valid[x, r, h]),
            bool(tables.conflict[x, r, h]))


def reachable(task) -> set:
    """States reachable from the start under all joint actions (an independent search)."""
    seen, frontier = {task.start_state}, {task.start_state}
    while frontier:
        frontier = {int(y) for x in frontier for y in task.next_state[x].ravel()} - seen
        seen |= frontier
    return seen


def value_iteration(task, sweeps: int = 400):
    """Optimal joint-action Q [X, R, H] in float64 by plain value iteration."""
    reward, nxt, gamma = np.asarray(task.reward, np.float64), np.asarray(task.next_state), float(task.discount)
    v = np.zeros(task.num_states)
    for _ in range(sweeps):
        q = reward + gamma * v[nxt]
        v = q.reshape(task.num_states, -1).max(axis=1)
    return q, v


def greedy_steps(task, q) -> int:
    """Steps of the greedy joint plan from the start to the goal."""
    x, goal = task.start_state, task.goal_state("done")
    for steps in range(task.max_steps):
        if x == goal:
            return steps
        r, h = np.unravel_index(np.argmax(q[x]), q[x].shape)
        x = int(task.next_state[x, r, h])
    raise AssertionError("the greedy plan does not reach the goal")


# ---------------------------------------------------------------- recipe, as SPEC section 8


def test_recipe_is_registered_and_shaped():
    assert {"recipe", "table-setting"} <= set(task_names())
    task = RECIPE
    assert task.name == "recipe" and task.state_labels[task.start_state] == "FFT" and task.start_state == 0
    assert task.human_actions == HUMAN and task.robot_actions == ROBOT
    assert task.next_state.shape == task.reward.shape == task.valid.shape == (29, 5, 7)
    assert task.next_state.dtype == np.int32 and task.reward.dtype == np.float32 and task.valid.dtype == bool
    assert np.flatnonzero(task.terminal).tolist() == [task.state_labels.index("EED")] == [task.goal_state("done")]
    assert task.modes == () and task.human_mode_action.shape == task.robot_mode_action.shape == (0, 29)
    assert task.preferred_mode == -1 and task.human_first is False and task.discount == 0.95
    assert task.max_steps == 24  # 4 x the solo path of 6
    # the human's validity alone, whatever the robot does
    assert (task.valid == task.valid[:, :1, :]).all()


def test_recipe_states_are_exactly_the_reachable_ones():
    # by hand: two cups, not both held by the same agent, the spoon on the table or held; or the goal
    cups = [a + b for a, b in itertools.product("FHRE", repeat=2) if a + b not in ("HH", "RR")]
    expected = {c + s for c in cups for s in "TH"} | {"EED"}
    assert set(RECIPE.state_labels) == expected and len(RECIPE.state_labels) == 29
    assert reachable(RECIPE) == set(range(RECIPE.num_states))


def test_states_are_numbered_breadth_first():
    for task in (RECIPE, get_task("table-setting")):
        depth = {task.start_state: 0}
        order = [task.start_state]
        for x in order:  # BFS in the documented order: the human's action slowest
            for h, r in itertools.product(range(len(task.human_actions)), range(len(task.robot_actions))):
                y = int(task.next_state[x, r, h])
                if y not in depth:
                    depth[y] = depth[x] + 1
                    order.append(y)
        assert order == list(range(task.num_states))
        assert object_tables(task).team_steps == depth[task.goal_state("done")]


def test_recipe_tables_at_the_start():
    t = object_tables(RECIPE)
    x = RECIPE.state_labels.index("FFT")
    assert dict(zip(HUMAN, t.human_valid[x].tolist())) == {
        "reach_cup1": True, "reach_cup2": True, "pour_cup1": False, "pour_cup2": False, "reach_spoon": True, "stir": False,
        "wait": True}
    assert t.robot_valid[x].tolist() == [True, True, False, False, True]
    conflicts = [(ROBOT[r], HUMAN[h]) for r, h in zip(*np.nonzero(t.conflict[x]))]
    assert conflicts == [("reach_cup1", "reach_cup1"), ("reach_cup2", "reach_cup2")]
    assert t.human_valid.shape == (29, 7) and t.robot_valid.shape == (29, 5) and t.conflict.shape == (29, 5, 7)
    assert t.description == activities.recipe_objects()


def test_recipe_joint_actions_by_hand():
    # both reach cup1: the human's applies (+1), the robot's is overridden (-1)
    assert step("FFT", "reach_cup1", "reach_cup1") == ("HFT", 0.0, True, True)
    assert step("FFT", "reach_spoon", "reach_cup1") == ("RFH", 2.0, True, False)
    assert step("FFT", "reach_cup1", "reach_cup2") == ("HRT", 2.0, True, False)
    # invalid human actions: no effect, -1, refused in logs
    assert step("FFT", "pour_cup1", "wait") == ("FFT", -1.0, False, False)
    assert step("FFT", "stir", "wait") == ("FFT", -1.0, False, False)
    assert step("HFT", "reach_cup2", "reach_cup2") == ("HRT", 0.0, False, False)  # the human holds a cup already
    assert step("RFT", "reach_cup1", "pour_cup1") == ("EFT", 0.0, False, False)  # the robot holds cup1
    assert step("HFH", "reach_spoon", "wait") == ("HFH", -1.0, False, False)
    # the spoon does not count as a cup; judged on the state before the step
    assert step("FFH", "reach_cup1", "wait") == ("HFH", 1.0, True, False)
    assert step("HRH", "pour_cup1", "pour_cup2") == ("EEH", 2.0, True, False)
    assert step("ERH", "stir", "pour_cup2") == ("EEH", 0.0, False, False)  # cup2 is not poured before the step
    # invalid robot actions: no effect, -1, allowed in logs
    assert step("FFT", "wait", "pour_cup1") == ("FFT", -1.0, True, False)
    assert step("HFT", "wait", "reach_cup1") == ("HFT", -1.0, True, False)
    # the goal: +10 on the step that reaches it, then absorbing
    assert step("EEH", "stir", "wait") == ("EED", 11.0, True, False)
    assert step("EEH", "stir", "reach_cup1") == ("EED", 10.0, True, False)
    goal = RECIPE.goal_state("done")
    assert (RECIPE.next_state[goal] == goal).all() and (RECIPE.reward[goal] == 0).all()


def test_recipe_solo_and_team_plans_by_brute_force():
    tables = object_tables(RECIPE)
    assert tables.solo_steps == 6 and tables.team_steps == 4
    # alone: the robot waits; the first step at which the goal is among the states reached
    wait = RECIPE.robot_actions.index("wait")
    states, goal, solo = {RECIPE.start_state}, RECIPE.goal_state("done"), 0
    while goal not in states:
        states |= set(RECIPE.next_state[sorted(states), wait].ravel().tolist())
        solo += 1
    assert solo == 6
    # together: the optimal joint plan (float64 value iteration) takes 4 steps: +2, +2, +1, +1 + 10
    q, v = value_iteration(RECIPE)
    assert greedy_steps(RECIPE, q) == 4
    np.testing.assert_allclose(v[RECIPE.start_state], 2 + 2 * 0.95 + 1 * 0.95**2 + 11 * 0.95**3, atol=1e-9)
    # the plan of the paper: human reach_spoon while robot reach_cup1, ...
    plan = [("reach_spoon", "reach_cup1"), ("reach_cup2", "pour_cup1"), ("pour_cup2", "wait"), ("stir", "wait")]
    state, total = "FFT", 0.0
    for t, (human, robot) in enumerate(plan):
        state, reward, _, _ = step(state, human, robot)
        total += 0.95**t * reward
    assert state == "EED" and total == pytest.approx(v[RECIPE.start_state])


# ---------------------------------------------------------------- table-setting


def test_table_setting_design():
    task = get_task("table-setting")
    tables = object_tables(task)
    names = [item.name for item in tables.description.items]
    assert names == ["plate1", "plate2", "fork1", "fork2", "cup"]
    assert task.state_labels[task.start_state] == "SSSSS" and task.state_labels[task.goal_state("done")] == "TTTTT"
    assert tables.solo_steps == 10 and tables.team_steps == 6 and task.max_steps == 40
    assert not any("fork" in a for a in task.robot_actions) and task.robot_actions[-1] == "wait"

    def allowed(label):  # by hand: one item carried per agent, a fork on the table only beside its plate
        plates, forks, cup = label[:2], label[2:4], label[4]
        return (label.count("H") <= 1 and label.count("R") <= 1
                and all(f != "T" or p == "T" for p, f in zip(plates, forks)))
    every = ("".join(c) for c in itertools.product("SHRT", "SHRT", "SHT", "SHT", "SHRT"))
    assert set(task.state_labels) == {label for label in every if allowed(label)} and task.num_states == 132
    assert step("SSSSS", "pick_fork1", "wait", task)[2]
    assert step("SSHSS", "place_fork1", "wait", task) == ("SSHSS", -1.0, False, False)  # plate1 not on the table yet
    assert step("TSHSS", "place_fork1", "wait", task) == ("TSTSS", 1.0, True, False)
    assert step("SSSSS", "pick_plate1", "pick_plate1", task) == ("HSSSS", 0.0, True, True)
    assert step("RSSSS", "pick_plate2", "place_plate1", task) == ("THSSS", 2.0, True, False)
    q, _ = value_iteration(task)
    assert greedy_steps(task, q) == 6


# ---------------------------------------------------------------- environments


def test_environments_are_reproducible_and_varied():
    first, again = environments("recipe", 20, seed=7), environments("recipe", 20, seed=7)
    assert [t.name for t in first] == [t.name for t in again]
    assert all(np.array_equal(a.next_state, b.next_state) and np.array_equal(a.reward, b.reward) for a, b in zip(first, again))
    assert [t.name for t in environments("recipe", 20, seed=8)] != [t.name for t in first]
    every = environments("recipe", 58, seed=0)
    names = [t.name for t in every]
    assert len(set(names)) == 58 and all(n.startswith("recipe/cups") for n in names)
    assert {len(object_tables(t).description.items) for t in every} == {3, 4}  # 2 or 3 cups and the spoon
    starts = {t.state_labels[t.start_state] for t in every}
    assert "FFT" in starts and "FEFT" in starts and not any(set(s[:-1]) == {"E"} for s in starts)
    assert {t.robot_actions for t in every if "cups2" in t.name} == {
        ("reach_cup1", "pour_cup1", "wait"), ("reach_cup2", "pour_cup2", "wait"), ROBOT}
    assert all(t.num_states < 500 and object_tables(t).solo_steps > 0 for t in every)
    assert not set(names) & set(task_names())


def test_the_default_tasks_are_environments():
    recipe_env = next(t for t in environments("recipe", 58, seed=1) if t.name == "recipe/cups2-reach12-startFFT")
    table_env = next(t for t in environments("table-setting", 34, seed=1) if t.name == "table-setting/settings2-reachp1p2c-startSSSSS")
    for env, task in ((recipe_env, RECIPE), (table_env, get_task("table-setting"))):
        assert env.state_labels == task.state_labels and env.robot_actions == task.robot_actions
        assert all(np.array_equal(getattr(env, f), getattr(task, f)) for f in ("next_state", "reward", "valid", "terminal"))


def test_environment_names_describe_them():
    task = recipe(3, robot_cups=(1, 3), poured=(2,), name="x")
    env = next(t for t in environments("recipe", 58, seed=2) if t.name == "recipe/cups3-reach13-startFEFT")
    assert env.state_labels == task.state_labels and env.robot_actions == ("reach_cup1", "reach_cup3", "pour_cup1", "pour_cup3", "wait")
    tables = {t.name: t for t in environments("table-setting", 34, seed=2)}
    one = tables["table-setting/settings2-reachc-startTSSSS"]
    assert one.state_labels[one.start_state] == "TSSSS" and one.robot_actions == ("pick_cup", "place_cup", "wait")
    assert all(t.num_states < 500 for t in tables.values())


def test_environment_requests_are_checked():
    with pytest.raises(InputError, match="unknown activity 'cleaning'"):
        environments("cleaning", 1, seed=0)
    with pytest.raises(InputError, match="num 59: expected 1 to 58"):
        environments("recipe", 59, seed=0)
    with pytest.raises(InputError, match="robot_cups"):
        recipe(2, robot_cups=(3,))
    with pytest.raises(InputError, match="'fork1' is not one of plate1, plate2, cup"):
        table_setting(robot_reach=("fork1",))


# ---------------------------------------------------------------- bad descriptions


def box_task(human_actions=None, robot=None, items=None, **kw):
    box = Item("box", "SHT", "S", "T")
    pick, place = Action("pick", (("box", "S"),), (("box", "H"),)), Action("place", (("box", "H"),), (("box", "T"),))
    return ObjectTask("box", items or (box,), Agent(human_actions or (pick, place), reach=("box",), **kw),
                      robot or Agent((), reach=()))


@pytest.mark.parametrize("description, message", [
    (box_task((Action("pick", (), (("bowl", "H"),)),)),
     "object task 'box': human action 'pick' effect: unknown object 'bowl' (objects: box)"),
    (box_task((Action("pick", (("box", "S"),), (("box", "X"),)),)),
     "human action 'pick' effect: 'X' is not a state of 'box' (its states: SHT)"),
    (box_task((Action("pick", (("box", "Q"),), (("box", "H"),)),)), "human action 'pick' requires: 'Q' is not a state of 'box'"),
    (box_task(robot=Agent((Action("grab", (), (("box", "H"),)),), reach=())),
     "robot action 'grab': touches 'box', which the robot cannot reach (reach: nothing)"),
    (box_task(robot=Agent((), reach=("shelf",))), "robot reach: unknown object 'shelf'"),
    (box_task((Action("wait", (), (("box", "H"),)),)), "action names must be distinct and not 'wait'"),
    (box_task((Action("look", (("box", "S"),)),)), "human action 'look': no effects"),
    (box_task((Action("pick", (("box", "S"),), (("box", "H"),)),)), "the goal T is not reachable from the start S"),
    (box_task(items=(Item("box", "SHT", "S", "T"), Item("box", "SHT", "S", "T"))), "object names repeat: box, box"),
    (box_task(items=(Item("box", "SHT", "X", "T"),)), "object 'box': start 'X' is not one of its states 'SHT'"),
    (box_task(holds=(HoldLimit(("box",), "R"),)), "human hold limit on 'R': 'R' is not a state of 'box'"),
    (box_task(items=(Item("box", "SHT", "H", "T"),), holds=(HoldLimit(("box",), "H", 0),)), "needs objects, one letter and most >= 1"),
    (box_task()._replace(discount=1.5), "discount 1.5 must lie in"),
])
def test_bad_descriptions_say_what_is_wrong(description, message):
    with pytest.raises(InputError) as error:
        compile_task(description)
    assert message in str(error.value)


def test_a_start_outside_a_hold_limit_is_refused():
    two = (Item("a", "SH", "H", "S"), Item("b", "SH", "H", "S"))
    drop = tuple(Action(f"drop_{n}", ((n, "H"),), ((n, "S"),)) for n in "ab")
    bad = ObjectTask("two", two, Agent(drop, reach=("a", "b"), holds=(HoldLimit(("a", "b"), "H"),)), Agent((), reach=()))
    with pytest.raises(InputError, match="the start HH breaks a hold limit of the human"):
        compile_task(bad)
    assert compile_task(bad._replace(human=bad.human._replace(holds=()))).num_states == 4


def test_hold_limits_and_conflicts_generalise():
    # two agents, one box each may carry; a fight over the same box is the human's
    box = Item("box", "SHRT", "S", "T")
    human = Agent((Action("pick", (("box", "S"),), (("box", "H"),)), Action("place", (("box", "H"),), (("box", "T"),))), ("box",))
    robot = Agent((Action("pick", (("box", "S"),), (("box", "R"),)), Action("place", (("box", "R"),), (("box", "T"),))), ("box",))
    task = compile_task(ObjectTask("box2", (box,), human, robot))
    assert task.state_labels == ("S", "H", "R", "T")
    assert step("S", "pick", "pick", task) == ("H", 0.0, True, True)
    assert object_tables(task).solo_steps == 2 and object_tables(task).team_steps == 2


def test_object_tables_of_other_tasks():
    with pytest.raises(InputError, match="task place-and-drill is not an object task"):
        object_tables(get_task("place-and-drill"))
    assert get_task("table-carrying").objects is None


# ---------------------------------------------------------------- logs of recipe


def recipe_sessions():
    names = RECIPE.state_labels.index, RECIPE.robot_actions.index, RECIPE.human_actions.index
    solo = [("FFT", "wait", "reach_cup1"), ("HFT", "wait", "pour_cup1"), ("EFT", "wait", "reach_cup2"),
            ("EHT", "wait", "pour_cup2"), ("EET", "wait", "reach_spoon"), ("EEH", "wait", "stir")]
    joint = [("FFT", "reach_cup1", "reach_spoon"), ("RFH", "pour_cup1", "reach_cup2"), ("EHH", "wait", "pour_cup2"),
             ("EEH", "reach_cup1", "stir")]  # the last robot action is invalid: allowed in logs
    rows = [[tuple(f(v) for f, v in zip(names, step)) for step in s] for s in (solo, joint)]
    width = 6
    arr = np.zeros((2, width, 3), np.int32)
    mask = np.zeros((2, width), bool)
    for i, s in enumerate(rows):
        arr[i, :len(s)], mask[i, :len(s)] = s, True
    return sessions_from_arrays(arr[..., 0], arr[..., 1], arr[..., 2], mask, [0, 0], RECIPE, condition=["solo", "joint"])


@pytest.mark.parametrize("suffix", [".csv", ".jsonl"])
def test_recipe_logs_round_trip(tmp_path, suffix):
    sessions = recipe_sessions()
    path = tmp_path / f"logs{suffix}"
    write_logs(sessions, path)
    back = read_logs(path, RECIPE)
    for field in ("state", "robot_action", "human_action", "mask", "participant"):
        assert np.array_equal(getattr(back, field), getattr(sessions, field)), field
    assert back.condition.tolist() == ["solo", "joint"] and back.state_labels == RECIPE.state_labels
    # every logged step follows the task's dynamics
    x, r, h, m = back.state, back.robot_action, back.human_action, back.mask
    assert (RECIPE.next_state[x[:, :-1], r[:, :-1], h[:, :-1]][m[:, 1:]] == x[:, 1:][m[:, 1:]]).all()


def test_a_row_with_an_invalid_human_action_is_refused(tmp_path):
    path = tmp_path / "logs.csv"
    path.write_text("session,participant,step,state,robot_action,human_action\n"
                    "s1,p1,0,FFT,reach_cup1,pour_cup1\n"
                    "s1,p1,1,FFT,pour_cup2,reach_cup1\n")
    problems = validate_logs(path, RECIPE)
    assert len(problems) == 1  # the robot's invalid pour_cup2 on row 3 is allowed
    assert problems[0] == (f"{path}:2: column 'human_action': action 'pour_cup1' is invalid in state 'FFT' for task recipe "
                           "(valid there: reach_cup1, reach_cup2, reach_spoon, wait)")
    with pytest.raises(LogError):
        read_logs(path, RECIPE)


# ---------------------------------------------------------------- docs


@pytest.mark.parametrize("module", [objects, activities])
def test_docstring_examples_run(module):
    result = doctest.testmod(module)
    assert result.attempted > 0 and result.failed == 0


def test_docs_example_runs(capsys):
    blocks, fence, current = [], None, []
    for line in DOC.read_text().splitlines():
        if line.startswith("```"):
            if fence is None:
                fence, current = line[3:].strip(), []
            else:
                if fence == "python":
                    blocks.append("\n".join(current))
                fence = None
        elif fence is not None:
            current.append(line)
    assert blocks
    scope: dict = {}
    for code in blocks:
        exec(compile(code, str(DOC), "exec"), scope)
    assert "solo steps" in capsys.readouterr().out


def test_docs_table_of_recipe_at_the_start():
    lines = DOC.read_text().splitlines()
    top = next(i for i, line in enumerate(lines) if line.startswith("| human \\ robot"))
    header = [c.strip(" `") for c in lines[top].strip("|").split("|")][1:]
    assert tuple(header) == ROBOT
    rows = lines[top + 2:top + 2 + len(HUMAN)]
    for human, line in zip(HUMAN, rows):
        cells = [c.strip() for c in line.strip("|").split("|")]
        assert cells[0] == f"`{human}`"
        for robot, cell in zip(ROBOT, cells[1:]):
            label, reward = cell.split()
            assert step("FFT", human, robot)[:2] == (label.strip("`"), float(reward)), (human, robot)


def test_shapes_of_a_description_are_checked():
    pick = Action("pick", (("box", "S"),), ("box", "H"))  # one pair, not a tuple of pairs
    with pytest.raises(InputError, match=r"human action 'pick' effects: expected \(\(object, letters\), \.\.\.\)"):
        compile_task(box_task((pick,)))
    with pytest.raises(InputError, match=r"human reach: expected a tuple of object names, got the string 'box'"):
        compile_task(box_task()._replace(human=Agent((), reach="box")))


def test_both_actions_are_judged_on_the_state_before():
    # the human opens the door while the robot goes through it: the robot's move is invalid this step
    door, robot_at = Item("door", "CO", "C", "O"), Item("robot", "AB", "A", "B")
    human = Agent((Action("open", (("door", "C"),), (("door", "O"),)),), reach=("door",))
    robot = Agent((Action("go", (("door", "O"), ("robot", "A")), (("robot", "B"),)),), reach=("robot",))
    task = compile_task(ObjectTask("door", (door, robot_at), human, robot))
    assert step("CA", "open", "go", task) == ("OA", 0.0, True, False)
    assert step("OA", "wait", "go", task) == ("OB", 11.0, True, False)
    assert object_tables(task).solo_steps == -1 and object_tables(task).team_steps == 2
    assert task.max_steps == 20
    # and the robot's effects do not enable the human's action in the same step (table-setting)
    assert step("RSHSS", "place_fork1", "place_plate1", get_task("table-setting")) == ("TSHSS", 0.0, False, False)
