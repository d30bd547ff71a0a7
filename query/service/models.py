"""Every request and response body of the service, as pydantic models (the OpenAPI schema at
``/openapi.json`` is generated from them).

Units and frames as in the Python API: poses are rows ``[x, y, z, qx, qy, qz, qw]`` (m, unit
quaternion), base poses ``[x, y, yaw]`` (m, m, rad), joint vectors in the order ``GET /v1/robot``
gives (rad, or m for prismatic joints). Shapes are checked again, with NaN and unit quaternions,
by :mod:`cocoa_db.validate` when a query runs, and every failure names its field.
"""

from __future__ import annotations

from typing import Any, Literal, Optional, Union

from pydantic import BaseModel, ConfigDict, Field

PoseRow = list[float]            #: [x, y, z, qx, qy, qz, qw]
BasePoseRow = list[float]        #: [x, y, yaw]
Joints = list[float]             #: (n,) or (nv,)

TIMEOUT_DOC = "time budget of this request, s (default: the service's, 5 s); past it 504, reason 'timeout'"
RATE_DOC = "rate at which the answer samples the trajectory, Hz"


class Strict(BaseModel):
    model_config = ConfigDict(extra="forbid")


class Open(BaseModel):
    """A response whose objects may carry more fields than listed (the results' ``summary()``)."""

    model_config = ConfigDict(extra="allow")


# ----- errors, health, robot, stores ----------------------------------------------------------
class ErrorBody(BaseModel):
    error: str = Field(description="the cocoa_db.errors class (or the exception's class for a 500)")
    reason: str = Field(description="machine-readable tag: no_ik, timeout, invalid_input, not_found, corrupt, ...")
    message: str


class Health(Open):
    status: Literal["ok", "degraded"]
    pid: int
    stores: dict[str, str] = Field(description="store file -> 'ok' or the error")
    error: Optional[str] = Field(None, description="when degraded: the first bad store's error class")
    reason: Optional[str] = None
    message: Optional[str] = None


class Frames(BaseModel):
    base: str
    tool: str


class ArmInfo(BaseModel):
    joints: list[str]
    lower: list[float]
    upper: list[float]
    velocity_limit: list[float]
    frames: Frames
    gripper_joints: list[str]


#: JSON has no infinity: an unbounded limit (a continuous joint, e.g. a wheel) is null
UNBOUNDED = "rad or m, in joint_names order; null: unbounded (a continuous joint such as a wheel)"


class RobotInfo(Open):
    joint_names: list[str] = Field(description="the order of every whole-robot joint vector (nv,)")
    lower: list[Optional[float]] = Field(description=UNBOUNDED)
    upper: list[Optional[float]] = Field(description=UNBOUNDED)
    velocity_limit: list[Optional[float]] = Field(description="rad/s or m/s; null: unbounded")
    groups: dict[str, list[str]]
    arms: dict[str, ArmInfo]
    q_navigation: list[float] = Field(description="(nv,) the configuration the robot drives in")
    scene: str
    scene_objects: list[str]
    scene_base_pose: BasePoseRow


class StoresInfo(BaseModel):
    stores: list[dict[str, Any]] = Field(description="each as `cocoa-db info --json` prints it, plus 'checksum' and 'status'")


# ----- queries --------------------------------------------------------------------------------
class Query(Strict):
    timeout_s: Optional[float] = Field(None, gt=0, description=TIMEOUT_DOC)
    scene_id: Optional[str] = Field(None, description="a scene copy (POST /v1/scenes); none: the service's scene")


class IKRequest(Query):
    arm: str
    poses: list[PoseRow] = Field(description="(N, 7) tool poses in the arm's base frame (GET /v1/robot: arms.*.frames.base)")
    free_values: Optional[list[float]] = Field(None, description="values of the free joint to try, rad (default: the solver's grid)")


class IKResponse(Open):
    solver: str
    ik_type: str
    free_index: Optional[int]
    num_solutions: list[int]
    solutions: list[list[list[float]]] = Field(description="per pose its valid solutions (k, n)")
    free_values: list[list[float]]
    singular: list[list[bool]]


class GraspsRequest(Query):
    object: str
    arm: Optional[str] = None
    base_pose: Optional[BasePoseRow] = Field(None, description="[x, y, yaw] (default: the scene's current)")
    max_grasps: Optional[int] = Field(None, ge=1, le=1000, description="valid grasps to return (default: the service's, 5)")


class PlanRef(Open):
    plan_id: str = Field(description="POST /v1/executions {plan_id} runs this plan on the simulated controller")


class GraspsResponse(PlanRef):
    object: str
    arm: str
    valid: int
    tested: int
    stored: int
    rejected: dict[str, int]
    time_s: float
    database: str
    grasps: list[dict[str, Any]] = Field(description="Grasp.summary() plus q, q_pregrasp (nv,), T_world_pregrasp, "
                                                     "T_object_tool, T_world_base rows, volume")


class BasePosesRequest(Query):
    target: Union[str, PoseRow] = Field(description="an object name, or a tool pose row T_world_tool")
    arm: Optional[str] = None
    n: Optional[int] = Field(None, ge=1, le=100, description="verified placements to return (default 5)")
    method: Literal["inverse_reachability", "uniform"] = "inverse_reachability"
    seed: int = 0


class BasePosesResponse(PlanRef):
    target: str
    arm: str
    method: str
    placements: list[dict[str, Any]] = Field(description="x, y, yaw, torso, q_arm, score, ... plus q (nv,), "
                                                         "T_world_base, T_world_tool rows")
    candidates_tried: int
    tried_to_first: int
    time_to_first_s: Optional[float]
    time_s: float
    rejected: dict[str, int]
    discarded_by_floor_map: int


class SampledTrajectory(BaseModel):
    rate_hz: float
    names: list[str]
    t: list[float]
    q: list[list[float]]
    qd: list[list[float]]


class NavigateRequest(Query):
    start: Optional[Union[BasePoseRow, str]] = Field(None, description="[x, y, yaw] or a named pose (default: current)")
    goal: Union[BasePoseRow, str]
    planner: Optional[str] = Field(None, description="rrtconnect (default), rrt, rrtstar, informedrrtstar, bitstar, prm")
    seed: int = 0
    time_budget: Optional[float] = Field(None, gt=0, description="planner time budget, s (default 1 s)")
    rate_hz: float = Field(50.0, gt=0, le=1000, description=RATE_DOC)


class NavigateResponse(PlanRef):
    start: list[float]
    goal: list[float]
    planner: str
    seed: int
    waypoints: list[list[float]]
    length_m: float
    duration_s: float
    min_clearance_m: float
    trajectory: SampledTrajectory


class PoseGoal(Strict):
    pose: PoseRow = Field(description="T_world_tool as a row")


class ArmMotionRequest(Query):
    arm: str
    goal: Union[Joints, PoseGoal] = Field(description="arm joints (n,), or {\"pose\": T_world_tool row}")
    q_start: Optional[Joints] = None
    seed: int = 0
    planner: Optional[str] = Field(None, description="roadmap (default: the arm's roadmap store, RRTConnect when it has "
                                                     "no clear path), or rrtconnect, rrt, rrtstar, kpiece1, ...")
    time_budget: Optional[float] = Field(None, gt=0)
    ignore: list[str] = []
    touching: Optional[str] = None
    rate_hz: float = Field(50.0, gt=0, le=1000, description=RATE_DOC)


class ArmMotionResponse(PlanRef):
    arm: str
    planner: str
    seed: int
    q_start: list[float]
    q_goal: list[float]
    joint_names: list[str]
    path_waypoints: list[list[float]]
    length_rad: float
    duration_s: float
    trajectory: SampledTrajectory


# ----- scene copies ---------------------------------------------------------------------------
class SceneCreate(Strict):
    pass


class SceneInfo(BaseModel):
    scene_id: str
    scene: str
    version: int
    objects: dict[str, dict[str, Any]] = Field(description="name -> {kind, pose row}")
    q: list[float]
    base_pose: BasePoseRow


class ObjectPut(Strict):
    pose: PoseRow = Field(description="T_world_object as a row")
    kind: Optional[str] = Field(None, description="object kind: needed to add an object the scene does not have")


class StatePut(Strict):
    q: Optional[Joints] = Field(None, description="(nv,) the robot's configuration")
    base_pose: Optional[BasePoseRow] = None


# ----- executions -----------------------------------------------------------------------------
class ExecutionCreate(Strict):
    plan_id: str


class ExecutionRef(BaseModel):
    execution_id: str
    plan_id: str
    state: str


class ExecutionInfo(Open):
    execution_id: str
    plan_id: str
    state: Literal["queued", "running", "succeeded", "failed", "stopped"]
    progress: float = Field(description="fraction of the plan's steps done, 0..1")
    steps: list[dict[str, Any]] = Field(description="each finished step: label, sim_time_s, wall_time_s, max_tracking_error")
    max_tracking_error: dict[str, float] = Field(description="joint -> largest |demand - true| so far (rad or m)")
    error: Optional[ErrorBody] = None
    base_pose: Optional[list[float]] = Field(None, description="[x, y, yaw] at the end, from the measured odometry")
    q: Optional[list[float]] = Field(None, description="(nv,) measured joint positions at the end")
