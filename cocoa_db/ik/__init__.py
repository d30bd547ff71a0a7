"""Inverse kinematics for any manipulator of a loaded robot.

``make_solver(manipulator, kind="auto")`` gives the closed-form all-solutions solver of
:mod:`cocoa_db.ik.analytic` where :mod:`cocoa_db.ik.structure` finds an S-R-S structure in
the model (intersecting shoulder axes, an elbow, a spherical wrist), else the subproblem-
decomposition solver of :mod:`cocoa_db.ik.decompose` where the chain is one of its 6R
families (three parallel axes as on a UR, a spherical wrist or shoulder with any shoulder;
7 joints with a free joint at either end, as the Panda's joint 7), and the batched
damped-least-squares solver of :mod:`cocoa_db.ik.numeric` otherwise. All return an
:class:`IKResult`::

    arm = load_robot().manipulator("left_arm")
    ik = arm.ik()                      # analytic here; arm.ik(kind="numeric") forces numeric
    res = ik.solve(Ts_base_tool)       # (N, 4, 4) -> res.q (N, S, 7), res.valid (N, S)
"""

from __future__ import annotations

from cocoa_db.errors import InvalidInput, RobotModelError
from cocoa_db.ik.analytic import AnalyticConfig, AnalyticIK
from cocoa_db.ik.decompose import DecompositionConfig, DecompositionIK
from cocoa_db.ik.numeric import NumericConfig, NumericIK
from cocoa_db.ik.result import IK_TYPES, IKResult
from cocoa_db.ik.structure import ArmStructure, Family, analyse_structure, choose_free_joint, classify_6r
from cocoa_db.validate import check_choice

KINDS = ("auto", "analytic", "numeric")


def solve_on_grid(solver, Ts_base_tool) -> IKResult:
    """``solver.solve`` on its free-joint grid only, without the off-grid search of
    :mod:`~cocoa_db.ik.free_search` (the numeric solver has none). For screens over many
    candidate poses, most of them infeasible, that keep the first one that verifies: the
    search costs 3-6 ms per infeasible pose. ``Ts_base_tool (N, 4, 4)``."""
    if solver.kind == "analytic":
        return solver.solve(Ts_base_tool, free_values=solver.free_grid())
    return solver.solve(Ts_base_tool)

__all__ = [
    "make_solver", "IKResult", "AnalyticIK", "AnalyticConfig", "DecompositionIK", "DecompositionConfig",
    "NumericIK", "NumericConfig", "ArmStructure", "Family", "analyse_structure", "choose_free_joint",
    "classify_6r", "IK_TYPES", "KINDS", "solve_on_grid",
]


def _split(options: dict, cls) -> dict:
    fields = set(cls.__dataclass_fields__)
    unknown = set(options) - fields
    if unknown:
        raise InvalidInput(f"options {sorted(unknown)} are not options of {cls.__name__}; allowed: {sorted(fields)}")
    return options


def _options(options: dict, cls) -> dict:
    return {k: v for k, v in options.items() if k in cls.__dataclass_fields__}


def _analytic(manipulator, options: dict, strict: bool):
    """S-R-S solver, else subproblem decomposition; RobotModelError with both reasons if neither."""
    try:
        return AnalyticIK(manipulator, AnalyticConfig(**_options(options, AnalyticConfig)))
    except RobotModelError as exc:
        first = str(exc)
    if options.get("ik_type", "Transform6D") != "Transform6D":
        raise RobotModelError(f"{first}; subproblem decomposition solves Transform6D only")
    if strict:
        unknown = set(options) - set(DecompositionConfig.__dataclass_fields__)
        if unknown:
            raise RobotModelError(f"{first}; options {sorted(unknown)} are not options of DecompositionIK")
    try:
        return DecompositionIK(manipulator, DecompositionConfig(**_options(options, DecompositionConfig)))
    except RobotModelError as exc:
        raise RobotModelError(f"{first}; {exc}") from None


def make_solver(manipulator, kind: str = "auto", **options):
    """An IK solver for ``manipulator``.

    ``kind``: ``"analytic"`` (the S-R-S solver, else subproblem decomposition; raises
    :class:`RobotModelError` saying why when neither applies), ``"numeric"``, or ``"auto"``
    (analytic where possible, else numeric). ``options`` are fields of :class:`AnalyticConfig`,
    :class:`DecompositionConfig` or :class:`NumericConfig` (e.g. ``free_index=0,
    free_inc=0.1, ik_type="Transform6D"``); each solver takes the ones it knows.
    """
    check_choice("kind", kind, KINDS)
    if kind == "numeric":
        return NumericIK(manipulator, NumericConfig(**_split(options, NumericConfig)))
    if kind == "analytic":
        known = set(AnalyticConfig.__dataclass_fields__) | set(DecompositionConfig.__dataclass_fields__)
        if set(options) - known:
            raise InvalidInput(f"options {sorted(set(options) - known)} are not options of the analytic solvers; "
                               f"allowed: {sorted(known)}")
        return _analytic(manipulator, options, strict=False)
    both = (set(AnalyticConfig.__dataclass_fields__) | set(DecompositionConfig.__dataclass_fields__)
            | set(NumericConfig.__dataclass_fields__))
    unknown = set(options) - both
    if unknown:
        raise InvalidInput(f"options {sorted(unknown)} are not IK options; allowed: {sorted(both)}")
    try:
        return _analytic(manipulator, options, strict=True)
    except RobotModelError:
        return NumericIK(manipulator, NumericConfig(**_options(options, NumericConfig)))
