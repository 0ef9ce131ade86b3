"""Robots that need no model of the person: Fixed and Follow."""

from __future__ import annotations

import jax.numpy as jnp

from coadapt.tasks.simulate import RobotPolicy


def fixed_robot(task, mode: str = "goal1") -> RobotPolicy:
    """The Fixed robot: always acts by one mode (by default toward Goal 1).

    Example:
      >>> from coadapt.tasks import table_carrying
      >>> robot = fixed_robot(table_carrying())
      >>> int(robot.act(robot.init(None), 4, None))   # cw
      0
    """
    actions = jnp.asarray(task.robot_mode_action[task.mode_index(mode)])
    return RobotPolicy(
        init=lambda key: jnp.zeros((), jnp.int32),
        start=lambda state: state,
        act=lambda state, x, key: actions[x],
        update=lambda state, x, a_r, a_h: state,
    )


def follow_robot(task, initial_mode: str | None = None) -> RobotPolicy:
    """A robot that follows the human's mode of the previous step.

    At the start of each session it acts by ``initial_mode`` (default: the task's
    preferred human mode, the preference people state before the study).
    """
    start_mode = task.preferred_mode if initial_mode is None else task.mode_index(initial_mode)
    robot_mode_action = jnp.asarray(task.robot_mode_action)
    human_action_mode = jnp.asarray(task.human_action_mode)

    def update(mode, x, a_r, a_h):
        seen = human_action_mode[x, a_h]
        return jnp.where(seen >= 0, seen, mode).astype(jnp.int32)

    return RobotPolicy(
        init=lambda key: jnp.asarray(start_mode, jnp.int32),
        start=lambda mode: jnp.asarray(start_mode, jnp.int32),
        act=lambda mode, x, key: robot_mode_action[mode, x],
        update=update,
    )
