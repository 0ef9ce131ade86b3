"""Robots the studies compare: Fixed, Follow, and (from `coadapt.planning`) the MOMDP robot."""

from coadapt.robots.simple import fixed_robot, follow_robot

__all__ = ["fixed_robot", "follow_robot"]
