"""The `Task` type: a finite two-agent task as tables of arrays.

Letters: X world states, R robot actions, H human actions, M modes.
A *mode* is a deterministic policy that gives one human action and one robot
action in each state (BAM paper, Sec. III). A task without modes (place-and-drill)
has ``modes = ()``, mode tables of shape ``[0, X]`` and ``preferred_mode = -1``.
"""

from __future__ import annotations

from typing import Any, Callable, NamedTuple

import numpy as np


class Task(NamedTuple):
    """A finite collaborative task.

    Attributes:
      name: registry name, e.g. ``"table-carrying"``.
      state_labels: ``[X]`` labels as they appear in logs.
      robot_actions: ``[R]`` robot action labels.
      human_actions: ``[H]`` human action labels.
      modes: ``[M]`` mode names.
      next_state: int ``[X, R, H]`` world state after the joint action.
      reward: float ``[X, R, H]`` reward of the joint action.
      terminal: bool ``[X]`` absorbing states (a session ends on reaching one).
      human_mode_action: int ``[M, X]`` the human action of each mode.
      robot_mode_action: int ``[M, X]`` the robot action of each mode.
      start_state: index of the state sessions start in.
      preferred_mode: index of the humans' default (stated) preferred mode; -1 when
        the task has no modes.
      discount: discount factor for planning.
      max_steps: step limit of a simulated session.
      goals: ``((name, state), ...)`` the named goal states, for reports.
      valid: optional bool ``[X, R, H]``: which joint actions are valid in each state
        (``None``: all are). Log readers refuse a row whose joint action is invalid;
        planning sees invalid actions only through ``next_state`` and ``reward``.
      human_first: False when the two act at once (table carrying); True when the human
        acts first in each step and the robot chooses knowing that action (place-and-drill).
        `coadapt.tasks.decisions` builds the robot's decision states from it.
      objects: the `ObjectTables` of a task compiled from an object description
        (`coadapt.tasks.objects`); None otherwise.
    """

    name: str
    state_labels: tuple
    robot_actions: tuple
    human_actions: tuple
    modes: tuple
    next_state: np.ndarray
    reward: np.ndarray
    terminal: np.ndarray
    human_mode_action: np.ndarray
    robot_mode_action: np.ndarray
    start_state: int
    preferred_mode: int
    discount: float
    max_steps: int
    goals: tuple = ()
    valid: np.ndarray | None = None
    human_first: bool = False
    objects: Any = None

    def goal_state(self, name: str) -> int:
        for goal, state in self.goals:
            if goal == name:
                return int(state)
        raise KeyError(f"task {self.name} has no goal {name!r}")

    @property
    def num_states(self) -> int:
        return len(self.state_labels)

    @property
    def joint_valid(self) -> np.ndarray:
        """bool ``[X, R, H]``: `valid`, or all True when the task gives no table."""
        if self.valid is not None:
            return np.asarray(self.valid, dtype=bool)
        return np.ones(np.shape(self.next_state), dtype=bool)

    @property
    def human_action_mode(self) -> np.ndarray:
        """int ``[X, H]``: the first mode whose human action this is, or -1."""
        return _action_mode(self.human_mode_action, len(self.human_actions))

    @property
    def robot_action_mode(self) -> np.ndarray:
        """int ``[X, R]``: the first mode whose robot action this is, or -1."""
        return _action_mode(self.robot_mode_action, len(self.robot_actions))

    def require_modes(self, what: str = "this model") -> None:
        """Raise a clear `coadapt.errors.InputError` when the task has no modes (e.g. place-and-drill).

        Example:
          >>> from coadapt.tasks import get_task
          >>> get_task("place-and-drill").require_modes("BAM")
          Traceback (most recent call last):
          ...
          coadapt.errors.InputError: task place-and-drill has no modes: BAM does not apply to it
        """
        if not self.modes:
            from coadapt.errors import InputError

            raise InputError(f"task {self.name} has no modes: {what} does not apply to it")

    def mode_index(self, name: str) -> int:
        if not self.modes:
            raise ValueError(f"task {self.name} has no modes (asked for mode {name!r})")
        if name not in self.modes:
            raise ValueError(f"unknown mode {name!r} for task {self.name} (expected one of: {', '.join(self.modes)})")
        return self.modes.index(name)


def _action_mode(mode_action: np.ndarray, num_actions: int) -> np.ndarray:
    num_modes, num_states = mode_action.shape
    out = np.full((num_states, num_actions), -1, dtype=np.int32)
    for m in reversed(range(num_modes)):  # reversed so the first mode wins
        out[np.arange(num_states), mode_action[m]] = m
    return out


_REGISTRY: dict[str, Callable[..., Task]] = {}


def register_task(name: str, factory: Callable[..., Task]) -> None:
    """Register a task factory under ``name`` (used by the CLI's ``--task``)."""
    _REGISTRY[name] = factory


def task_names() -> list[str]:
    """Registered task names, in the order they were registered (the default task first)."""
    return list(_REGISTRY)


def get_task(name: str, **params) -> Task:
    """The task registered as ``name``, built with ``params``."""
    if name not in _REGISTRY:
        raise KeyError(f"unknown task {name!r} (known: {', '.join(task_names())})")
    return _REGISTRY[name](**params)
