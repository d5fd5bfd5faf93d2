"""Robot descriptions, apart from the tasks that use them (as mjlab's asset_zoo): one module a robot, each with a
`HumanoidRobot` (sts_gym/robots/robot.py) that a task config copies into its `asset` and `control` sections."""

from sts_gym.robots.robot import HumanoidRobot, MirrorPair

__all__ = ["HumanoidRobot", "MirrorPair"]
