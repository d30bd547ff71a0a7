"""Which fieldbus and which device drive each joint: a robot's actuator file.

A robot ships ``NAME.actuators.yaml`` next to ``NAME.urdf`` (CoCoA: ``robot/cocoa.actuators.yaml``)::

    joints:
      left_elbow:     {bus: ethercat, device: epos3, plant: bowden}
      left_gripper:   {bus: dynamixel, device: ax18a, plant: servo, id: 3}

``bus`` names a bus adapter of :data:`cocoa_db.control.buses.ADAPTERS`: ``ethercat`` (a CiA
402 drive on the EtherCAT line, in the robot's joint order) or ``dynamixel`` (a Protocol 1.0
servo, ``id`` its bus id); ``device`` one of that adapter's ``DEVICES``; ``plant`` the
mechanics behind it, one of its ``PLANTS``
(:func:`cocoa_db.control.joint_plant.default_plant_config`). A robot without a file gets the
rule of :meth:`RobotModel.joint_kind` (by SRDF group) through :func:`actuators_of`. Adding a
fieldbus device is one adapter class in :mod:`cocoa_db.control.buses` (registered in
``ADAPTERS``) and one entry per joint here.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Mapping

import yaml

from cocoa_db.control.buses import ADAPTERS
from cocoa_db.errors import InvalidInput

BUSES = {bus: cls.DEVICES for bus, cls in ADAPTERS.items()}  #: bus -> device models
PLANTS = {bus: cls.PLANTS for bus, cls in ADAPTERS.items()}  #: bus -> mechanics behind its devices


@dataclass(frozen=True)
class Actuator:
    """One joint's drive."""

    #: joint name
    joint: str
    #: "ethercat" or "dynamixel"
    bus: str
    #: device model: "epos3" (EtherCAT) or "ax18a" (Dynamixel)
    device: str
    #: the mechanics behind it: "bowden", "torso", "wheel_steer", "wheel_drive", "other", "servo"
    plant: str
    #: Dynamixel bus id (1-253); 0 for EtherCAT, where the position on the line is the order
    bus_id: int = 0


@dataclass(frozen=True)
class Actuators:
    """The actuator file of a robot: ``by_joint`` maps a joint name to its :class:`Actuator`,
    in the file's order; ``source`` is the file (None when derived from the SRDF groups)."""

    by_joint: Mapping[str, Actuator]
    source: str | None = None

    def kind(self, joint: str) -> str:
        """The controller's joint kind: the plant name."""
        try:
            return self.by_joint[joint].plant
        except KeyError:
            raise InvalidInput(f"joint {joint!r} has no actuator in {self.source or 'the robot model'}; "
                               f"joints with actuators are {list(self.by_joint)}") from None

    def on(self, bus: str) -> list[Actuator]:
        """The actuators on ``bus``, in the file's order."""
        return [a for a in self.by_joint.values() if a.bus == bus]


def _actuator(name: str, entry, path: str) -> Actuator:
    if not isinstance(entry, dict):
        raise InvalidInput(f"{path}: joints.{name} must be a mapping with bus, device, plant; got {entry!r}")
    bus = entry.get("bus")
    if bus not in BUSES:
        raise InvalidInput(f"{path}: joints.{name}.bus must be one of {sorted(BUSES)}, got {bus!r}")
    device = entry.get("device", BUSES[bus][0])
    if device not in BUSES[bus]:
        raise InvalidInput(f"{path}: joints.{name}.device must be one of {BUSES[bus]} on {bus}, got {device!r}")
    plant = entry.get("plant", PLANTS[bus][0])
    if plant not in PLANTS[bus]:
        raise InvalidInput(f"{path}: joints.{name}.plant must be one of {PLANTS[bus]} on {bus}, got {plant!r}")
    bus_id = entry.get("id", 0)
    if bus == "dynamixel" and (not isinstance(bus_id, int) or not 1 <= bus_id <= 253):
        raise InvalidInput(f"{path}: joints.{name}.id must be a Dynamixel id in 1..253, got {bus_id!r}")
    unknown = set(entry) - {"bus", "device", "plant", "id"}
    if unknown:
        raise InvalidInput(f"{path}: joints.{name} has unknown keys {sorted(unknown)}; allowed: bus, device, plant, id")
    return Actuator(name, bus, device, plant, int(bus_id))


def load_actuators(path: str | Path, joint_names=None) -> Actuators:
    """Read an actuator file; with ``joint_names`` (the robot's actuated joints), check that it
    names each of them exactly."""
    path = str(path)
    try:
        with open(path) as f:
            doc = yaml.safe_load(f)
    except FileNotFoundError:
        raise InvalidInput(f"actuator file {path!r} does not exist") from None
    except yaml.YAMLError as exc:
        raise InvalidInput(f"actuator file {path!r} is not valid YAML: {exc}") from None
    if not isinstance(doc, dict) or not isinstance(doc.get("joints"), dict):
        raise InvalidInput(f"actuator file {path!r} must hold a 'joints' mapping of joint name -> actuator")
    acts = {name: _actuator(name, entry, path) for name, entry in doc["joints"].items()}
    ids = [a.bus_id for a in acts.values() if a.bus == "dynamixel"]
    if len(set(ids)) != len(ids):
        raise InvalidInput(f"{path}: Dynamixel ids must be distinct, got {ids}")
    if joint_names is not None:
        missing = [n for n in joint_names if n not in acts]
        extra = [n for n in acts if n not in set(joint_names)]
        if missing or extra:
            raise InvalidInput(f"{path} does not match the robot's actuated joints: missing {missing}, not in the robot {extra}")
    return Actuators(acts, path)


def actuator_file(robot) -> Path | None:
    """``NAME.actuators.yaml`` next to the robot's ``NAME.urdf``, if there is one."""
    urdf = getattr(robot, "urdf_path", None)
    if not urdf:
        return None
    p = Path(str(urdf))
    candidate = p.with_name(p.name.rsplit(".", 1)[0] + ".actuators.yaml")
    return candidate if candidate.is_file() else None


def actuators_of(robot) -> Actuators:
    """The robot's actuators: its actuator file, or the SRDF-group rule (``robot.joint_kind``)."""
    names = list(robot.active_joint_names)
    path = actuator_file(robot)
    if path is not None:
        return load_actuators(path, names)
    acts, next_id = {}, 1
    for n in names:
        kind = robot.joint_kind(n)
        if kind == "servo":
            acts[n] = Actuator(n, "dynamixel", "ax18a", "servo", next_id)
            next_id += 1
        else:
            acts[n] = Actuator(n, "ethercat", "epos3", kind)
    return Actuators(acts, None)


__all__ = ["Actuator", "Actuators", "load_actuators", "actuator_file", "actuators_of", "BUSES", "PLANTS"]
