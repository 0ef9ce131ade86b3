"""Robots that need no model of the person: Fixed, Follow and Chance (random).

They live with the tasks (not in `coadapt.robots`) so that lower levels, such as
simulation-based calibration in `coadapt.inference`, can simulate with them. Their
functions are module-level and wrapped in `jax.tree_util.Partial` with the task's
tables as leaves, so a freshly built robot does not recompile `coadapt.tasks.rollout`.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
from jax.tree_util import Partial

from coadapt.tasks.simulate import RobotPolicy


def _zero(key):
    return jnp.zeros((), jnp.int32)


def _same(state, *_):
    return state


def _act_by_state(actions, state, x, key):
    return actions[x]


def state_table_robot(actions) -> RobotPolicy:
    """A stateless robot that takes ``actions[x]`` in world state ``x`` (int ``[X]``).

    The Fixed robot (one mode's actions) and the Cross-training robot (its mental model's
    policy) are both this robot.

    Example:
      >>> robot = state_table_robot([1, 0, 1])
      >>> int(robot.act(robot.init(None), 2, None))
      1
    """
    return RobotPolicy(init=Partial(_zero), start=Partial(_same), act=Partial(_act_by_state, jnp.asarray(actions, jnp.int32)),
                       update=Partial(_same))


def fixed_robot(task, mode: str = "goal1") -> RobotPolicy:
    """The Fixed robot: always acts by one mode (by default toward Goal 1).

    Example:
      >>> from coadapt.tasks import table_carrying
      >>> robot = fixed_robot(table_carrying())
      >>> int(robot.act(robot.init(None), 4, None))   # cw
      0
    """
    return state_table_robot(task.robot_mode_action[task.mode_index(mode)])


def _mode(start_mode, *_):
    return start_mode


def _act_by_mode(robot_mode_action, mode, x, key):
    return robot_mode_action[mode, x]


def _follow(human_action_mode, mode, x, a_r, a_h):
    seen = human_action_mode[x, a_h]
    return jnp.where(seen >= 0, seen, mode).astype(jnp.int32)


def follow_robot(task, initial_mode: str | None = None) -> RobotPolicy:
    """A robot that follows the human's mode of the previous step.

    At the start of each session it acts by ``initial_mode`` (default: the task's
    preferred human mode, the preference people state before the study).

    Example:
      >>> from coadapt.tasks import table_carrying
      >>> task = table_carrying()
      >>> robot = follow_robot(task)
      >>> mode = robot.update(robot.start(robot.init(None)), 4, 0, 0)   # the human turned cw
      >>> task.modes[int(mode)], int(robot.act(mode, 4, None))
      ('goal1', 0)
    """
    start_mode = jnp.asarray(task.preferred_mode if initial_mode is None else task.mode_index(initial_mode), jnp.int32)
    return RobotPolicy(
        init=Partial(_mode, start_mode),
        start=Partial(_mode, start_mode),
        act=Partial(_act_by_mode, jnp.asarray(task.robot_mode_action)),
        update=Partial(_follow, jnp.asarray(task.human_action_mode)),
    )


def _act_at_random(log_valid, state, x, key):
    return jax.random.categorical(key, log_valid[x]).astype(jnp.int32)


def random_robot(task) -> RobotPolicy:
    """The Chance robot: uniform over its valid actions in each state (every action when the
    task has no validity table for the robot).

    Example:
      >>> import jax
      >>> from coadapt.tasks import get_task
      >>> task = get_task("recipe")
      >>> robot = random_robot(task)
      >>> a = robot.act(robot.init(None), task.num_states - 1, jax.random.PRNGKey(0))   # the goal: only wait
      >>> task.robot_actions[int(a)]
      'wait'
    """
    if task.objects is not None:
        valid = np.asarray(task.objects.robot_valid, bool)
    else:
        valid = np.ones((task.num_states, len(task.robot_actions)), bool)
    log_valid = jnp.asarray(np.where(valid, 0.0, -np.inf), jnp.float32)
    return RobotPolicy(init=Partial(_zero), start=Partial(_same), act=Partial(_act_at_random, log_valid), update=Partial(_same))
