"""The routes of the service (docs/service.md lists them with examples).

Each query route reads its pydantic request, runs the in-process :class:`~cocoa_db.query.Planner`
on the worker's planner thread within the request's time budget, keeps the plan
(:mod:`.plans`) and answers the result's wire form (:mod:`.wire`).
"""

from __future__ import annotations

import asyncio
import json
import os
from dataclasses import replace

import numpy as np
from fastapi import FastAPI, Request
from fastapi.responses import Response, StreamingResponse
from pydantic import ValidationError

from cocoa_db.errors import InvalidInput
from cocoa_db.query.service import models as m
from cocoa_db.query.service import plans, wire
from cocoa_db.query.service.app import ERRORS, NPY, _json, _validation_message, mark
from cocoa_db.query.service.state import new_id
from cocoa_db.spatial import rows_to_transforms
from cocoa_db.validate import check_array


def add_info_routes(app: FastAPI, w) -> None:
    @app.get("/healthz", response_model=m.Health, responses=ERRORS, tags=["info"])
    async def healthz():
        """``{"status": "ok"}``; 503 ``degraded`` while a store present at start is missing, or any store is corrupt."""
        stores = await w.run(w.planners.watcher.health, None)
        bad = {k: v for k, v in stores.items() if v != "ok"}
        body = {"status": "degraded" if bad else "ok", "pid": os.getpid(), "stores": stores}
        if bad:   # the error body's fields too, from the first bad store
            name, text = sorted(bad.items())[0]
            cls = text.split(":", 1)[0]
            body.update(error=cls, reason={"CorruptDatabase": "corrupt", "StaleDatabase": "stale"}.get(cls, "missing"),
                        message=f"{name}: {text}")
        return _json(body, 503 if bad else 200)

    @app.get("/v1/robot", response_model=m.RobotInfo, responses=ERRORS, tags=["info"])
    async def robot():
        """Joint names (the order of every joint vector), limits, groups, arms with their frames, the scene."""
        return _json(await w.run(lambda: robot_info(w), None))

    @app.get("/v1/stores", response_model=m.StoresInfo, responses=ERRORS, tags=["info"])
    async def stores():
        """Each store as ``cocoa-db info --json`` prints it, with its checksum and status."""
        return _json({"stores": await w.run(w.planners.watcher.stores, None)})


def robot_info(w) -> dict:
    r, planner = w.robot, w.planners.base()
    arms = {}
    for name in r.manipulator_names:
        a = r.manipulator(name)
        arms[name] = {"joints": list(a.joint_names), "lower": a.lower.tolist(), "upper": a.upper.tolist(),
                      "velocity_limit": a.velocity_limit.tolist(), "frames": {"base": a.base_frame, "tool": a.tool_frame},
                      "gripper_joints": list(a.gripper_joint_names)}
    groups = {g: list(r.group_joint_names(g)) for g in r.srdf.groups}
    return {"joint_names": list(r.active_joint_names), "lower": np.asarray(r.lower).tolist(),
            "upper": np.asarray(r.upper).tolist(), "velocity_limit": np.asarray(r.velocity_limit).tolist(),
            "groups": groups, "arms": arms,
            "q_navigation": planner.q_navigation.tolist(), "scene": planner.scene.name,
            "scene_objects": list(planner.scene.object_names), "scene_base_pose": list(planner.base_pose),
            "summary": r.summary()}


# ----- queries --------------------------------------------------------------------------------
IK_BODY = {"requestBody": {"content": {
    "application/json": {"schema": {"$ref": "#/components/schemas/IKRequest"}},
    NPY: {"schema": {"type": "string", "format": "binary",
                     "description": "(N, 7) float64 pose rows as .npy; arm (and free_values) as query parameters"}}},
    "required": True}}
IK_ANSWER = {200: {"content": {NPY: {"schema": {"type": "string", "format": "binary", "description":
    "with 'Accept: application/x-npy': (M, n + 4) float64 .npy, a row per valid solution: the pose's index, "
    "its slot, the joints, the free joint's value, the singular flag (0/1); header x-ik-meta: solver, ik_type, "
    "free_index, poses, slots"}}}}}


async def _ik_request(request: Request) -> tuple[m.IKRequest, np.ndarray]:
    body = await request.body()
    if request.headers.get("content-type", "").startswith(NPY):
        poses = wire.npy_array(body, "poses")
        q = request.query_params
        free = [float(v) for v in q.get("free_values").split(",")] if q.get("free_values") else None
        timeout = float(q["timeout_s"]) if "timeout_s" in q else None
        return m.IKRequest(arm=q.get("arm", ""), poses=[], free_values=free, timeout_s=timeout), poses
    try:
        req = m.IKRequest.model_validate_json(body)
    except ValidationError as exc:
        raise InvalidInput(_validation_message(exc.errors())) from None
    return req, np.asarray(req.poses, dtype=float) if req.poses else np.zeros((0, 7))


def add_query_routes(app: FastAPI, w) -> None:
    add_ik_route(app, w)
    add_planner_routes(app, w)


def add_ik_route(app: FastAPI, w) -> None:
    cfg = w.config

    @app.post("/v1/ik", response_model=m.IKResponse, responses={**ERRORS, **IK_ANSWER}, openapi_extra=IK_BODY,
              tags=["queries"])
    async def ik(request: Request):
        """Every IK solution of each pose (up to ``max_ik_poses``, 10,000, per request), in JSON or .npy."""
        req, poses = await _ik_request(request)
        binary = NPY in request.headers.get("accept", "")

        def solve():
            P = check_array("poses", poses, (None, 7))
            if len(P) > cfg.max_ik_poses:
                raise InvalidInput(f"poses: at most {cfg.max_ik_poses} poses per request, got {len(P)}")
            solver = w.planners.base().ik_solver(req.arm)
            res = solver.solve(rows_to_transforms(P), free_values=req.free_values)
            if binary:
                meta = {"solver": res.solver, "ik_type": res.ik_type, "free_index": res.free_index, "poses": len(P),
                        "slots": int(res.q.shape[1])}
                return Response(wire.npy_bytes(wire.ik_to_rows(res)), media_type=NPY,
                                headers={"x-ik-meta": json.dumps(meta)})
            return _json(wire.ik_to_wire(res))

        return await w.run(solve, req.timeout_s)


#: the planner routes' answers: JSON (the response model), or msgpack for a client that asks (:mod:`.wire`)
PACKED = {**ERRORS, 200: {"content": {wire.MSGPACK: {"schema": {"type": "string", "format": "binary", "description":
    "with 'Accept: application/x-msgpack': the same answer in msgpack, each numeric array (a trajectory's t, q, qd) "
    "as extension type 1: 1 byte len(dtype), the numpy dtype string ('<f8'), 1 byte ndim, ndim little-endian "
    "uint64 sizes, the C-order data"}}}}}


def _with_plan(w, d: dict, make_plan):
    """The answer ``d`` with the ``plan_id`` of the plan ``make_plan()`` gives (None: no plan),
    that plan stored just after the answer is sent (:meth:`~.app.Worker.keep_plan`)."""
    d["plan_id"], store = w.keep_plan(make_plan) if make_plan is not None else (None, None)
    mark("plan")
    return _json(d, background=store)


def add_planner_routes(app: FastAPI, w) -> None:
    cfg = w.config

    @app.post("/v1/grasps", response_model=m.GraspsResponse, responses=PACKED, tags=["queries"])
    async def grasps(req: m.GraspsRequest):
        """The valid grasps of a scene object from a base pose, best first (``Planner.grasps``)."""
        def query():
            planner = w.planners.for_scene(w.scene_doc(req.scene_id))
            mark("scene")
            base = None if req.base_pose is None else check_array("base_pose", req.base_pose, (3,))
            config = None if req.max_grasps is None else replace(planner.grasp_config, max_grasps=req.max_grasps)
            res = planner.grasps(req.object, arm=req.arm, base_pose=base, config=config)
            mark("query")
            d = wire.grasps_to_wire(res)
            mark("wire")
            return _with_plan(w, d, (lambda: plans.grasp_plan(planner, res, req.scene_id, d["grasps"][0]["T_object_tool"]))
                              if res.grasps else None)

        return await w.run(query, req.timeout_s)

    @app.post("/v1/base-poses", response_model=m.BasePosesResponse, responses=PACKED, tags=["queries"])
    async def base_poses(req: m.BasePosesRequest):
        """Verified base placements from which an arm reaches an object or a tool pose (``Planner.base_poses``)."""
        def query():
            planner = w.planners.for_scene(w.scene_doc(req.scene_id))
            mark("scene")
            target = req.target if isinstance(req.target, str) else rows_to_transforms(check_array("target", req.target, (7,)))
            config = planner.base_config if req.n is None else replace(planner.base_config, n=req.n)
            res = planner.base_poses(target, arm=req.arm, method=req.method, seed=req.seed, config=config)
            mark("query")
            d = wire.placements_to_wire(res)
            mark("wire")
            return _with_plan(w, d, lambda: plans.placement_plan(planner, res, req.scene_id))

        return await w.run(query, req.timeout_s)

    @app.post("/v1/navigate", response_model=m.NavigateResponse, responses=PACKED, tags=["queries"])
    async def navigate(req: m.NavigateRequest):
        """A collision-free base motion, simplified, blended and time-parameterised (``Planner.navigate``)."""
        budget = cfg.timeout_s if req.timeout_s is None else req.timeout_s

        def query():
            planner = w.planners.for_scene(w.scene_doc(req.scene_id))
            mark("scene")
            nav = planner.navigation_config
            nav = replace(nav, time_budget=min(req.time_budget or nav.time_budget, 0.8 * budget))
            plan = planner.navigate(req.start, req.goal, seed=req.seed, planner=req.planner, config=nav)
            mark("query")
            d = wire.navigation_to_wire(plan, req.rate_hz)
            mark("wire")
            return _with_plan(w, d, lambda: plans.navigation_plan(planner, plan, req.scene_id))

        return await w.run(query, req.timeout_s)

    @app.post("/v1/arm-motion", response_model=m.ArmMotionResponse, responses=PACKED, tags=["queries"])
    async def arm_motion(req: m.ArmMotionRequest):
        """A collision-free motion of one arm to joints or a tool pose (``Planner.arm_motion``)."""
        budget = cfg.timeout_s if req.timeout_s is None else req.timeout_s

        def query():
            planner = w.planners.for_scene(w.scene_doc(req.scene_id))
            mark("scene")
            amc = planner.arm_motion_config
            amc = replace(amc, time_budget=min(req.time_budget or amc.time_budget, 0.8 * budget),
                          planner=req.planner or amc.planner)
            goal = (rows_to_transforms(check_array("goal.pose", req.goal.pose, (7,))) if isinstance(req.goal, m.PoseGoal)
                    else check_array("goal", req.goal, (None,)))
            plan = planner.arm_motion(req.arm, req.q_start, goal, seed=req.seed, ignore=tuple(req.ignore),
                                      touching=req.touching, config=amc)
            mark("query")
            d = wire.arm_motion_to_wire(plan, req.rate_hz)
            mark("wire")
            return _with_plan(w, d, lambda: plans.arm_plan(planner, plan, req.scene_id))

        return await w.run(query, req.timeout_s)


# ----- scene copies ---------------------------------------------------------------------------
def _scene_info(planner, doc: dict) -> dict:
    from cocoa_db.spatial import transforms_to_rows

    objects = {o.name: {"kind": o.kind, "pose": transforms_to_rows(o.T_world_object).tolist()} for o in planner.scene.objects}
    return {"scene_id": doc["scene_id"], "scene": doc["scene"], "version": doc["version"], "objects": objects,
            "q": np.asarray(planner.q).tolist(), "base_pose": list(planner.base_pose)}


def add_scene_routes(app: FastAPI, w) -> None:
    def edit(scene_id: str, change) -> dict:
        """Apply ``change(doc)`` to a scene copy, check it by building its Planner, store the new
        version; under the copy's lock, so two edits at once (any workers) both land, one after the other."""
        w.state.get("scenes", scene_id, touch=False)     # 404 before a lock file is made for an unknown id
        with w.state.locked("scenes", scene_id):
            doc = w.state.get("scenes", scene_id)
            change(doc)
            doc["version"] += 1
            planner = w.planners.for_scene(doc)
            w.state.put("scenes", scene_id, doc)
        return _scene_info(planner, doc)

    @app.post("/v1/scenes", response_model=m.SceneInfo, status_code=201, responses=ERRORS, tags=["scenes"])
    async def create_scene(req: m.SceneCreate | None = None):
        """A private copy of the service's scene and state; queries naming its ``scene_id`` see it."""
        def make():
            base = w.planners.base()
            doc = {"scene_id": new_id("scene"), "scene": base.scene.name, "version": 0, "edits": {},
                   "q": np.asarray(base.q).tolist(), "base_pose": list(base.base_pose)}
            w.state.put("scenes", doc["scene_id"], doc)
            return _json(_scene_info(w.planners.for_scene(doc), doc), 201)

        return await w.run(make, None)

    @app.get("/v1/scenes/{scene_id}", response_model=m.SceneInfo, responses=ERRORS, tags=["scenes"])
    async def get_scene(scene_id: str):
        return _json(await w.run(lambda: _scene_info(w.planners.for_scene(w.scene_doc(scene_id)),
                                                     w.scene_doc(scene_id)), None))

    @app.delete("/v1/scenes/{scene_id}", status_code=204, responses=ERRORS, tags=["scenes"])
    async def delete_scene(scene_id: str):
        w.state.get("scenes", scene_id, touch=False)
        w.state.delete("scenes", scene_id)
        return Response(status_code=204)

    @app.put("/v1/scenes/{scene_id}/objects/{name}", response_model=m.SceneInfo, responses=ERRORS, tags=["scenes"])
    async def put_object(scene_id: str, name: str, req: m.ObjectPut):
        """Move an object of the copy, or add one (``kind`` needed for a new name)."""
        def change(doc):
            check_array("pose", req.pose, (7,))
            rows_to_transforms(req.pose)
            planner = w.planners.for_scene(doc)
            kind = req.kind
            if kind is None:
                if name not in planner.scene.object_names:
                    raise InvalidInput(f"kind: needed to add object {name!r}, which the scene copy does not have")
                kind = planner.scene.object(name).kind
            doc["edits"][name] = {"kind": kind, "pose": list(req.pose)}

        return _json(await w.run(lambda: edit(scene_id, change), None))

    @app.delete("/v1/scenes/{scene_id}/objects/{name}", response_model=m.SceneInfo, responses=ERRORS, tags=["scenes"])
    async def remove_object(scene_id: str, name: str):
        """Take an object out of the copy (e.g. while it is in the gripper)."""
        def change(doc):
            if name not in w.planners.for_scene(doc).scene.object_names:
                raise InvalidInput(f"name must be an object of the scene copy, got {name!r}")
            doc["edits"][name] = None

        return _json(await w.run(lambda: edit(scene_id, change), None))

    @app.put("/v1/scenes/{scene_id}/state", response_model=m.SceneInfo, responses=ERRORS, tags=["scenes"])
    async def put_state(scene_id: str, req: m.StatePut):
        """The copy's robot configuration ``q (nv,)`` and/or base pose ``[x, y, yaw]``."""
        def change(doc):
            if req.q is not None:
                doc["q"] = check_array("q", req.q, (w.robot.nv,)).tolist()
            if req.base_pose is not None:
                doc["base_pose"] = check_array("base_pose", req.base_pose, (3,)).tolist()

        return _json(await w.run(lambda: edit(scene_id, change), None))


# ----- executions -----------------------------------------------------------------------------
def _public(doc: dict) -> dict:
    return {k: v for k, v in doc.items() if k not in ("pid", "created")}


def add_execution_routes(app: FastAPI, w) -> None:
    from cocoa_db.query.service.executions import FINAL, read_execution

    @app.post("/v1/executions", response_model=m.ExecutionRef, status_code=202, responses=ERRORS, tags=["executions"])
    async def start(req: m.ExecutionCreate):
        """Run a plan on the simulated controller; 202 with the execution's id."""
        await w.executions.wait_for_plan(req.plan_id)
        doc = w.executions.start(new_id("exec"), req.plan_id)
        return _json({"execution_id": doc["execution_id"], "plan_id": req.plan_id, "state": doc["state"]}, 202)

    @app.get("/v1/executions/{execution_id}", response_model=m.ExecutionInfo, responses=ERRORS, tags=["executions"])
    async def status(execution_id: str):
        """State, progress, finished steps and the tracking errors."""
        return _json(_public(read_execution(w.state, execution_id)))

    @app.delete("/v1/executions/{execution_id}", response_model=m.ExecutionInfo, responses=ERRORS, tags=["executions"])
    async def stop(execution_id: str):
        """Quick stop: every drive decelerates at its quick-stop ramp and is disabled."""
        doc = read_execution(w.state, execution_id)
        if doc["state"] not in FINAL:
            w.state.path("executions", execution_id, ".stop").touch()
        return _json(_public(doc))

    @app.get("/v1/executions/{execution_id}/events", responses=ERRORS, tags=["executions"],
             response_class=StreamingResponse)
    async def events(execution_id: str):
        """Server-sent events until the end: ``joint_state`` (t, q) at 50 Hz, ``step_started``, ``step_done``,
        ``quick_stop``, ``end``."""
        read_execution(w.state, execution_id)
        return StreamingResponse(_event_stream(w, execution_id), media_type="text/event-stream",
                                 headers={"cache-control": "no-cache"})


async def _event_stream(w, execution_id: str):
    """Tail the execution's event file; stop after ``end`` (or when the execution ended without one)."""
    from cocoa_db.query.service.executions import FINAL, read_execution

    path = w.state.path("executions", execution_id, ".events")
    offset, idle = 0, 0
    while True:
        try:
            with open(path, "rb") as f:
                f.seek(offset)
                chunk = f.read()
        except FileNotFoundError:
            chunk = b""
        end = chunk.rfind(b"\n") + 1
        if end:
            offset += end
            idle = 0
            for line in chunk[:end].splitlines():
                kind = json.loads(line)["type"]
                yield b"event: " + kind.encode() + b"\ndata: " + line + b"\n\n"
                if kind == "end":
                    return
        else:
            idle += 1
            if idle % 50 == 0:   # once a second: an execution that ended without its end event (worker died)
                doc = read_execution(w.state, execution_id)
                if doc["state"] in FINAL and doc.get("error", {}) and doc["error"].get("reason") == "worker_died":
                    yield b"event: end\ndata: " + json.dumps({"type": "end", **_public(doc)}).encode() + b"\n\n"
                    return
                yield b": keep-alive\n\n"
        await asyncio.sleep(0.02)
