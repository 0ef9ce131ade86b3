"""Human-human Overcooked trials (Carroll et al., NeurIPS 2019) as session logs of coarse tasks.

The data are the cleaned human-human trials that the ``overcooked-ai`` 1.1.0 package ships
(``overcooked_ai_py/data/human_data/clean_{train,test}_trials.pickle``): pickled pandas
DataFrames, one row per time step of one trial, two players moving at the same time. Install
the package without its dependencies (they pull gym and pygame, which coadapt never needs):
``pip install --no-deps overcooked-ai==1.1.0``. The package is never imported (its
``__init__`` imports gym): `data_path` finds the files through the installed distribution's
metadata, and `load_trials` reads them with `RestrictedUnpickler` (SPEC section 6's one
exception to "no pickles": a third-party dataset loaded from its own installed package).

**Layouts** (the data's ``layout_name``; the paper calls ``random0`` *Forced Coordination* and
``random3`` *Counter Circuit*, names `resolve_layout` accepts too): `LAYOUTS`. Each has a task
``overcooked-<layout>`` (`overcooked_task`), registered with `coadapt.tasks.register_task`.

**Trials, sessions, participants.** A trial is one ``(layout_name, workerid_num)`` group of
rows, its steps the rows in ``cur_gameloop`` order (0, 1, 2, ...). The data record one worker
id per trial (``workerid_num``; ``is_leader`` is always true: the rows are the logging
player's record), not one per player, so the two people of a trial are told apart by their
seat. Each trial gives two sessions, one per player ``p`` (0 or 1): that player is the
``human``, the other player is the ``robot`` (the partner), and

* session id ``<layout>-w<worker>-p<p>`` (e.g. ``cramped_room-w01-p0``; the trial id is
  ``<layout>-w<worker>``, with the worker number zero-padded to two digits),
* participant id ``w<worker>-p<p>`` (the trial's worker id and the seat),
* ``round`` the data's ``round_num`` (the layout's place in the worker's sequence of games).

Within one layout every worker has one trial, and the train and test workers of a layout
are disjoint, so session and participant ids are unique within a layout across both splits.

**Actions** (both agents, the order of the package's ``Action.INDEX_TO_ACTION``), from the
data's direction vectors ``[dx, dy]`` (``y`` grows downwards, as in the grid):

    ========  ==============
    label     data
    ========  ==============
    up        ``[0, -1]``
    down      ``[0, 1]``
    right     ``[1, 0]``
    left      ``[-1, 0]``
    stay      ``[0, 0]``
    interact  ``'INTERACT'``
    ========  ==============

**Coarse state**, from the session's human's point of view: what the human holds, what the
partner holds (each one of `HELD`: nothing, onion, tomato, dish, soup), and how many of the
layout's pots are in each status (`POT_STATUS`): ``E`` empty (no soup object on the pot),
``F`` filling (1-2 ingredients), ``C`` cooking (3 ingredients, cooking tick under 20),
``R`` ready (tick 20 or more: the legacy rule of the package's ``SoupState.from_dict``). The
data's soups are ``[ingredient, count, tick]``; soups set down on counters are not counted.
The label is ``<human>/<partner>/<pots>`` with the pots' letters sorted in the order
``E F C R``, e.g. ``onion/nothing/EF``: the human carries an onion, the partner nothing, one
pot is empty and one has 1-2 ingredients. ``cramped_room`` has one pot (``5 * 5 * 4 = 100``
states, e.g. ``dish/onion/C``), the other layouts two (`NUM_POTS`; ``5 * 5 * 10 = 250``
states); trials start with nothing held and every pot empty (``nothing/nothing/EE``).

**Dynamics: none.** The coarse state is not Markov in the joint action (whether an
``interact`` picks up an onion depends on where the player stands, which the coarse state
drops), so these tasks carry placeholder tables: ``next_state[x, r, h] = x`` (the identity),
``reward = 0``, nothing terminal, discount 0.95. They are for fitting models of behaviour
(e.g. the human types of `coadapt.models.types_em` on the joint action tokens), **not for
planning**: a plan on them would optimise nothing. The task has no modes (``modes = ()``,
mode tables ``[0, X]``, ``preferred_mode = -1``), so every BAM-based command (``coadapt plan``,
``export``) refuses it with exit code 2; ``valid = None`` (every joint action is allowed).

Letters: X states, R robot actions, H human actions, S sessions, T steps, N rows.
"""

from __future__ import annotations

import ast
import importlib.metadata
import itertools
import json
import pickle
import sys
from functools import partial
from pathlib import Path

import numpy as np

from coadapt.errors import InputError
from coadapt.logs.sessions import Sessions, sessions_from_arrays
from coadapt.tasks.base import Task, register_task

LAYOUTS = ("cramped_room", "asymmetric_advantages", "coordination_ring", "random0", "random3")
"""The data's ``layout_name`` values, in the paper's order."""

PAPER_NAMES = {"random0": "forced_coordination", "random3": "counter_circuit"}
"""The paper's names of the layouts whose data name differs."""

SPLITS = ("train", "test")
ACTIONS = ("up", "down", "right", "left", "stay", "interact")
"""The action labels of both agents."""

DIRECTIONS = {(0, -1): 0, (0, 1): 1, (1, 0): 2, (-1, 0): 3, (0, 0): 4}
"""The data's direction vector ``(dx, dy)`` of each movement action -> its index in `ACTIONS`."""

INTERACT = 5
HELD = ("nothing", "onion", "tomato", "dish", "soup")
POT_STATUS = "EFCR"
"""A pot's coarse status: empty, filling, cooking, ready."""

NUM_POTS = {"cramped_room": 1, "asymmetric_advantages": 2, "coordination_ring": 2, "random0": 2, "random3": 2}
"""The pots of each layout's grid (the importer checks every trial's grid against it)."""

SOUP_SIZE = 3
COOK_TIME = 20
MAX_STEPS = 1204
"""The longest trial of the data (steps)."""

DISTRIBUTION = "overcooked-ai"
INSTALL = "pip install --no-deps overcooked-ai==1.1.0"
DATA_DIR = "overcooked_ai_py/data/human_data"


# --------------------------------------------------------------------------- the tasks


def pot_labels(num_pots: int = 2) -> tuple:
    """The pot part of the state labels: every multiset of `POT_STATUS` letters, sorted.

    Example:
      >>> pot_labels(2)
      ('EE', 'EF', 'EC', 'ER', 'FF', 'FC', 'FR', 'CC', 'CR', 'RR')
      >>> pot_labels(1)
      ('E', 'F', 'C', 'R')
    """
    return tuple("".join(c) for c in itertools.combinations_with_replacement(POT_STATUS, num_pots))


def state_labels(num_pots: int = 2) -> tuple:
    """All ``[X]`` coarse state labels ``<human>/<partner>/<pots>`` of a layout with ``num_pots`` pots.

    Human-major: the index of ``(human, partner, pots)`` is `state_index`.

    Example:
      >>> labels = state_labels(2)
      >>> len(labels), labels[0], labels[11]
      (250, 'nothing/nothing/EE', 'nothing/onion/EF')
      >>> len(state_labels(1)), state_labels(1)[4]
      (100, 'nothing/onion/E')
    """
    return tuple(f"{a}/{b}/{p}" for a, b, p in itertools.product(HELD, HELD, pot_labels(num_pots)))


def resolve_layout(name: str) -> str:
    """The data's layout name for ``name`` (a data name or the paper's name).

    Raises:
      InputError: an unknown layout, listing the valid names.

    Example:
      >>> resolve_layout("forced_coordination"), resolve_layout("cramped_room")
      ('random0', 'cramped_room')
    """
    if name in LAYOUTS:
        return name
    for data_name, paper_name in PAPER_NAMES.items():
        if name == paper_name:
            return data_name
    known = ", ".join(f"{n} ({PAPER_NAMES[n]})" if n in PAPER_NAMES else n for n in LAYOUTS)
    raise InputError(f"unknown Overcooked layout {name!r} (expected one of: {known})")


def overcooked_task(layout: str = "cramped_room", discount: float = 0.95, max_steps: int = MAX_STEPS) -> Task:
    """The coarse task ``overcooked-<layout>`` (see the module docstring): labels, no dynamics.

    Args:
      layout: a name of `LAYOUTS` (or the paper's name, `resolve_layout`).
      discount: the task's discount (nothing plans on these tasks).
      max_steps: step limit of a simulated session.

    Example:
      >>> task = overcooked_task("cramped_room")   # one pot
      >>> task.name, task.num_states, task.human_actions == task.robot_actions == ACTIONS
      ('overcooked-cramped_room', 100, True)
      >>> x = task.state_labels.index("onion/dish/C")
      >>> int(task.next_state[x, 5, 0]) == x, float(task.reward.max()), task.modes, task.human_mode_action.shape
      (True, 0.0, (), (0, 100))
      >>> overcooked_task("forced_coordination").name, overcooked_task("random0").num_states
      ('overcooked-random0', 250)
    """
    layout = resolve_layout(layout)
    labels = state_labels(NUM_POTS[layout])
    num_x, num_a = len(labels), len(ACTIONS)
    no_modes = np.zeros((0, num_x), dtype=np.int32)
    return Task(
        name=f"overcooked-{layout}",
        state_labels=labels,
        robot_actions=ACTIONS,
        human_actions=ACTIONS,
        modes=(),
        next_state=np.broadcast_to(np.arange(num_x, dtype=np.int32)[:, None, None], (num_x, num_a, num_a)).copy(),
        reward=np.zeros((num_x, num_a, num_a)),
        terminal=np.zeros(num_x, dtype=bool),
        human_mode_action=no_modes,
        robot_mode_action=no_modes.copy(),
        start_state=0,  # nothing held, every pot empty
        preferred_mode=-1,
        discount=float(discount),
        max_steps=int(max_steps),
        goals=(),
        valid=None,
    )


for _layout in LAYOUTS:
    register_task(f"overcooked-{_layout}", partial(overcooked_task, _layout))


# --------------------------------------------------------------------------- parsing rows


def parse_joint_action(text: str) -> tuple[int, int]:
    """The action indices ``(player 0, player 1)`` of a ``joint_action`` cell (see `ACTIONS`).

    Args:
      text: the data's Python-literal text of two actions, each a direction ``[dx, dy]``
        or ``'INTERACT'``.

    Raises:
      InputError: text that is not two such actions.

    Example:
      >>> parse_joint_action("[[0, -1], 'INTERACT']"), parse_joint_action("[[1, 0], [0, 0]]")
      ((0, 5), (2, 4))
    """
    try:
        value = ast.literal_eval(text)
    except (ValueError, SyntaxError, TypeError, MemoryError, RecursionError):
        value = None
    if isinstance(value, (list, tuple)) and len(value) == 2:
        actions = [_action_index(a) for a in value]
        if None not in actions:
            return actions[0], actions[1]
    raise InputError(f"joint action {text!r}: expected two actions, each [dx, dy] with one of "
                     f"{sorted(DIRECTIONS)} or 'INTERACT'")


def _action_index(action):
    if isinstance(action, str):
        return INTERACT if action.upper() == "INTERACT" else None
    if isinstance(action, (list, tuple)) and len(action) == 2 and all(type(v) is int for v in action):
        return DIRECTIONS.get(tuple(action))
    return None


def pot_positions(grid) -> tuple:
    """The ``(x, y)`` of every pot (``P``) of a layout grid, row by row.

    Args:
      grid: the rows of the grid (strings), or the data's ``layout`` cell (their list as text).

    Example:
      >>> pot_positions("['XXPXX', 'O  2O', 'X1  X', 'XDXSX']")
      ((2, 0),)
      >>> pot_positions(["XXXPX", "X 1 P"])
      ((3, 0), (4, 1))
    """
    rows = ast.literal_eval(grid) if isinstance(grid, str) else grid
    return tuple((x, y) for y, row in enumerate(rows) for x, c in enumerate(row) if c == "P")


def pot_status(soup) -> int:
    """The `POT_STATUS` index of a pot's soup ``[ingredient, count, tick]``; ``None``: an empty pot.

    Example:
      >>> [POT_STATUS[pot_status(s)] for s in (None, ["onion", 2, 0], ["onion", 3, 19], ["onion", 3, 20])]
      ['E', 'F', 'C', 'R']
    """
    if soup is None:
        return 0
    _, count, tick = soup
    if count < SOUP_SIZE:
        return 1
    return 2 if tick < COOK_TIME else 3


def parse_state(text: str) -> dict:
    """A ``state`` cell (a Python-literal dict with ``players`` and ``objects``) as a dict.

    JSON after swapping the quotes and the literals ``True``/``False``/``None`` (fast), else
    `ast.literal_eval` (never ``eval``).

    Raises:
      InputError: text that is neither.

    Example:
      >>> parse_state("{'players': [{'position': [1, 2]}], 'pot_explosion': False}")
      {'players': [{'position': [1, 2]}], 'pot_explosion': False}
    """
    try:
        return json.loads(text.replace("'", '"').replace("True", "true").replace("False", "false").replace("None", "null"))
    except ValueError:
        pass
    try:
        return ast.literal_eval(text)
    except (ValueError, SyntaxError, TypeError, MemoryError, RecursionError):
        raise InputError(f"state {text[:80]!r}...: not a Python literal") from None


def coarse_state(state: dict, pots) -> tuple[tuple, int]:
    """``((held by player 0, held by player 1), pot-label index)`` of a parsed ``state``.

    Args:
      state: a `parse_state` dict.
      pots: the ``(x, y)`` of the layout's pots (`pot_positions`).

    Raises:
      InputError: not two players, an unknown held object, or a soup that is not
        ``[ingredient, count, tick]``.

    Example:
      >>> state = {"players": [{"held_object": {"name": "onion"}}, {}],
      ...          "objects": {"2,0": {"name": "soup", "position": [2, 0], "state": ["onion", 3, 7]}}}
      >>> held, pots = coarse_state(state, [(2, 0), (4, 1)])
      >>> [HELD[h] for h in held], pot_labels()[pots]
      (['onion', 'nothing'], 'EC')
    """
    players = state.get("players") if isinstance(state, dict) else None
    if not isinstance(players, list) or len(players) != 2:
        raise InputError(f"state has {len(players) if isinstance(players, list) else 'no'} players (expected 2)")
    held = tuple(_held(p) for p in players)
    soups = {}
    for obj in (state.get("objects") or {}).values():
        if obj.get("name") == "soup":
            soups[tuple(obj.get("position", ()))] = obj.get("state")
    statuses = []
    for pos in pots:
        soup = soups.get(tuple(pos))
        if soup is not None and not (isinstance(soup, list) and len(soup) == 3 and all(type(v) is int for v in soup[1:])):
            raise InputError(f"soup at {list(pos)}: state {soup!r} is not [ingredient, count, tick]")
        statuses.append(pot_status(soup))
    return held, _pot_index(tuple(sorted(statuses)), len(pots))


def _held(player) -> int:
    obj = player.get("held_object") if isinstance(player, dict) else None
    name = "nothing" if obj is None else obj.get("name")
    if name not in HELD:
        raise InputError(f"a player holds {name!r} (expected one of: {', '.join(HELD[1:])})")
    return HELD.index(name)


def _pot_index(statuses: tuple, num_pots: int) -> int:
    return pot_labels(num_pots).index("".join(POT_STATUS[s] for s in statuses))


def state_index(held_human, held_partner, pots, num_pots: int = 2):
    """The index in ``state_labels(num_pots)`` of a human's item, the partner's item and a pot-label index.

    ``(held_human * 5 + held_partner) * len(pot_labels(num_pots)) + pots``; works on arrays.

    Example:
      >>> state_labels(2)[state_index(HELD.index("dish"), 0, pot_labels(2).index("RR"))]
      'dish/nothing/RR'
    """
    return (held_human * len(HELD) + held_partner) * len(pot_labels(num_pots)) + pots


# --------------------------------------------------------------------------- the files


def data_path(split: str) -> Path:
    """The installed ``clean_<split>_trials.pickle`` of ``overcooked-ai``, found without importing it.

    First where the distribution's metadata puts it, then under every ``sys.path`` entry.

    Raises:
      InputError: an unknown split, or the package is not installed (the message names
        the install command).

    Example:
      >>> data_path("train").name
      'clean_train_trials.pickle'
    """
    if split not in SPLITS:
        raise InputError(f"unknown Overcooked split {split!r} (expected one of: {', '.join(SPLITS)})")
    relative = f"{DATA_DIR}/clean_{split}_trials.pickle"
    candidates = []
    try:
        candidates.append(Path(importlib.metadata.distribution(DISTRIBUTION).locate_file(relative)))
    except importlib.metadata.PackageNotFoundError:
        pass
    candidates += [Path(entry or ".") / relative for entry in sys.path]
    for path in candidates:
        if path.is_file():
            return path
    raise InputError(f"the Overcooked human data ({relative}) is not installed: run `{INSTALL}` "
                     "(--no-deps: its dependencies gym and pygame are not needed)")


def _numpy_reconstruct():
    """numpy's array-rebuilding function, wherever this numpy keeps it (``numpy.core`` or ``numpy._core``)."""
    return np.empty(0).__reduce__()[0]


def _allowed():
    """``{(module, name): object}``: everything the trials' pickles refer to, and nothing else."""
    import pandas as pd
    from pandas.core.indexes.base import _new_Index
    from pandas.core.internals import BlockManager

    return {
        ("pandas.core.frame", "DataFrame"): pd.DataFrame,
        ("pandas.core.internals.managers", "BlockManager"): BlockManager,
        ("pandas.core.indexes.base", "_new_Index"): _new_Index,
        ("pandas.core.indexes.base", "Index"): pd.Index,
        # gone in pandas 2; pandas' own pickle compatibility maps it to Index
        ("pandas.core.indexes.numeric", "Int64Index"): pd.Index,
        ("numpy.core.multiarray", "_reconstruct"): _numpy_reconstruct(),
        ("numpy", "ndarray"): np.ndarray,
        ("numpy", "dtype"): np.dtype,
    }


class RestrictedUnpickler(pickle.Unpickler):
    """An unpickler that builds only the pandas and numpy objects of the Overcooked trials.

    ``find_class`` admits exactly the eight ``(module, name)`` pairs the two data files
    refer to (a DataFrame, its BlockManager and Index, numpy arrays and dtypes) and raises
    `coadapt.errors.InputError` for anything else (``os.system``, ``builtins.eval``, ...),
    so a tampered file cannot run code. ``Int64Index`` (removed in pandas 2) becomes
    ``pandas.Index``, as pandas' own compatibility layer does.

    Example:
      >>> import io, pickle
      >>> class Attack:
      ...     def __reduce__(self):
      ...         return (eval, ("print('owned')",))
      >>> RestrictedUnpickler(io.BytesIO(pickle.dumps(Attack()))).load()
      Traceback (most recent call last):
      ...
      coadapt.errors.InputError: refusing to unpickle builtins.eval: not one of the pandas/numpy objects of the Overcooked trials
    """

    def __init__(self, file, **kwargs):
        super().__init__(file, **kwargs)
        self._allowed = _allowed()

    def find_class(self, module, name):
        found = self._allowed.get((module, name))
        if found is None:
            raise InputError(f"refusing to unpickle {module}.{name}: not one of the pandas/numpy objects of the "
                             "Overcooked trials")
        return found


def load_trials(split: str):
    """The ``split`` (``"train"`` or ``"test"``) trials as a pandas DataFrame, one row per step.

    Read from the installed ``overcooked-ai`` package (`data_path`) with `RestrictedUnpickler`.
    Columns used here: ``layout_name``, ``workerid_num``, ``cur_gameloop``, ``round_num``,
    ``joint_action``, ``state`` and ``layout`` (the grid).

    Raises:
      InputError: an unknown split, the package missing, or a file that asks for anything
        the unpickler does not admit.

    Example:
      >>> trials = load_trials("test")
      >>> len(trials), trials.groupby(["layout_name", "workerid_num"]).ngroups
      (44373, 37)
    """
    path = data_path(split)
    with open(path, "rb") as f:
        try:
            trials = RestrictedUnpickler(f).load()
        except InputError as e:
            raise InputError(f"{path}: {e}") from None
    import pandas as pd

    if not isinstance(trials, pd.DataFrame):
        raise InputError(f"{path}: holds a {type(trials).__name__}, not the trials' DataFrame")
    return trials


# --------------------------------------------------------------------------- sessions


def overcooked_sessions(split: str, layout: str | None = None, *, trials=None) -> dict:
    """Sessions of the ``split`` trials, one `Sessions` per layout (module docstring).

    Each trial ``(layout, worker)`` gives two sessions, one per player: that player's action
    as ``human_action``, the partner's as ``robot_action``, the coarse state from the
    player's side as ``state``; session ids ``<layout>-w<worker>-p<player>``, participant
    ids ``w<worker>-p<player>``, ``round`` the data's ``round_num``. Sessions are sorted by id
    and padded to the longest, the form `coadapt.logs.read_logs` returns, so
    `coadapt.logs.write_logs` files read back into equal arrays.

    Args:
      split: ``"train"`` or ``"test"``.
      layout: one layout (`resolve_layout` names); ``None``: every layout of `LAYOUTS`.
      trials: the split's DataFrame if already loaded (`load_trials`); read when ``None``.

    Returns:
      ``{layout: Sessions}`` for task ``overcooked-<layout>``, in the order of `LAYOUTS`.

    Raises:
      InputError: an unknown split or layout, the data missing, or a row that cannot be read
        (the message names the file, the trial and the step).

    Example:
      >>> logs = overcooked_sessions("test", "cramped_room")["cramped_room"]
      >>> logs.num_sessions, str(logs.session_ids[0]), str(logs.participant_ids[0]), logs.state_labels[logs.state[0, 0]]
      (16, 'cramped_room-w02-p0', 'w02-p0', 'nothing/nothing/E')
    """
    names = LAYOUTS if layout is None else (resolve_layout(layout),)
    if trials is None:
        trials = load_trials(split)
    source = f"clean_{split}_trials.pickle" if split in SPLITS else "trials"
    return {name: _layout_sessions(trials[trials["layout_name"] == name], name, source) for name in names}


def _layout_sessions(rows, layout: str, source: str) -> Sessions:
    """The two sessions of every trial of one layout."""
    task = overcooked_task(layout)
    trials = [(int(w), group.sort_values("cur_gameloop")) for w, group in rows.groupby("workerid_num", sort=True)]
    if not trials:
        raise InputError(f"{source}: no trials of layout {layout}")
    width = max(len(group) for _, group in trials)
    actions = {text: _located(parse_joint_action, text, source, layout) for text in rows["joint_action"].unique()}
    num_s = 2 * len(trials)
    state = np.zeros((num_s, width), np.int32)  # [S, T]
    human = np.zeros((num_s, width), np.int32)  # [S, T]
    robot = np.zeros((num_s, width), np.int32)  # [S, T]
    mask = np.zeros((num_s, width), bool)  # [S, T]
    rounds = np.zeros(num_s, np.int32)  # [S]
    ids = []
    for i, (worker, group) in enumerate(trials):
        trial = f"{layout}-w{worker:02d}"
        held, pots = _trial_states(group, f"{source}: trial {trial}", NUM_POTS[layout])
        joint = np.array([actions[a] for a in group["joint_action"]], np.int32)  # [T, 2]
        n = len(group)
        for p in (0, 1):
            s = 2 * i + p
            state[s, :n] = state_index(held[:, p], held[:, 1 - p], pots, NUM_POTS[layout])
            human[s, :n], robot[s, :n], mask[s, :n] = joint[:, p], joint[:, 1 - p], True
            rounds[s] = int(group["round_num"].iloc[0])
            ids.append((f"{trial}-p{p}", f"w{worker:02d}-p{p}"))
    return sessions_from_arrays(state, robot, human, mask, np.arange(num_s), task,
                                session_ids=np.array([s for s, _ in ids]),
                                participant_ids=np.array([p for _, p in ids]), round=rounds)


def _trial_states(group, where: str, num_pots: int):
    """``(held [T, 2], pot-label index [T])`` of one trial's rows, steps checked to be 0, 1, 2, ..."""
    steps = group["cur_gameloop"].to_numpy()
    if not np.array_equal(steps, np.arange(len(steps))):
        raise InputError(f"{where}: cur_gameloop is not 0, 1, 2, ... (got {steps[:5].tolist()}...)")
    grids = group["layout"].unique()
    if len(grids) != 1:
        raise InputError(f"{where}: the layout grid changes within the trial")
    pots = pot_positions(grids[0])
    if len(pots) != num_pots:
        raise InputError(f"{where}: the grid has {len(pots)} pots (the layout's task expects {num_pots})")
    cache = {}
    held = np.zeros((len(group), 2), np.int32)
    pot = np.zeros(len(group), np.int32)
    for t, text in enumerate(group["state"]):
        if text not in cache:
            cache[text] = _located(lambda s: coarse_state(parse_state(s), pots), text, where, step=t)
        held[t], pot[t] = cache[text]
    return held, pot


def _located(fn, text, where, layout=None, step=None):
    """``fn(text)``, an `InputError` prefixed with where it happened."""
    try:
        return fn(text)
    except InputError as e:
        at = f"{where}: layout {layout}" if layout else f"{where}, step {step}"
        raise InputError(f"{at}: {e}") from None
