"""The paper's activities as object descriptions (`coadapt.tasks.objects`), and environments to evaluate on.

**recipe** (SPEC section 8; anticipatory-planning paper, Fig. 4). Cups ``cup1 .. cupN``,
each ``F`` (full, on the table), ``H`` (held by the human), ``R`` (held by the robot) or
``E`` (poured into the bowl), and a ``spoon``: ``T`` (on the table), ``H`` (held by the
human) or ``D`` (stirred: done). The human reaches every object, the robot some cups and
never the spoon; each agent holds at most one cup (the spoon does not count). Actions, in
this order: ``reach_cupX`` (cup X ``F`` -> the agent's letter), ``pour_cupX`` (the agent
holds cup X -> ``E``), for the human also ``reach_spoon`` (``T`` -> ``H``) and ``stir``
(the human holds the spoon and every cup is ``E`` -> ``D``), then ``wait``. The goal is
every cup ``E`` and the spoon ``D``. `recipe` with its defaults is the registered ``recipe``
task: 2 cups, the robot reaching both, start ``FFT``.

**table-setting** (the paper's "setting dinner table"). ``S`` place settings, each a plate
``plateI`` and a fork ``forkI``, and one ``cup``. Plates and the cup are ``S`` (on the
shelf), ``H`` (held by the human), ``R`` (held by the robot) or ``T`` (on the table); the
forks are in the drawer on the human's side, so they are only ``S``, ``H`` or ``T`` and the
robot never reaches them. Each agent carries one item at a time. Actions: ``pick_ITEM``
(``S`` -> the agent's letter), then ``place_ITEM`` (the agent's letter -> ``T``; a fork goes
beside its plate, so ``place_forkI`` needs ``plateI`` on the table), then ``wait``. The goal
is everything on the table. The registered ``table-setting`` task: 2 settings, the robot
reaching both plates and the cup, everything on the shelf; 10 steps alone, 6 together.

`environments` draws environments of an activity for leave-one-environment-out evaluation.
"""

from __future__ import annotations

import itertools

import numpy as np

from coadapt.errors import InputError
from coadapt.tasks.base import Task, register_task
from coadapt.tasks.objects import Action, Agent, HoldLimit, Item, ObjectTask, compile_task


def _numbers(values, num: int, what: str) -> tuple:
    """``values`` as sorted distinct 1-based indices up to ``num``."""
    out = tuple(sorted({int(v) for v in values}))
    if any(v < 1 or v > num for v in out):
        raise InputError(f"{what} {tuple(values)}: expected numbers from 1 to {num}")
    return out


def recipe_objects(num_cups: int = 2, robot_cups=None, poured=(), name: str = "recipe") -> ObjectTask:
    """The recipe activity's description (module docstring).

    Args:
      num_cups: number of cups (1 to 4).
      robot_cups: the cups (1-based) the robot can reach; default all.
      poured: the cups (1-based) already poured at the start.
      name: the task's name.

    Example:
      >>> d = recipe_objects(num_cups=3, robot_cups=(2,), poured=(1,))
      >>> [item.start for item in d.items], [a.name for a in d.robot.actions]
      (['E', 'F', 'F', 'T'], ['reach_cup2', 'pour_cup2'])
    """
    if not 1 <= int(num_cups) <= 4:
        raise InputError(f"recipe: num_cups {num_cups}: expected 1 to 4")
    every = tuple(range(1, int(num_cups) + 1))
    robot_cups = every if robot_cups is None else _numbers(robot_cups, len(every), "recipe: robot_cups")
    poured = _numbers(poured, len(every), "recipe: poured")
    cups = tuple(f"cup{i}" for i in every)
    items = tuple(Item(f"cup{i}", "FHRE", "E" if i in poured else "F", "E") for i in every) + (Item("spoon", "THD", "T", "D"),)

    def cup_actions(numbers, letter):
        reach = [Action(f"reach_cup{i}", ((f"cup{i}", "F"),), ((f"cup{i}", letter),)) for i in numbers]
        pour = [Action(f"pour_cup{i}", ((f"cup{i}", letter),), ((f"cup{i}", "E"),)) for i in numbers]
        return tuple(reach + pour)

    spoon = (Action("reach_spoon", (("spoon", "T"),), (("spoon", "H"),)),
             Action("stir", (("spoon", "H"),) + tuple((c, "E") for c in cups), (("spoon", "D"),)))
    human = Agent(cup_actions(every, "H") + spoon, reach=cups + ("spoon",), holds=(HoldLimit(cups, "H"),))
    robot = Agent(cup_actions(robot_cups, "R"), reach=tuple(f"cup{i}" for i in robot_cups), holds=(HoldLimit(cups, "R"),))
    return ObjectTask(name, items, human, robot)


def recipe(num_cups: int = 2, robot_cups=None, poured=(), name: str = "recipe") -> Task:
    """The recipe task (SPEC section 8 with the defaults); arguments as `recipe_objects`.

    Example:
      >>> task = recipe()
      >>> x, r, h = task.state_labels.index("FFT"), task.robot_actions.index("reach_cup1"), task.human_actions.index("reach_cup1")
      >>> task.state_labels[task.next_state[x, r, h]], float(task.reward[x, r, h])   # the robot is overridden
      ('HFT', 0.0)
    """
    return compile_task(recipe_objects(num_cups, robot_cups, poured, name))


def table_setting_objects(settings: int = 2, robot_reach=None, on_table=(), name: str = "table-setting") -> ObjectTask:
    """The table-setting activity's description (module docstring).

    Args:
      settings: number of place settings (1 to 3; each a plate and a fork).
      robot_reach: the plates and cup the robot can reach, by name; default all of them.
      on_table: the items already on the table at the start, by name.
      name: the task's name.

    Example:
      >>> d = table_setting_objects(settings=1, robot_reach=("cup",))
      >>> [item.name for item in d.items], [a.name for a in d.robot.actions]
      (['plate1', 'fork1', 'cup'], ['pick_cup', 'place_cup'])
    """
    if not 1 <= int(settings) <= 3:
        raise InputError(f"table-setting: settings {settings}: expected 1 to 3")
    numbers = range(1, int(settings) + 1)
    carried = tuple(f"plate{i}" for i in numbers) + ("cup",)  # what the robot may carry
    names = tuple(f"plate{i}" for i in numbers) + tuple(f"fork{i}" for i in numbers) + ("cup",)
    robot_reach = carried if robot_reach is None else tuple(robot_reach)
    for what, given, allowed in (("robot_reach", robot_reach, carried), ("on_table", tuple(on_table), names)):
        unknown = [n for n in given if n not in allowed]
        if unknown:
            raise InputError(f"table-setting: {what}: {unknown[0]!r} is not one of {', '.join(allowed)}")
    items = tuple(Item(n, "SHT" if n.startswith("fork") else "SHRT", "T" if n in on_table else "S", "T") for n in names)

    def actions(reach, letter):
        pick = [Action(f"pick_{n}", ((n, "S"),), ((n, letter),)) for n in reach]
        beside = {n: ((n.replace("fork", "plate"), "T"),) if n.startswith("fork") else () for n in reach}
        place = [Action(f"place_{n}", ((n, letter),) + beside[n], ((n, "T"),)) for n in reach]
        return tuple(pick + place)

    robot_reach = tuple(n for n in carried if n in robot_reach)  # in object order
    human = Agent(actions(names, "H"), reach=names, holds=(HoldLimit(names, "H"),))
    robot = Agent(actions(robot_reach, "R"), reach=robot_reach, holds=(HoldLimit(carried, "R"),))
    return ObjectTask(name, items, human, robot)


def table_setting(settings: int = 2, robot_reach=None, on_table=(), name: str = "table-setting") -> Task:
    """The table-setting task; arguments as `table_setting_objects`.

    Example:
      >>> from coadapt.tasks.objects import object_tables
      >>> task = table_setting()
      >>> task.state_labels[task.start_state], object_tables(task).solo_steps, object_tables(task).team_steps
      ('SSSSS', 10, 6)
    """
    return compile_task(table_setting_objects(settings, robot_reach, on_table, name))


register_task("recipe", recipe)
register_task("table-setting", table_setting)


# ------------------------------------------------------------------ environments


def _subsets(values, smallest: int, largest: int):
    return [c for k in range(smallest, largest + 1) for c in itertools.combinations(values, k)]


def _recipe_environments():
    """Every recipe environment: 2 or 3 cups, the robot reaching a non-empty subset, all but one cup possibly poured."""
    out = []
    for n in (2, 3):
        cups = range(1, n + 1)
        for reach, poured in itertools.product(_subsets(cups, 1, n), _subsets(cups, 0, n - 1)):
            start = "".join("E" if i in poured else "F" for i in cups) + "T"
            name = f"recipe/cups{n}-reach{''.join(map(str, reach))}-start{start}"
            out.append((name, lambda n=n, reach=reach, poured=poured, name=name: recipe(n, reach, poured, name)))
    return out


def _table_environments():
    """Every table-setting environment: 1 or 2 settings, the robot reaching a non-empty subset of the plates and
    cup, any of the plates already on the table."""
    out = []
    for s in (1, 2):
        plates = tuple(f"plate{i}" for i in range(1, s + 1))
        for reach, on_table in itertools.product(_subsets(plates + ("cup",), 1, s + 1), _subsets(plates, 0, s)):
            short = "".join("c" if n == "cup" else "p" + n[-1] for n in reach)
            start = "".join("T" if p in on_table else "S" for p in plates) + "S" * (s + 1)
            name = f"table-setting/settings{s}-reach{short}-start{start}"
            out.append((name, lambda s=s, reach=reach, on_table=on_table, name=name: table_setting(s, reach, on_table, name)))
    return out


_ENVIRONMENTS = {"recipe": _recipe_environments, "table-setting": _table_environments}


def environments(activity: str, num: int, seed: int) -> list[Task]:
    """``num`` distinct environments of an activity, drawn uniformly without replacement.

    Environments vary the number of objects (recipe: 2 or 3 cups; table-setting: 1 or 2
    place settings), what the robot reaches (a non-empty subset of the cups, or of the
    plates and the cup) and the start (recipe: some cups already poured, never all;
    table-setting: some plates already on the table). Each `Task` is named after its
    environment, e.g. ``recipe/cups3-reach13-startFEFT`` (3 cups, the robot reaches cups 1
    and 3, cup 2 poured); the registered task is one of them (``recipe/cups2-reach12-startFFT``,
    ``table-setting/settings2-reachp1p2c-startSSSSS``). They are values, not registered.

    Args:
      activity: ``"recipe"`` or ``"table-setting"``.
      num: how many (recipe has 58 environments, table-setting 34).
      seed: the draw's seed; the same seed gives the same list.

    Example:
      >>> [task.name for task in environments("recipe", 2, seed=0)] == [t.name for t in environments("recipe", 2, seed=0)]
      True
      >>> len(environments("table-setting", 34, seed=1)), environments("recipe", 1, seed=3)[0].name.startswith("recipe/cups")
      (34, True)
    """
    if activity not in _ENVIRONMENTS:
        raise InputError(f"unknown activity {activity!r} (known: {', '.join(_ENVIRONMENTS)})")
    every = _ENVIRONMENTS[activity]()
    if not 1 <= int(num) <= len(every):
        raise InputError(f"environments({activity!r}): num {num}: expected 1 to {len(every)}")
    picks = np.random.default_rng(int(seed)).choice(len(every), size=int(num), replace=False)
    return [every[int(i)][1]() for i in picks]
