"""Robots the studies compare: Fixed, Follow, and the Mutual-adaptation (MOMDP) robot."""

from coadapt.robots.mutual import mutual_robot
from coadapt.robots.simple import fixed_robot, follow_robot

__all__ = ["fixed_robot", "follow_robot", "mutual_robot"]
