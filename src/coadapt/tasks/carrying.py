"""The table-carrying task (BAM paper, Fig. 1; SPEC section 2).

The table's angle is an index ``0..n-1``; Goal 2 is one end, Goal 1 (the better
goal) the other. Robot and human each push ``cw`` (+1, toward Goal 1) or ``ccw``
(-1, toward Goal 2); the table moves only when both push the same way.
"""

from __future__ import annotations

import numpy as np

from coadapt.tasks.base import Task, register_task

CW, CCW = 0, 1
GOAL1, GOAL2 = 0, 1


def table_carrying(
    num_angles: int = 11,
    goal1_state: int | None = None,
    goal2_state: int = 0,
    start_state: int = 4,
    goal1_reward: float = 10.0,
    goal2_reward: float = 5.0,
    discount: float = 0.95,
    max_steps: int = 30,
    preferred_mode: str = "goal2",
) -> Task:
    """Build the table-carrying task.

    Example:
      >>> task = table_carrying()
      >>> int(task.next_state[4, 0, 0]), int(task.next_state[4, 0, 1])   # cw together; disagreeing
      (5, 4)
      >>> long = table_carrying(num_angles=43, start_state=19, discount=0.95 ** (1 / 3))
    """
    goal1_state = num_angles - 1 if goal1_state is None else goal1_state
    if not (goal2_state < start_state < goal1_state < num_angles and goal2_state >= 0):
        raise ValueError(
            f"table-carrying needs 0 <= goal2 ({goal2_state}) < start ({start_state}) < goal1 ({goal1_state}) < num_angles ({num_angles})"
        )
    x = np.arange(num_angles)
    step = np.array([+1, -1])  # cw, ccw
    next_state = np.repeat(x[:, None, None], 2, axis=1).repeat(2, axis=2)
    for a in (CW, CCW):
        moved = np.clip(x + step[a], goal2_state, goal1_state)
        next_state[:, a, a] = moved
    terminal = np.zeros(num_angles, dtype=bool)
    terminal[[goal1_state, goal2_state]] = True
    # out-of-range states (below goal 2 or above goal 1) stay put and are terminal.
    terminal[x < goal2_state] = True
    terminal[x > goal1_state] = True
    next_state[terminal] = x[terminal, None, None]
    reward = np.zeros((num_angles, 2, 2))
    live = ~terminal[:, None, None]
    reward += live * (next_state == goal1_state) * goal1_reward
    reward += live * (next_state == goal2_state) * goal2_reward
    human_mode_action = np.array([[CW] * num_angles, [CCW] * num_angles], dtype=np.int32)
    modes = ("goal1", "goal2")
    return Task(
        name="table-carrying",
        state_labels=tuple(str(i) for i in range(num_angles)),
        robot_actions=("cw", "ccw"),
        human_actions=("cw", "ccw"),
        modes=modes,
        next_state=next_state.astype(np.int32),
        reward=reward,
        terminal=terminal,
        human_mode_action=human_mode_action,
        robot_mode_action=human_mode_action.copy(),
        start_state=int(start_state),
        preferred_mode=modes.index(preferred_mode),
        discount=float(discount),
        max_steps=int(max_steps),
        goals=(("goal1", int(goal1_state)), ("goal2", int(goal2_state))),
    )


register_task("table-carrying", table_carrying)
