"""The robot description (URDF, SRDF) and its loader.

>>> from cocoa_db.robot import load_robot
>>> robot = load_robot()                 # the built-in CoCoA
>>> arm = robot.manipulator("left_arm")
>>> Ts_base_tool = arm.fk(qs)            # (N, 7) -> (N, 4, 4)
"""

from cocoa_db.robot.loader import (  # noqa: F401
    DEFAULT_SRDF,
    DEFAULT_URDF,
    ROBOT_DIR,
    Chain,
    EndEffector,
    Manipulator,
    RobotModel,
    load_robot,
)

__all__ = ["load_robot", "RobotModel", "Manipulator", "Chain", "EndEffector", "DEFAULT_URDF", "DEFAULT_SRDF", "ROBOT_DIR"]
