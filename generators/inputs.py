"""What every generator's ``build`` resolves first: the robot and the manipulator it builds for,
and the store file ``out`` names (a folder, or the ``.h5`` itself)."""

from __future__ import annotations

from pathlib import Path

from cocoa_db.errors import InvalidInput


def build_robot(manipulator: str, robot=None, urdf=None, srdf=None) -> tuple:
    """``(robot, urdf, srdf)``: ``robot`` as given or loaded from ``urdf``/``srdf`` (default: the
    built-in CoCoA), with the files a given robot was loaded from (what workers load); raises
    InvalidInput when it has no manipulator ``manipulator``."""
    from cocoa_db.robot import load_robot

    if robot is None:
        robot = load_robot(urdf, srdf)
    elif urdf is None:
        urdf, srdf = getattr(robot, "urdf_path", None), getattr(robot, "srdf_path", None)
    if manipulator not in robot.manipulator_names:
        raise InvalidInput(f"manipulator must be one of {list(robot.manipulator_names)}, got {manipulator!r}")
    return robot, urdf, srdf


def store_file(out, default_name) -> Path:
    """The store ``out`` names: ``out`` itself when it is an ``.h5`` file path, else
    ``default_name(out)`` (the store module's ``path`` in that folder); its folder is made."""
    out = Path(out)
    store_path = default_name(out) if out.is_dir() or out.suffix != ".h5" else out
    store_path.parent.mkdir(parents=True, exist_ok=True)
    return store_path


__all__ = ["build_robot", "store_file"]
