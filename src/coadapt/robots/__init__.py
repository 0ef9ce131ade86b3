"""Robots the studies compare: Fixed, Follow, and the Mutual-adaptation (MOMDP) robot.

Fixed and Follow need no model of the person and live in `coadapt.tasks.robots`
(so that lower levels can simulate with them); they are re-exported here.
"""

from coadapt.robots.mutual import mutual_robot
from coadapt.tasks.robots import fixed_robot, follow_robot

__all__ = ["fixed_robot", "follow_robot", "mutual_robot"]
