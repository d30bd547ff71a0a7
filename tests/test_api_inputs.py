"""The public API refuses wrong inputs with InvalidInput (issue 18 item 5): ``import *`` of every
module with ``__all__`` works, and the numeric arguments of the main API functions give
:class:`~cocoa_db.errors.InvalidInput`, not numpy's TypeError/ValueError, for complex numbers,
NaN, strings and wrong shapes."""

from __future__ import annotations

import importlib
import pkgutil

import numpy as np
import pytest

from cocoa_db.errors import InvalidInput, MissingDependency


def _modules() -> list:
    import cocoa_db
    import cocoa_db.generators
    import cocoa_db.query
    import cocoa_db.robot

    names = set()
    for pkg in (cocoa_db, cocoa_db.query, cocoa_db.generators, cocoa_db.robot):
        names.add(pkg.__name__)
        names.update(m.name for m in pkgutil.walk_packages(pkg.__path__, pkg.__name__ + ".")
                     if not m.name.startswith("cocoa_db.cli"))
    return sorted(names)


MODULES = _modules()


def test_the_walk_finds_the_packages():
    assert {"cocoa_db.spatial", "cocoa_db.query.reachability", "cocoa_db.generators.grasp",
            "cocoa_db.robot.loader", "cocoa_db.control.controller", "cocoa_db.stores.hdf5"} <= set(MODULES)


@pytest.mark.parametrize("name", MODULES)
def test_import_star(name):
    try:
        mod = importlib.import_module(name)
    except MissingDependency as exc:
        pytest.skip(f"{name} needs an optional dependency: {exc}")
    if not hasattr(mod, "__all__"):
        return
    missing = [n for n in mod.__all__ if not hasattr(mod, n)]
    assert not missing, f"{name}.__all__ names what the module does not have: {missing}"
    exec(f"from {name} import *", {})      # noqa: S102 - the statement under test


# ----------------------------------------------------------------------------------------
# wrong types and shapes for the numeric arguments of the main API functions
# ----------------------------------------------------------------------------------------
def _bad_values(valid) -> dict:
    """complex / NaN / string / wrong-shape versions of a valid numeric argument."""
    arr = np.asarray(valid, dtype=float)
    if arr.ndim == 0:
        return {"complex": complex(float(arr), 1.0), "nan": float("nan"), "str": "x", "shape": np.zeros(3)}
    nan = arr.copy()
    nan.flat[0] = np.nan
    shape = arr[:-1] if arr.ndim == 1 else arr.reshape(-1)    # one entry short, or flattened
    return {"complex": arr + 1j, "nan": nan, "str": "x", "shape": shape}


def _wheel_geometry():
    from cocoa_db.control.wheels import WheelBaseGeometry

    return WheelBaseGeometry()


def _spec():
    from cocoa_db.control.controller import JointSpec

    return JointSpec("j", "other", -1.0, 1.0, 1.0, 1.0)


def _reference_input(kind, spec, q0, duration):
    from cocoa_db.control.controller import reference_input

    return reference_input(kind, spec, q0=q0, duration=duration)


def _T():
    return np.eye(4)


#: id -> (module, function, builder of the valid positional args, indices to corrupt); module None:
#: a wrapper here (for keyword-only arguments)
CASES = {
    "tangent_bases": ("cocoa_db.grasp_quality", "tangent_bases", lambda: [np.array([[0.0, 0, 1], [1, 0, 0]])], (0,)),
    "friction_cone_edges": ("cocoa_db.grasp_quality", "friction_cone_edges",
                            lambda: [np.array([[0.0, 0, 1], [1, 0, 0]]), 0.5], (0, 1)),
    "grasp_quality": ("cocoa_db.grasp_quality", "grasp_quality",
                      lambda: [np.array([[0.0, 0, 0.01], [0, 0, -0.01]]), np.array([[0.0, 0, -1], [0, 0, 1]]), 0.5,
                               np.zeros(3), 0.05], (0, 1, 2, 3, 4)),
    "wrench_force_closure": ("cocoa_db.grasp_quality", "wrench_force_closure", lambda: [np.eye(6)], (0,)),
    "body_twists_from_world": ("cocoa_db.control.wheels", "body_twists_from_world",
                               lambda: [np.zeros(4), np.zeros((4, 3))], (0, 1)),
    "integrate_odometry": ("cocoa_db.control.wheels", "integrate_odometry",
                           lambda: [np.zeros(3), np.zeros((4, 3)), 0.01], (0, 1, 2)),
    "steering_flips": ("cocoa_db.control.wheels", "steering_flips", lambda: [np.zeros((5, 4))], (0,)),
    "module_velocities": ("cocoa_db.control.wheels", "module_velocities", lambda: [_wheel_geometry(), np.zeros((3, 3))], (1,)),
    "hic_closed_form": ("cocoa_db.control.hic", "hic_closed_form", lambda: [10.0, 4.0, 5000.0, 1.0], (0, 1, 2, 3)),
    "hic_numeric": ("cocoa_db.control.hic", "hic_numeric", lambda: [np.linspace(0, 0.1, 50), np.ones(50)], (0, 1)),
    "max_tool_speed": ("cocoa_db.control.hic", "max_tool_speed", lambda: [100.0, 10.0], (0, 1)),
    "simulate_impact": ("cocoa_db.control.hic", "simulate_impact", lambda: [10.0], (0,)),
    "reference_input": (None, "_reference_input", lambda: ["step", _spec(), 0.0, 2.0], (2, 3)),
    "uniform_candidates": ("cocoa_db.query.base_poses", "uniform_candidates",
                           lambda: [_T(), np.random.default_rng(0), 5], (0, 2)),
    "spread": ("cocoa_db.query.base_poses", "spread", lambda: [np.zeros((4, 3)), 2, 0.1, 0.1], (0, 1, 2, 3)),
    "rpy_transform": ("cocoa_db.scene", "rpy_transform", lambda: [np.zeros(3), np.zeros(3)], (0, 1)),
    "approach_rotation": ("cocoa_db.gripper", "approach_rotation", lambda: [np.array([0.0, 0, 1]), 0.0], (0, 1)),
    "rotation_between": ("cocoa_db.gripper", "rotation_between", lambda: [np.array([0.0, 0, 1]), np.array([1.0, 0, 0])],
                         (0, 1)),
    "plan_base_trajectory": ("cocoa_db.control.base_drive", "plan_base_trajectory",
                             lambda: [np.array([[0.0, 0, 0], [1.0, 0, 0]])], (0,)),
    "odometry_report": ("cocoa_db.control.base_drive", "odometry_report",
                        lambda: [np.zeros((5, 3)), np.zeros((5, 3))], (0, 1)),
    "check_array": ("cocoa_db.validate", "check_array", lambda: ["x", np.zeros(3), (3,)], (1,)),
    "check_number": ("cocoa_db.validate", "check_number", lambda: ["x", 1.0], (1,)),
    "check_int": ("cocoa_db.validate", "check_int", lambda: ["x", 1], (1,)),
}

#: cases that fail today in modules this change does not own (grasp_quality, gripper, scene,
#: query/base_poses): (case, argument index, kind) -> what happens instead; strict, so a fix
#: turns one into an XPASS, to be removed from here
KNOWN = {
}


def _params():
    out = []
    for case, (_, _, _, indices) in sorted(CASES.items()):
        for i in indices:
            for kind in ("complex", "nan", "str", "shape"):
                reason = KNOWN.get((case, i, kind))
                marks = [pytest.mark.xfail(strict=True, reason=reason)] if reason else []
                out.append(pytest.param(case, i, kind, id=f"{case}-arg{i}-{kind}", marks=marks))
    return out


@pytest.mark.parametrize("case,index,kind", _params())
def test_wrong_input_gives_invalid_input(case, index, kind):
    module, name, build, _ = CASES[case]
    fn = globals()[name] if module is None else getattr(importlib.import_module(module), name)
    args = build()
    fn(*args)                                # the valid call works, so the refusal below is the argument's
    args[index] = _bad_values(args[index])[kind]
    with pytest.raises(InvalidInput):
        try:
            fn(*args)
        except InvalidInput:
            raise
        except Exception as exc:             # noqa: BLE001 - report what it raised instead
            pytest.fail(f"{module}.{name} arg {index} = {kind}: {type(exc).__name__}: {exc}")


def test_arm_and_robot_methods_refuse_wrong_inputs(left_arm, robot):
    for bad in _bad_values(np.zeros((2, left_arm.dof))).values():
        with pytest.raises(InvalidInput):
            left_arm.fk(bad)
    for bad in _bad_values(np.zeros(robot.nv)).values():
        with pytest.raises(InvalidInput):
            robot.frame_poses(bad, [left_arm.tool_frame])
    for bad in (1j, float("nan"), 3, np.zeros(3)):
        with pytest.raises(InvalidInput, match="urdf"):
            from cocoa_db.robot import load_robot

            load_robot(bad)
