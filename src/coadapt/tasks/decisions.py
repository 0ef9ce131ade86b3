"""The robot's decision states of a task: where it chooses, and what the human does next.

Every robot-side model (a type's MDP for inverse RL, the cross-training mental model, the
type-MOMDP) sees a task the same way: in decision state ``z`` the robot takes action ``r``,
then the human's *next* action ``h`` (the branch) leads to ``z' = successor[z, r, h]``.

* **Simultaneous tasks** (table carrying, ``Task.human_first = False``): ``z`` is the world
  state ``x`` and ``h`` the human's action of the same step; ``Z = X``.
* **Human-first tasks** (place-and-drill): the human acts, then the robot, knowing that
  action. ``z = (x, h)``, the holes at the start of the step and the human's action of the
  step; robot action ``r`` moves the world to ``x' = next_state[x, r, h]`` and the human's
  next action ``h'`` (taken on ``x'``) gives ``z' = (x', h')``. One more state, the opening
  ``"begin"``, comes before the first human action: there the robot's action does nothing
  (only ``opening_action``, the robot's ``wait`` if it has one, is valid) and the branch is
  the human's first action. ``Z = X * H + 1``, ``z = x * H + h``, the opening last.

A human action that is invalid where it would be taken has ``human_valid = False`` (its
successor is still defined); a branch into a terminal world state is the first valid human
action there (nothing follows it, so the branch is determined), which keeps the successors
of live branches distinct as `coadapt.planning.MOMDP` requires. The team reward of a step
is the task's ``reward[x, r, h]`` (0 at the opening); in a human-first task it is known
before the branch, so it repeats along the ``H`` axis.

Letters: X world states, R robot actions, H human actions, Z decision states,
S sessions, T logged steps, L decision steps per session.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from coadapt.errors import InputError


class Decisions(NamedTuple):
    """A task from the robot's side (see the module docstring).

    Attributes:
      labels: ``[Z]`` names: the world state's label, or ``"<state>|<human action>"``
        and ``"begin"`` in a human-first task.
      state: int ``[Z]`` the world state at the start of the step (-1 at the opening).
      human: int ``[Z]`` the human's action already taken this step (-1: none yet).
      successor: int ``[Z, R, H]`` the decision state after robot action ``r`` when the
        human's next action is ``h``.
      reward: float ``[Z, R, H]`` the task's team reward of the step.
      human_valid: bool ``[Z, R, H]`` whether that next human action is valid where it
        is taken.
      robot_valid: bool ``[Z, R]`` whether ``r`` is valid in ``z`` (unreachable states:
        all valid).
      terminal: bool ``[Z]`` absorbing decision states (a terminal world state).
      start: the first decision state of a session.
      discount: the task's discount.
      human_first: the task's `Task.human_first`.
      opening_action: the one valid robot action at the opening (-1 when simultaneous).
    """

    labels: tuple
    state: np.ndarray
    human: np.ndarray
    successor: np.ndarray
    reward: np.ndarray
    human_valid: np.ndarray
    robot_valid: np.ndarray
    terminal: np.ndarray
    start: int
    discount: float
    human_first: bool
    opening_action: int

    @property
    def num_states(self) -> int:
        return int(self.successor.shape[0])


def decisions(task) -> Decisions:
    """The decision states of ``task`` (see the module docstring).

    Example:
      >>> from coadapt.tasks import get_task
      >>> d = decisions(get_task("place-and-drill"))
      >>> d.num_states, d.labels[d.start], d.labels[int(d.successor[d.start, 3, 0])]
      (109, 'begin', 'EEE|place_A')
      >>> z = d.labels.index("EEE|place_A")   # drill A now, then the human places B
      >>> d.labels[int(d.successor[z, 0, 1])], float(d.reward[z, 0, 1]), bool(d.robot_valid[z, 1])
      ('DEE|place_B', -1.0, False)
      >>> decisions(get_task("table-carrying")).num_states   # its world states
      11
    """
    valid = task.joint_valid  # [X, R, H]
    next_state = np.asarray(task.next_state, np.int64)
    reward = np.asarray(task.reward, np.float64)
    terminal_x = np.asarray(task.terminal, bool)
    num_x, num_r, num_h = next_state.shape
    human_ok = valid.any(axis=1)  # [X, H]: a valid robot reply exists (wait)
    if not task.human_first:
        return Decisions(
            labels=tuple(task.state_labels), state=np.arange(num_x), human=np.full(num_x, -1),
            successor=next_state.astype(np.int32), reward=reward, human_valid=valid.copy(),
            robot_valid=valid.any(axis=2) | ~valid.any(axis=(1, 2))[:, None], terminal=terminal_x.copy(),
            start=int(task.start_state), discount=float(task.discount), human_first=False, opening_action=-1)
    first_ok = np.argmax(human_ok, axis=1)  # [X]
    branch_ok = human_ok & (~terminal_x[:, None] | (np.arange(num_h)[None, :] == first_ok[:, None]))  # [X, H]
    z = np.arange(num_x * num_h)
    x, h = z // num_h, z % num_h
    begin = num_x * num_h
    x_next = next_state[x, :, h]  # [XH, R]
    successor = x_next[:, :, None] * num_h + np.arange(num_h)[None, None, :]
    opening = int(task.robot_actions.index("wait")) if "wait" in task.robot_actions else 0
    succ_begin = np.broadcast_to(int(task.start_state) * num_h + np.arange(num_h), (num_r, num_h))
    successor = np.concatenate([successor, succ_begin[None]]).astype(np.int32)
    rewards = np.concatenate([np.repeat(reward[x, :, h][:, :, None], num_h, axis=2), np.zeros((1, num_r, num_h))])
    human_valid = np.concatenate([branch_ok[x_next], np.broadcast_to(branch_ok[task.start_state], (1, num_r, num_h))])
    reachable = human_ok[x, h]
    robot_valid = np.concatenate([valid[x, :, h] | ~reachable[:, None], (np.arange(num_r) == opening)[None]])
    terminal = np.concatenate([terminal_x[x], [False]])
    labels = tuple(f"{task.state_labels[xi]}|{task.human_actions[hi]}" for xi, hi in zip(x, h)) + ("begin",)
    return Decisions(
        labels=labels, state=np.concatenate([x, [-1]]), human=np.concatenate([h, [-1]]), successor=successor,
        reward=rewards, human_valid=human_valid.copy(), robot_valid=robot_valid, terminal=terminal, start=begin,
        discount=float(task.discount), human_first=True, opening_action=opening)


def decision_steps(d: Decisions, sessions) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """The decision steps of logged sessions: state, robot action, the human's next action.

    Simultaneous tasks: one decision step per logged step, ``(x_t, r_t, h_t)``. Human-first
    tasks: the opening ``(begin, opening_action, h_0)``, then ``((x_t, h_t), r_t, h_{t+1})``;
    the last step's branch is the first valid human action of the final state when that
    state is terminal, and the step is masked out otherwise (a session cut short: its
    next human action is not in the log).

    Returns:
      ``(z, r, h_next, mask)``: int32 ``[S, L]`` three times and bool ``[S, L]`` (``L = T``
      or ``T + 1``).

    Example:
      >>> from coadapt.logs import sessions_from_arrays
      >>> from coadapt.tasks import get_task
      >>> task = get_task("place-and-drill")
      >>> d = decisions(task)
      >>> x = [task.state_labels.index(v) for v in ("EEE", "DEE", "DDE")]   # place and drill A, B, C
      >>> s = sessions_from_arrays([x], [[0, 1, 2]], [[0, 1, 2]], [[True] * 3], [0], task)
      >>> z, r, h, mask = decision_steps(d, s)
      >>> [d.labels[i] for i in z[0]], r[0].tolist(), h[0].tolist(), mask[0].tolist()   # wait at DDD ends it
      (['begin', 'EEE|place_A', 'DEE|place_B', 'DDE|place_C'], [3, 0, 1, 2], [0, 1, 2, 3], [True, True, True, True])
    """
    state = np.asarray(sessions.state, np.int64)
    robot = np.asarray(sessions.robot_action, np.int64)
    human = np.asarray(sessions.human_action, np.int64)
    mask = np.asarray(sessions.mask, bool)
    if not d.human_first:
        if d.num_states != len(sessions.state_labels):
            raise InputError(f"decision_steps: the sessions have {len(sessions.state_labels)} states, the task {d.num_states}")
        return state.astype(np.int32), robot.astype(np.int32), human.astype(np.int32), mask.copy()
    num_h = d.successor.shape[2]
    num_s, num_t = state.shape
    lengths = mask.sum(axis=1)
    z = np.concatenate([np.full((num_s, 1), d.start), state * num_h + human], axis=1)
    r = np.concatenate([np.full((num_s, 1), d.opening_action), robot], axis=1)
    h_next = np.concatenate([human, np.zeros((num_s, 1), np.int64)], axis=1)
    step_mask = np.concatenate([np.ones((num_s, 1), bool), mask], axis=1)
    rows = np.arange(num_s)
    z_last, r_last = z[rows, lengths], r[rows, lengths]  # the last logged step
    after = d.successor[z_last, r_last, 0]  # every branch leaves the same world state
    ends = np.asarray(d.terminal)[after] & (lengths > 0)
    h_next[rows, lengths] = np.where(ends, np.argmax(d.human_valid[z_last, r_last], axis=1), 0)
    step_mask[rows, lengths] = ends
    step_mask[:, 0] &= lengths > 0
    h_next = np.where(step_mask, h_next, 0)
    z = np.where(step_mask, z, d.start)
    r = np.where(step_mask, r, d.opening_action)
    return z.astype(np.int32), r.astype(np.int32), h_next.astype(np.int32), step_mask
