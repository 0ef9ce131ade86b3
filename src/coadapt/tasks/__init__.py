"""Collaborative tasks: labels, dynamics, rewards and the modes people follow."""

from coadapt.tasks.base import Task, get_task, register_task, task_names
from coadapt.tasks.carrying import table_carrying

__all__ = ["Task", "get_task", "register_task", "task_names", "table_carrying"]
from coadapt.tasks.simulate import HumanPolicy, RobotPolicy, Rollout, rollout, simulate, task_arrays

__all__ += ["HumanPolicy", "RobotPolicy", "Rollout", "rollout", "simulate", "task_arrays"]
from coadapt.tasks.robots import fixed_robot, follow_robot, random_robot, state_table_robot

__all__ += ["fixed_robot", "follow_robot", "random_robot", "state_table_robot"]
from coadapt.tasks.drill import Demonstrations, expert_rewards, joint_sequence, place_and_drill, simulate_demonstrations

__all__ += ["Demonstrations", "expert_rewards", "joint_sequence", "place_and_drill", "simulate_demonstrations"]
from coadapt.tasks.decisions import Decisions, decision_steps, decisions

__all__ += ["Decisions", "decision_steps", "decisions"]
from coadapt.tasks import overcooked  # noqa: E402,F401 - registers the overcooked-<layout> tasks
from coadapt.tasks.objects import (Action, Agent, HoldLimit, Item, ObjectTables, ObjectTask, Rewards, compile_task,
                                   object_tables)

__all__ += ["Action", "Agent", "HoldLimit", "Item", "ObjectTables", "ObjectTask", "Rewards", "compile_task", "object_tables"]
from coadapt.tasks.activities import environments, recipe, recipe_objects, table_setting, table_setting_objects  # registers recipe, table-setting

__all__ += ["environments", "recipe", "recipe_objects", "table_setting", "table_setting_objects"]
