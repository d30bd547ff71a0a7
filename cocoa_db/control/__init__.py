"""Joint control: the controller that hands joint trajectories to the fieldbuses, and the
mechanics of the EtherCAT-driven joints.

- :mod:`~cocoa_db.control.controller`: :class:`Controller`, :class:`ControllerConfig`,
  :class:`JointTrajectory`, :class:`ExecutionLog`, reference inputs for the control test.
- :mod:`~cocoa_db.control.joint_plant`: motor, gearhead, Bowden cable (stiffness, backlash,
  friction), encoders; the PID tuning rule.
- :mod:`~cocoa_db.control.actuators`: the robot's actuator file (which bus and device drive
  each joint, e.g. ``robot/cocoa.actuators.yaml``).

Base kinematics, PVFC and HIC live in their own modules (``wheels``, ``pvfc``,
``hic``, ``base_drive``) and are imported from there.
"""

from cocoa_db.control.actuators import Actuator, Actuators, actuators_of, load_actuators
from cocoa_db.control.controller import (
    Controller,
    ControllerConfig,
    ExecutionLog,
    JointSpec,
    JointTrajectory,
    ethercat_drives,
    joint_specs_from_robot,
)
from cocoa_db.control.joint_plant import JointPlant, JointPlantConfig, PidGains, default_plant_config, tune_gains

__all__ = [
    "Actuator",
    "Actuators",
    "actuators_of",
    "load_actuators",
    "ethercat_drives",
    "Controller",
    "ControllerConfig",
    "ExecutionLog",
    "JointSpec",
    "JointTrajectory",
    "joint_specs_from_robot",
    "JointPlant",
    "JointPlantConfig",
    "PidGains",
    "default_plant_config",
    "tune_gains",
]
