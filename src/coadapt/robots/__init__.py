"""Robots the studies compare: Fixed, Follow, the Mutual-adaptation (MOMDP) robot, the Cross-training robot, Sarsa(lambda).

Fixed and Follow need no model of the person and live in `coadapt.tasks.robots`
(so that lower levels can simulate with them); they are re-exported here. The
Cross-training robot plays the policy of `coadapt.models.mental_model`; on human-first
tasks it plays over decision states with `rollout_decisions`.
"""

from coadapt.robots.cross_training import cross_training_robot
from coadapt.robots.decision_rollout import decision_robot, decision_values, replaying_user, rollout_decisions
from coadapt.robots.mutual import belief_robot, mutual_robot
from coadapt.robots.reward_assignment import SarsaParams, SarsaState, Teacher, play_episodes, sarsa_lambda
from coadapt.tasks.robots import fixed_robot, follow_robot, random_robot

__all__ = ["belief_robot", "cross_training_robot", "decision_robot", "decision_values", "fixed_robot", "follow_robot", "mutual_robot", "random_robot",
           "replaying_user", "rollout_decisions", "SarsaParams", "SarsaState", "Teacher", "play_episodes", "sarsa_lambda"]
from coadapt.robots.q_learning import (QLearningResult, QTask, distributed_q_learning, distributed_q_update,  # noqa: E402
                                       eps_greedy_probs, greedy_robot_actions, q_learning_robot, q_task)

__all__ += ["QLearningResult", "QTask", "distributed_q_learning", "distributed_q_update", "eps_greedy_probs",
            "greedy_robot_actions", "q_learning_robot", "q_task"]
