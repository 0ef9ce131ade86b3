"""The Cross-training robot (Nikolaidis & Shah, HRI 2013): it acts by the optimal policy of its mental model.

The model and its policy are `coadapt.models.mental_model`'s (`from_demonstrations` or
the forward and rotation updates, then `solve`). For a **simultaneous** task (table
carrying) the decision states are the world states, and the robot is a
`coadapt.tasks.RobotPolicy` for `coadapt.tasks.simulate`: ``act(state, x, key) = policy[x]``,
the task's `coadapt.tasks.state_table_robot` (as the Fixed robot), whose policy is a pytree
leaf, so a new policy does not recompile the simulator. A **human-first** task
(place-and-drill) does not fit that simulator; play the policy there with
`coadapt.robots.decision_rollout.rollout_decisions`.
"""

from __future__ import annotations

import numpy as np

from coadapt.errors import InputError
from coadapt.tasks.robots import state_table_robot
from coadapt.tasks.simulate import RobotPolicy


def cross_training_robot(model_policy, decisions, task) -> RobotPolicy:
    """The Cross-training robot for a simultaneous task: ``policy[x]`` in world state ``x``.

    Args:
      model_policy: int ``[Z]`` the policy `coadapt.models.mental_model.solve` gives.
      decisions: the task's `coadapt.tasks.Decisions` (``Z = X``).
      task: the `coadapt.tasks.Task`.

    Returns:
      A `coadapt.tasks.RobotPolicy` (stateless: its policy is fixed while it plays).

    Raises:
      InputError: a human-first task (use `rollout_decisions`), or a policy of the wrong shape.

    Example:
      >>> import jax
      >>> from coadapt.logs import sessions_from_arrays
      >>> from coadapt.models import bam
      >>> from coadapt.models.mental_model import from_demonstrations, solve
      >>> from coadapt.tasks import decisions, simulate, table_carrying
      >>> task = table_carrying()
      >>> d = decisions(task)
      >>> shown = sessions_from_arrays([[4, 5, 6, 7, 8, 9]], [[0] * 6], [[0] * 6], [[True] * 6], [0], task)  # cw
      >>> _, policy = solve(from_demonstrations(d, shown, initial_reward="task"), d)
      >>> robot = cross_training_robot(policy, d, task)
      >>> people = bam.Params.create(alpha=[1.0], eps=0.0, preferred_mode=task.preferred_mode)
      >>> _, out = simulate(task, robot, bam.human_policy(task), people, jax.random.PRNGKey(0))
      >>> out.final_state.tolist()   # the adaptive person follows it to Goal 1
      [[10]]
    """
    if task.human_first or decisions.human_first:
        raise InputError(f"cross_training_robot: task {task.name} is human-first (the robot acts after the human in "
                         f"each step); play its policy with coadapt.robots.decision_rollout.rollout_decisions")
    if decisions.num_states != task.num_states or np.shape(decisions.robot_valid)[1] != len(task.robot_actions):
        raise InputError(f"cross_training_robot: the decisions ({decisions.num_states} states) are not those of task "
                         f"{task.name} ({task.num_states} states)")
    policy = np.asarray(model_policy)
    num_r = len(task.robot_actions)
    if policy.shape != (task.num_states,) or policy.dtype.kind not in "iu" or (policy < 0).any() or (policy >= num_r).any():
        raise InputError(f"cross_training_robot: model_policy must be int robot actions in [0, {num_r}) of shape "
                         f"[{task.num_states}], got {policy.dtype} of shape {list(policy.shape)}")
    return state_table_robot(policy)
