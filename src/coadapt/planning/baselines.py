"""Baseline robots as MOMDP policies, for evaluation beside the solved policy.

* QMDP (`coadapt.planning.policy.qmdp_policy`): acts as if y became known after one step.
* Fixed: always the action of one mode (by default Goal 1), ignoring the person.
* Follow: the robot action of the human's mode in the last step (the preferred mode at
  the start), as `coadapt.robots.follow_robot` does.

The Fixed and Follow actions are functions of the observed state ``x = (world, history)``
of a `bam_momdp`, read from its `bam_states`.
"""

from __future__ import annotations

import numpy as np

from coadapt.planning.policy import Policy, fixed_policy


def fixed_actions(task, states, mode: str = "goal1") -> np.ndarray:
    """int32 ``[X]``: the Fixed robot's action in each observed state."""
    return np.asarray(task.robot_mode_action)[task.mode_index(mode), np.asarray(states.world)].astype(np.int32)


def follow_actions(task, states) -> np.ndarray:
    """int32 ``[X]``: the Follow robot's action (the human's last mode; the preferred one at first)."""
    last = np.asarray(states.human_modes)[:, -1]
    mode = np.where(last >= 0, last, task.preferred_mode)
    return np.asarray(task.robot_mode_action)[mode, np.asarray(states.world)].astype(np.int32)


def bam_baselines(task, momdp, states) -> dict[str, Policy]:
    """``{"qmdp", "fixed", "follow"}`` policies on a `bam_momdp` (``states = bam_states(task, k)``)."""
    from coadapt.planning.policy import qmdp_policy

    return {
        "qmdp": qmdp_policy(momdp),
        "fixed": fixed_policy(momdp, fixed_actions(task, states)),
        "follow": fixed_policy(momdp, follow_actions(task, states)),
    }
