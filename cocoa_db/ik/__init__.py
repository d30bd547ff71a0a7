"""Inverse kinematics for any manipulator of a loaded robot.

``make_solver(manipulator, kind="auto")`` gives the closed-form all-solutions solver of
:mod:`cocoa_db.ik.analytic` where :mod:`cocoa_db.ik.structure` finds an S-R-S structure in
the model (intersecting shoulder axes, an elbow, a spherical wrist), and the batched
damped-least-squares solver of :mod:`cocoa_db.ik.numeric` otherwise. Both return an
:class:`IKResult`::

    arm = load_robot().manipulator("left_arm")
    ik = arm.ik()                      # analytic here; arm.ik(kind="numeric") forces numeric
    res = ik.solve(Ts_base_tool)       # (N, 4, 4) -> res.q (N, S, 7), res.valid (N, S)
"""

from __future__ import annotations

from cocoa_db.errors import InvalidInput, RobotModelError
from cocoa_db.ik.analytic import AnalyticConfig, AnalyticIK
from cocoa_db.ik.numeric import NumericConfig, NumericIK
from cocoa_db.ik.result import IK_TYPES, IKResult
from cocoa_db.ik.structure import ArmStructure, analyse_structure
from cocoa_db.validate import check_choice

KINDS = ("auto", "analytic", "numeric")

__all__ = [
    "make_solver", "IKResult", "AnalyticIK", "AnalyticConfig", "NumericIK", "NumericConfig",
    "ArmStructure", "analyse_structure", "IK_TYPES", "KINDS",
]


def _split(options: dict, cls) -> dict:
    fields = set(cls.__dataclass_fields__)
    unknown = set(options) - fields
    if unknown:
        raise InvalidInput(f"options {sorted(unknown)} are not options of {cls.__name__}; allowed: {sorted(fields)}")
    return options


def make_solver(manipulator, kind: str = "auto", **options):
    """An IK solver for ``manipulator``.

    ``kind``: ``"analytic"`` (raises :class:`RobotModelError` saying why when the structure does
    not allow it), ``"numeric"``, or ``"auto"`` (analytic where possible, else numeric).
    ``options`` are fields of :class:`AnalyticConfig` or :class:`NumericConfig`
    (e.g. ``free_index=0, free_inc=0.1, ik_type="Transform6D"``); with ``"auto"`` the
    options that the chosen solver does not know are dropped only if the other one knows them.
    """
    check_choice("kind", kind, KINDS)
    if kind == "numeric":
        return NumericIK(manipulator, NumericConfig(**_split(options, NumericConfig)))
    if kind == "analytic":
        return AnalyticIK(manipulator, AnalyticConfig(**_split(options, AnalyticConfig)))
    both = set(AnalyticConfig.__dataclass_fields__) | set(NumericConfig.__dataclass_fields__)
    unknown = set(options) - both
    if unknown:
        raise InvalidInput(f"options {sorted(unknown)} are not IK options; allowed: {sorted(both)}")
    a_opts = {k: v for k, v in options.items() if k in AnalyticConfig.__dataclass_fields__}
    try:
        return AnalyticIK(manipulator, AnalyticConfig(**a_opts))
    except RobotModelError:
        n_opts = {k: v for k, v in options.items() if k in NumericConfig.__dataclass_fields__}
        return NumericIK(manipulator, NumericConfig(**n_opts))
