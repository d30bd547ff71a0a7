"""cocoa_db.query: run-time grasp, base-placement, navigation and arm-motion queries.

The facade :class:`Planner` (``query/planner.py``) holds the robot, the scene and the
databases; see ``docs/queries.md``. The modules: :mod:`.grasps`, :mod:`.base_poses`,
:mod:`.navigation`, :mod:`.arm_motion`, and :mod:`.reachability` (the reachability and
inverse reachability maps).
"""

from cocoa_db.query.arm_motion import ArmCollisionModel, ArmMotionConfig, ArmPlan, plan_arm_motion
from cocoa_db.query.base_poses import BasePlacement, BasePlacementResult, BasePoseConfig, uniform_candidates
from cocoa_db.query.grasps import Grasp, GraspQueryConfig, GraspResult
from cocoa_db.stores.grasp import GraspTable
from cocoa_db.query.navigation import (
    FloorMap, Footprint, FootprintChecker, NavigationConfig, NavigationPlan, navigation_configuration, plan_navigation,
)
from cocoa_db.query.planner import Planner
from cocoa_db.trajectory import BaseLimits, BlendedPath, Trajectory, TrajectoryPoints

__all__ = [
    "Planner",
    "NavigationConfig", "NavigationPlan", "Footprint", "FootprintChecker", "FloorMap", "navigation_configuration",
    "plan_navigation",
    "ArmMotionConfig", "ArmPlan", "ArmCollisionModel", "plan_arm_motion",
    "GraspQueryConfig", "Grasp", "GraspResult", "GraspTable",
    "BasePoseConfig", "BasePlacement", "BasePlacementResult", "uniform_candidates",
    "BaseLimits", "BlendedPath", "Trajectory", "TrajectoryPoints",
]
