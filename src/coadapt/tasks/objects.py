"""Two-agent object tasks as data: a small description compiled to a `Task` (anticipatory-planning paper, Sec. 3.1).

A task is a set of objects, each in one of a few *affordance states* (one letter each,
e.g. a cup ``F`` full, ``H`` held by the human, ``R`` held by the robot, ``E`` poured). A
world state is one letter per object; its label is the letters concatenated in object
order (``"FFT"``: cup1 and cup2 full, the spoon on the table). Each agent has actions with

* **preconditions** (``requires``): each named object must be in one of the given letters
  (an agent may look at any object);
* **effects** (``effects``): the named objects take the given letters; an action *touches*
  the objects its effects name, and those must be within the agent's ``reach``;
* **hold limits** (``holds``): at most ``most`` of a group of objects may be in the agent's
  holding letter; an action whose own effects would break that is invalid;

and a ``wait``, always valid, added last. The goal is every object at its ``goal`` letter,
absorbing.

Semantics of one step from state ``x`` with human action ``h`` and robot action ``r``
(both act at once):

1. each action is judged on ``x``: valid when its preconditions hold and, applied to ``x``
   alone, it keeps the agent's hold limits;
2. a *conflict*: both valid, neither ``wait``, touching a common object. The human's action
   applies, the robot's does not (it is *overridden*);
3. every valid action that is not overridden applies its effects (an invalid one has none);
4. team reward: ``+applied`` per applied non-wait action, ``+invalid`` per invalid action,
   ``+overridden`` per overridden one, ``+goal`` on the step that reaches the goal; in the
   goal nothing moves and nothing is earned.

Compilation enumerates only the states reachable from the start: breadth first, the start
as state 0, each state's joint actions expanded with the human's action varying slowest
(both in description order), a state numbered when first reached. ``Task.valid[x, r, h]``
is the human's validity (a log row with an invalid human action is refused; an invalid robot
action is allowed in logs: it costs and does nothing). `object_tables` gives the per-agent
tables the planners and studies need. Activities built from this format live in
`coadapt.tasks.activities`; ``docs/object_tasks.md`` walks through the format.

Letters: X states, R robot actions, H human actions, N objects.
"""

from __future__ import annotations

import math
from collections import deque
from typing import NamedTuple

import numpy as np

from coadapt.errors import InputError
from coadapt.tasks.base import Task

WAIT = "wait"
MAX_STATES = 10_000


class Item(NamedTuple):
    """An object: its affordance states (one letter each), where it starts and where the goal wants it.

    Attributes:
      name: e.g. ``"cup1"``.
      states: the letters, e.g. ``"FHRE"``.
      start: the letter at the start.
      goal: the letter in the goal.
    """

    name: str
    states: str
    start: str
    goal: str


class Action(NamedTuple):
    """An action of one agent.

    Attributes:
      name: its label in logs, e.g. ``"reach_cup1"``.
      requires: ``((object, letters), ...)``: each object must be in one of ``letters``.
      effects: ``((object, letter), ...)``: what the action sets (the objects it touches).
    """

    name: str
    requires: tuple = ()
    effects: tuple = ()


class HoldLimit(NamedTuple):
    """At most ``most`` of ``objects`` may be in the letter ``state`` (e.g. one cup held, ``"H"``)."""

    objects: tuple
    state: str
    most: int = 1


class Agent(NamedTuple):
    """One agent: its actions (``wait`` is added last), the objects it can reach, its hold limits."""

    actions: tuple
    reach: tuple
    holds: tuple = ()


class Rewards(NamedTuple):
    """Team reward terms of one step (SPEC section 8's values by default)."""

    applied: float = 1.0
    invalid: float = -1.0
    overridden: float = -1.0
    goal: float = 10.0


class ObjectTask(NamedTuple):
    """A two-agent object task; `compile_task` turns it into a `Task`.

    Attributes:
      name: the task's name.
      items: the `Item` s, in state-label order.
      human, robot: the two `Agent` s.
      rewards: the `Rewards`.
      discount: discount factor for planning.
      max_steps: step limit of a simulated session (None: 4 x the solo path, at least 20).
    """

    name: str
    items: tuple
    human: Agent
    robot: Agent
    rewards: Rewards = Rewards()
    discount: float = 0.95
    max_steps: int | None = None


class ObjectTables(NamedTuple):
    """The tables of a compiled object task (``Task.objects``).

    Attributes:
      human_valid: bool ``[X, H]`` the human's action is valid in the state.
      robot_valid: bool ``[X, R]`` the robot's action is valid in the state.
      conflict: bool ``[X, R, H]`` both valid, neither ``wait``, touching a common object.
      solo_steps: fewest steps from the start to the goal for the human alone, the robot
        waiting throughout (the paper's ``n_h``); -1 when the human cannot do it alone.
      team_steps: fewest steps from the start to the goal for the two together.
      description: the source `ObjectTask`.
    """

    human_valid: np.ndarray  # [X, H]
    robot_valid: np.ndarray  # [X, R]
    conflict: np.ndarray  # [X, R, H]
    solo_steps: int
    team_steps: int
    description: ObjectTask


class _Compiled(NamedTuple):
    """One agent's actions (``wait`` last) as indices: per action its requires ``((n, letter set), ...)``, effects
    ``((n, letter), ...)`` and touched objects; the hold limits as ``(((n, letter), ...), most)``."""

    names: tuple
    requires: tuple
    effects: tuple
    touched: tuple
    holds: tuple


def compile_task(description: ObjectTask) -> Task:
    """Compile an object description to a `Task` (semantics and state order: module docstring).

    Args:
      description: the `ObjectTask`.

    Returns:
      The `Task`: ``next_state`` int32 and ``reward`` float32 ``[X, R, H]``, ``valid`` the
      human's validity broadcast over ``R``, ``terminal`` only the goal, no modes,
      ``goals = (("done", goal),)``, ``human_first = False``, ``objects`` the `ObjectTables`.

    Raises:
      InputError: the description names an unknown object or letter, lets an agent touch an
        object it cannot reach, starts outside a hold limit, or cannot reach its goal.

    Example:
      >>> box = Item("box", states="SHT", start="S", goal="T")   # shelf, held, table
      >>> human = Agent((Action("pick", (("box", "S"),), (("box", "H"),)),
      ...                Action("place", (("box", "H"),), (("box", "T"),))), reach=("box",))
      >>> task = compile_task(ObjectTask("box", (box,), human, Agent((), reach=())))
      >>> task.state_labels, task.human_actions, task.robot_actions
      (('S', 'H', 'T'), ('pick', 'place', 'wait'), ('wait',))
      >>> float(task.reward[1, 0, 1]), object_tables(task).solo_steps   # place: +1 and +10
      (11.0, 2)
    """
    _check_description(description)
    items = description.items
    human, robot = _compile_agent(description, "human"), _compile_agent(description, "robot")
    start = tuple(item.states.index(item.start) for item in items)
    goal = tuple(item.states.index(item.goal) for item in items)
    for who, agent in (("human", human), ("robot", robot)):
        if not _within_limits(agent, start):
            raise InputError(f"object task {description.name!r}: the start {_label(items, start)} breaks a hold limit of the {who}")
    states, edges, depth = _explore(description, human, robot, start, goal)
    index = {s: i for i, s in enumerate(states)}
    if goal not in index:
        raise InputError(f"object task {description.name!r}: the goal {_label(items, goal)} is not reachable from the start "
                         f"{_label(items, start)}")
    num_x, num_h, num_r = len(states), len(human.names), len(robot.names)
    shape = (num_x, num_h, num_r)  # the order of `edges`; the Task's tables are [X, R, H]
    next_state = np.array([index[after] for after, _ in edges], np.int32).reshape(shape).transpose(0, 2, 1)
    reward = np.array([value for _, value in edges], np.float32).reshape(shape).transpose(0, 2, 1)
    human_valid = np.array([[_valid(human, a, s) for a in range(num_h)] for s in states], bool).reshape(num_x, num_h)
    robot_valid = np.array([[_valid(robot, a, s) for a in range(num_r)] for s in states], bool).reshape(num_x, num_r)
    touch = np.array([[bool(human.touched[h] & robot.touched[r]) for h in range(num_h)] for r in range(num_r)], bool)
    conflict = robot_valid[:, :, None] & human_valid[:, None, :] & touch[None]
    goal_x = index[goal]
    terminal = np.arange(num_x) == goal_x
    solo = _solo_steps(next_state, goal_x)
    max_steps = description.max_steps or max(20, 4 * (solo if solo > 0 else depth[goal]))
    no_modes = np.zeros((0, num_x), np.int32)
    tables = ObjectTables(human_valid, robot_valid, conflict, solo, int(depth[goal]), description)
    return Task(
        name=description.name, state_labels=tuple(_label(items, s) for s in states), robot_actions=robot.names,
        human_actions=human.names, modes=(), next_state=next_state, reward=reward, terminal=terminal,
        human_mode_action=no_modes, robot_mode_action=no_modes.copy(), start_state=0, preferred_mode=-1,
        discount=float(description.discount), max_steps=int(max_steps), goals=(("done", goal_x),),
        valid=np.repeat(human_valid[:, None, :], num_r, axis=1), human_first=False, objects=tables)


def object_tables(task: Task) -> ObjectTables:
    """The `ObjectTables` of a task compiled from an object description.

    Raises:
      InputError: the task is not an object task.

    Example:
      >>> from coadapt.tasks import get_task
      >>> tables = object_tables(get_task("recipe"))
      >>> tables.solo_steps, tables.team_steps, tables.conflict.shape
      (6, 4, (29, 5, 7))
      >>> object_tables(get_task("table-carrying"))
      Traceback (most recent call last):
      ...
      coadapt.errors.InputError: task table-carrying is not an object task
    """
    tables = getattr(task, "objects", None)
    if tables is None:
        raise InputError(f"task {task.name} is not an object task")
    return tables


# ------------------------------------------------------------------ checking the description


def _check_description(d: ObjectTask) -> None:
    where = f"object task {d.name!r}"
    names = [item.name for item in d.items]
    if not d.items:
        raise InputError(f"{where}: no objects")
    if len(set(names)) != len(names):
        raise InputError(f"{where}: object names repeat: {', '.join(names)}")
    for item in d.items:
        if not item.states or len(set(item.states)) != len(item.states):
            raise InputError(f"{where}: object {item.name!r}: states {item.states!r} must be distinct letters")
        for field in ("start", "goal"):
            if len(getattr(item, field)) != 1 or getattr(item, field) not in item.states:
                raise InputError(f"{where}: object {item.name!r}: {field} {getattr(item, field)!r} is not one of its states "
                                 f"{item.states!r}")
    for field, value in d.rewards._asdict().items():
        if not math.isfinite(float(value)):
            raise InputError(f"{where}: reward {field} {value!r} is not finite")
    if not 0.0 < float(d.discount) <= 1.0:
        raise InputError(f"{where}: discount {d.discount} must lie in (0, 1]")
    if d.max_steps is not None and int(d.max_steps) < 1:
        raise InputError(f"{where}: max_steps {d.max_steps} must be at least 1")


def _names(value, what: str) -> tuple:
    """``value`` as a tuple of object names (a bare string is a likely slip for a 1-tuple)."""
    if isinstance(value, str):
        raise InputError(f"{what}: expected a tuple of object names, got the string {value!r} (write ({value!r},))")
    return tuple(value)


def _pairs(value, what: str) -> tuple:
    """``value`` as ``((object, letters), ...)``."""
    pairs = tuple(value)
    if any(isinstance(p, str) or len(p) != 2 for p in pairs):
        raise InputError(f"{what}: expected ((object, letters), ...), got {value!r}")
    return pairs


def _compile_agent(d: ObjectTask, who: str) -> _Compiled:
    agent = getattr(d, who)
    items = {item.name: (n, item) for n, item in enumerate(d.items)}
    where = f"object task {d.name!r}: {who}"

    def letter(obj, letters, what):
        if obj not in items:
            raise InputError(f"{what}: unknown object {obj!r} (objects: {', '.join(items)})")
        n, item = items[obj]
        bad = [c for c in letters if c not in item.states]
        if bad or not letters:
            raise InputError(f"{what}: {letters!r} is not a state of {obj!r} (its states: {item.states})")
        return n, frozenset(item.states.index(c) for c in letters)

    reach = _names(agent.reach, f"{where} reach")
    unknown = [obj for obj in reach if obj not in items]
    if unknown:
        raise InputError(f"{where} reach: unknown object {unknown[0]!r} (objects: {', '.join(items)})")
    names = [a.name for a in agent.actions]
    if WAIT in names or len(set(names)) != len(names):
        raise InputError(f"{where}: action names must be distinct and not {WAIT!r} (added by itself): {', '.join(names)}")
    requires, effects, touched = [], [], []
    for action in agent.actions:
        what = f"{where} action {action.name!r}"
        needs = _pairs(action.requires, f"{what} requires")
        requires.append(tuple(letter(obj, letters, f"{what} requires") for obj, letters in needs))
        if not action.effects:
            raise InputError(f"{what}: no effects (an action must change an object)")
        sets = []
        for obj, value in _pairs(action.effects, f"{what} effects"):
            n, letters = letter(obj, value, f"{what} effect")
            if len(value) != 1:
                raise InputError(f"{what} effect: {obj!r} must take one letter, got {value!r}")
            if obj not in reach:
                raise InputError(f"{what}: touches {obj!r}, which the {who} cannot reach (reach: {', '.join(reach) or 'nothing'})")
            sets.append((n, next(iter(letters))))
        if len({n for n, _ in sets}) != len(sets):
            raise InputError(f"{what}: an object appears twice in its effects")
        effects.append(tuple(sets))
        touched.append(frozenset(n for n, _ in sets))
    holds = []
    for limit in agent.holds:
        what = f"{where} hold limit on {limit.state!r}"
        group = _names(limit.objects, what)
        if int(limit.most) < 1 or not group or len(limit.state) != 1:
            raise InputError(f"{what}: needs objects, one letter and most >= 1, "
                             f"got {limit.objects!r}, {limit.state!r}, {limit.most!r}")
        group = tuple((n, next(iter(s))) for n, s in (letter(obj, limit.state, what) for obj in group))
        holds.append((group, int(limit.most)))
    # wait: no preconditions, no effects, touches nothing
    return _Compiled((*names, WAIT), (*requires, ()), (*effects, ()), (*touched, frozenset()), tuple(holds))


# ------------------------------------------------------------------ semantics


def _label(items, state) -> str:
    return "".join(item.states[s] for item, s in zip(items, state))


def _apply(agent: _Compiled, a: int, state: tuple) -> tuple:
    out = list(state)
    for n, value in agent.effects[a]:
        out[n] = value
    return tuple(out)


def _within_limits(agent: _Compiled, state: tuple) -> bool:
    return all(sum(state[n] == value for n, value in group) <= most for group, most in agent.holds)


def _valid(agent: _Compiled, a: int, state: tuple) -> bool:
    if not all(state[n] in letters for n, letters in agent.requires[a]):
        return False
    return _within_limits(agent, _apply(agent, a, state))


def _step(d: ObjectTask, human: _Compiled, robot: _Compiled, h: int, r: int, state: tuple, goal: tuple):
    """``(next state, reward)`` of one joint action from a state that is not the goal."""
    human_ok, robot_ok = _valid(human, h, state), _valid(robot, r, state)
    overridden = human_ok and robot_ok and bool(human.touched[h] & robot.touched[r])
    after = _apply(human, h, state) if human_ok else state
    if robot_ok and not overridden:
        after = _apply(robot, r, after)
    applied = (human_ok and bool(human.effects[h])) + (robot_ok and not overridden and bool(robot.effects[r]))
    rw = d.rewards
    reward = (rw.applied * applied + rw.invalid * ((not human_ok) + (not robot_ok)) + rw.overridden * overridden
              + rw.goal * (after == goal))
    return after, float(reward)


def _explore(d, human, robot, start, goal):
    """Breadth-first search from the start: ``(states, edges, depth)``.

    ``edges`` lists ``(next state, reward)`` for every state, human action, robot action
    (in that order, the last varying fastest); ``depth`` maps a state to its BFS level.
    """
    states, depth, edges = [start], {start: 0}, []
    queue = deque([start])
    while queue:
        state = queue.popleft()
        for h in range(len(human.names)):
            for r in range(len(robot.names)):
                edge = (state, 0.0) if state == goal else _step(d, human, robot, h, r, state, goal)
                edges.append(edge)
                if edge[0] not in depth:
                    depth[edge[0]] = depth[state] + 1
                    states.append(edge[0])
                    queue.append(edge[0])
                    if len(states) > MAX_STATES:
                        raise InputError(f"object task {d.name!r}: more than {MAX_STATES} reachable states; describe a smaller task")
    return states, edges, depth


def _solo_steps(next_state: np.ndarray, goal: int) -> int:
    """Fewest steps from state 0 to ``goal`` with the robot waiting (its last action); -1 if it cannot."""
    moves = next_state[:, -1, :]  # [X, H]
    seen, frontier, steps = {0}, {0}, 0
    while frontier:
        if goal in frontier:
            return steps
        frontier = {int(y) for x in frontier for y in moves[x]} - seen
        seen |= frontier
        steps += 1
    return -1
