"""The query service against the in-process Planner: every endpoint through httpx and through the
Client, same seed same answer; errors, token, scene copies, executions with their event stream."""

from __future__ import annotations

import json

import numpy as np
import pytest

# runtime dependencies since the service landed; a venv installed before it lacks them (`make test` installs them)
for _mod in ("fastapi", "uvicorn", "pydantic", "httpx", "orjson"):
    pytest.importorskip(_mod, reason=f"{_mod} is not installed: pip install -e '.[test]' (a runtime dependency of cocoa-db serve)")

import httpx  # noqa: E402

from cocoa_db.errors import InvalidInput, PlanningFailed  # noqa: E402
from cocoa_db.query import Planner  # noqa: E402
from cocoa_db.query.client import Client  # noqa: E402
from cocoa_db.query.service import models as m  # noqa: E402
from cocoa_db.spatial import transforms_to_rows  # noqa: E402
from cocoa_db.trajectory import BaseLimits  # noqa: E402

TOKEN = "test-token-0123456789"


@pytest.fixture(scope="module")
def server(knife_db, tmp_path_factory):
    from conftest import Server

    s = Server(knife_db, tmp_path_factory.mktemp("state"), token=TOKEN)
    yield s
    s.stop()


@pytest.fixture(scope="module")
def http(server):
    with httpx.Client(base_url=server.url, headers=server.headers(), timeout=60.0) as c:
        yield c


@pytest.fixture(scope="module")
def client(server):
    with Client(server.url, token=TOKEN) as c:
        yield c


@pytest.fixture(scope="module")
def planner(robot, knife_db):
    return Planner(robot, knife_db, "apartment")


@pytest.fixture(scope="module")
def placement(planner):
    return planner.base_poses("knife").best


def post(http, path, body, status=200):
    r = http.post(path, json=body)
    assert r.status_code == status, r.text
    return r.json()


def assert_error(r, status, error, reason=None, field=None):
    assert r.status_code == status, r.text
    body = r.json()
    assert set(body) == {"error", "reason", "message"}
    assert body["error"] == error
    if reason is not None:
        assert body["reason"] == reason
    if field is not None:
        assert field in body["message"]
    assert "Traceback" not in r.text


def test_health_robot_stores(http, robot):
    h = http.get("/healthz")
    assert h.status_code == 200 and h.json()["status"] == "ok"
    r = m.RobotInfo.model_validate(http.get("/v1/robot").json())
    assert r.joint_names == list(robot.active_joint_names)
    assert r.arms["left_arm"].frames.base == robot.manipulator("left_arm").base_frame
    stores = m.StoresInfo.model_validate(http.get("/v1/stores").json()).stores
    assert {s["format"] for s in stores} == {"cocoa-db/grasp", "cocoa-db/reachability", "cocoa-db/inverse-reachability"}
    assert all(s["status"] == "ok" and len(s["checksum"]) == 64 for s in stores)
    assert http.get("/openapi.json").json()["paths"]["/v1/base-poses"]["post"]
    assert http.get("/docs").status_code == 200


def test_base_poses_same_as_planner(http, client, planner):
    ref = planner.base_poses("knife", seed=0)
    d = post(http, "/v1/base-poses", {"target": "knife", "seed": 0})
    m.BasePosesResponse.model_validate(d)
    mine = ref.summary()
    for key in ("target", "arm", "method", "candidates_tried", "tried_to_first", "rejected"):
        assert d[key] == mine[key]
    assert [{k: p[k] for k in mine["placements"][0]} for p in d["placements"]] == mine["placements"]
    got = client.base_poses("knife")
    assert got.plan_id and len(got) == len(ref)
    assert np.allclose(got.best.pose, ref.best.pose, atol=1e-4) and np.allclose(got.best.q, ref.best.q)
    # a tool pose target
    pose = transforms_to_rows(ref.best.T_world_tool).tolist()
    assert post(http, "/v1/base-poses", {"target": pose, "n": 1})["target"] == "pose"


def test_navigate_same_as_planner(http, client, planner, placement):
    ref = planner.navigate(None, placement.base_pose, seed=3)
    d = post(http, "/v1/navigate", {"goal": list(placement.base_pose), "seed": 3, "rate_hz": 20})
    m.NavigateResponse.model_validate(d)
    assert d["waypoints"] == ref.summary()["waypoints"] and d["length_m"] == ref.summary()["length_m"]
    assert d["trajectory"]["t"][-1] == pytest.approx(ref.duration)
    got = client.navigate(None, placement.base_pose, seed=3)
    assert np.allclose(got.waypoints, ref.waypoints, atol=1e-4) and got.duration == pytest.approx(ref.duration, abs=1e-3)
    assert got.trajectory.q.shape[1] == 3


def test_arm_motion_same_as_planner(http, client, planner, robot):
    arm = robot.manipulator("left_arm")
    goal = planner.q_navigation[arm.indices] + np.array([0.3, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0])
    ref = planner.arm_motion("left_arm", None, goal, seed=1)
    d = post(http, "/v1/arm-motion", {"arm": "left_arm", "goal": goal.tolist(), "seed": 1})
    m.ArmMotionResponse.model_validate(d)
    assert np.allclose(d["path_waypoints"], ref.waypoints) and d["duration_s"] == round(ref.duration, 3)
    got = client.arm_motion("left_arm", None, goal, seed=1)
    assert got.joint_names == ref.joint_names and np.allclose(got.q_goal, ref.q_goal, atol=1e-4)


def test_grasps_same_as_planner(http, client, planner, placement):
    # from the default state (torso down) the knife on the shelf's top board is out of reach or not
    try:
        ref = planner.grasps("knife", base_pose=placement.base_pose)
        d = post(http, "/v1/grasps", {"object": "knife", "base_pose": list(placement.base_pose)})
        assert [g["index"] for g in d["grasps"]] == [g.index for g in ref.grasps]
    except PlanningFailed as exc:
        r = http.post("/v1/grasps", json={"object": "knife", "base_pose": list(placement.base_pose)})
        assert_error(r, 409, "PlanningFailed", exc.reason)
    # with the torso raised, in a scene copy of one client
    p2 = Planner(planner.robot, planner.db_dir, "apartment", q=placement.q, base_pose=placement.base_pose)
    ref = p2.grasps("knife")
    c = Client(client._http.base_url.__str__(), token=TOKEN)
    c.new_scene()
    c.set_state(q=placement.q, base_pose=placement.base_pose)
    got = c.grasps("knife")
    assert [g.index for g in got] == [g.index for g in ref]
    assert np.allclose(got.best.q, ref.best.q) and np.allclose(got.best.T_world_tool, ref.best.T_world_tool, atol=1e-5)
    assert json.dumps(got.summary()["grasps"]) == json.dumps(ref.summary()["grasps"])   # NaN robustness too
    c.close()


def test_ik_json_and_binary_same_as_solver(http, client, planner, robot):
    arm = robot.manipulator("left_arm")
    rng = np.random.default_rng(0)
    q = rng.uniform(arm.lower, arm.upper, (40, arm.dof))
    Ts = np.array([_T_mount_tool(robot, arm, qi) for qi in q])
    ref = planner.ik_solver("left_arm").solve(Ts)
    d = post(http, "/v1/ik", {"arm": "left_arm", "poses": transforms_to_rows(Ts).tolist()})
    assert d["num_solutions"] == ref.num_solutions.tolist()
    for binary in (False, True):
        got = client.ik("left_arm", Ts, binary=binary)
        assert (got.num_solutions == ref.num_solutions).all()
        for i in range(len(Ts)):
            a, b = got.solutions(i), ref.solutions(i)
            assert np.allclose(_sorted(a), _sorted(b), atol=1e-9)


def _T_mount_tool(robot, arm, q_arm):
    """``(4, 4)`` the tool in the arm's base (mount) frame at arm joints ``q_arm (n,)``."""
    q = np.array(robot.q_home, dtype=float)
    q[arm.indices] = q_arm
    T_mount, T_tool = robot.frame_poses(q, [arm.base_frame, arm.tool_frame])
    return np.linalg.inv(T_mount) @ T_tool


def _sorted(a):
    return a[np.lexsort(np.round(a, 6).T[::-1])]


def test_errors(http, server):
    row = [0.5, 0.2, 0.3, 0.0, 0.0, 0.0, 1.0]
    nan = json.dumps({"arm": "left_arm", "poses": [[float("nan")] + row[1:]]}).encode()   # a NaN token
    assert_error(http.post("/v1/ik", content=nan, headers={"content-type": "application/json"}), 422, "InvalidInput",
                 field="poses")
    assert_error(http.post("/v1/ik", json={"arm": "left_arm", "poses": [row[:5]]}), 422, "InvalidInput", field="poses")
    assert_error(http.post("/v1/ik", json={"arm": "left_arm", "poses": [row[:3] + [0.0, 0.0, 0.5, 0.5]]}), 422,
                 "InvalidInput", field="quaternion")
    assert_error(http.post("/v1/ik", json={"arm": "third_arm", "poses": [row]}), 422, "InvalidInput", field="manipulator")
    from cocoa_db.query.service.wire import npy_bytes

    npy = {"content-type": "application/x-npy"}
    assert_error(http.post("/v1/ik?arm=left_arm", content=b"not an array", headers=npy), 422, "InvalidInput", field="poses")
    assert_error(http.post("/v1/ik?arm=left_arm", content=npy_bytes(np.zeros((2, 6))), headers=npy), 422, "InvalidInput",
                 field="poses")
    assert_error(http.post("/v1/ik?arm=left_arm", content=npy_bytes(np.zeros((4, 7)))[:-8], headers=npy), 422,
                 "InvalidInput", field="poses")
    assert_error(http.post("/v1/grasps", json={"object": "teapot"}), 422, "InvalidInput", field="object")
    assert_error(http.post("/v1/navigate", json={"goal": [5.9, 1.5, 3.1], "planner": "dijkstra"}), 422, "InvalidInput",
                 field="planner")
    assert_error(http.post("/v1/navigate", json={"goal": [5.9, 1.5]}), 422, "InvalidInput", field="goal")
    assert_error(http.post("/v1/grasps", json={"objekt": "knife"}), 422, "InvalidInput", field="object")
    assert_error(http.post("/v1/grasps", content=b"{not json", headers={"content-type": "application/json"}), 422,
                 "InvalidInput")
    assert_error(http.post("/v1/executions", json={"plan_id": "plan-0000000000000000"}), 404, "NotFound")
    assert_error(http.get("/v1/executions/exec-0000000000000000"), 404, "NotFound")
    assert_error(http.put("/v1/scenes/scene-00/state", json={"base_pose": [0, 0, 0]}), 404, "NotFound")
    assert_error(http.get("/v1/nothing"), 404, "NotFound")
    # a goal inside an obstacle: 409 with the planner's reason
    assert_error(http.post("/v1/navigate", json={"goal": [-5.0, -5.0, 0.0]}), 422, "InvalidInput")
    r = http.post("/v1/arm-motion", json={"arm": "left_arm", "goal": {"pose": [0.4, 0.3, 0.0, 0, 0, 0, 1]}})
    assert_error(r, 409, "PlanningFailed")
    assert r.json()["reason"] in ("no_ik", "goal_in_collision")
    # the time budget
    assert_error(http.post("/v1/base-poses", json={"target": "knife", "method": "uniform", "seed": 5, "timeout_s": 0.001}),
                 504, "PlanningFailed", "timeout")
    # 413: over the 8 MiB limit, with and without Content-Length
    big = b"[" + b"0," * (4_300_000) + b"0]"
    assert_error(http.post("/v1/ik", content=big, headers={"content-type": "application/json"}), 413, "BodyTooLarge")

    def chunks():
        for _ in range(9):
            yield b" " * (1 << 20)

    assert_error(http.post("/v1/ik", content=chunks(), headers={"content-type": "application/json"}), 413, "BodyTooLarge")
    assert http.get("/healthz").status_code == 200      # still serving


def test_token_rules(server):
    for headers in ({}, {"authorization": "Bearer wrong-token-000"}, {"authorization": TOKEN}):
        r = httpx.get(server.url + "/v1/robot", headers=headers)
        assert_error(r, 401, "Unauthorized")
    assert httpx.get(server.url + "/openapi.json").status_code == 401
    assert httpx.get(server.url + "/healthz", headers=server.headers()).status_code == 200


def test_refuses_public_bind_without_token(knife_db, tmp_path):
    from cocoa_db.query.service import ServiceConfig

    with pytest.raises(InvalidInput, match="token"):
        ServiceConfig(db_dir=str(knife_db), host="0.0.0.0", state_dir=str(tmp_path))
    ServiceConfig(db_dir=str(knife_db), host="0.0.0.0", token=TOKEN, state_dir=str(tmp_path))


def test_scene_copies_stay_apart(server, planner):
    a, b = Client(server.url, token=TOKEN), Client(server.url, token=TOKEN)
    a.new_scene()
    b.new_scene()
    mug = planner.scene.object("mug").T_world_object.copy()
    moved = mug.copy()
    moved[0, 3] += 0.3
    a.move_object("mug", moved)
    a.remove_object("knife")
    with pytest.raises(InvalidInput, match="knife"):
        a.grasps("knife")
    sa, sb = a.request("GET", f"/v1/scenes/{a.scene_id}"), b.request("GET", f"/v1/scenes/{b.scene_id}")
    assert "knife" not in sa["objects"] and "knife" in sb["objects"]
    assert sa["objects"]["mug"]["pose"][0] == pytest.approx(moved[0, 3])
    assert sb["objects"]["mug"]["pose"][0] == pytest.approx(mug[0, 3])
    b.set_state(base_pose=(2.0, 2.0, 0.5))
    assert a.request("GET", f"/v1/scenes/{a.scene_id}")["base_pose"] == list(planner.base_pose)
    # the service's own scene is untouched
    assert "knife" in a.request("GET", "/v1/robot")["scene_objects"]
    a.close()
    b.close()


def _events(client, eid):
    events = list(client.events(eid))
    assert events[-1]["type"] == "end"
    return events


def test_plan_runs_through_executions(server, planner, placement):
    """base poses -> navigate -> executed; then, standing there with the torso up, grasps -> executed."""
    c = Client(server.url, token=TOKEN)
    c.new_scene()
    places = c.base_poses("knife")
    place = places.best
    nav = c.navigate(None, place.base_pose)
    run = c.execute(nav.plan_id)
    assert run["state"] in ("queued", "running")
    events = _events(c, run["execution_id"])
    states = [e for e in events if e["type"] == "joint_state"]
    assert len(states) >= 5 and len(states[0]["q"]) == planner.robot.nv
    assert all(b["t"] >= a["t"] for a, b in zip(states, states[1:]))
    assert all(len(e["q_command"]) == planner.robot.nv and len(e["base_pose"]) == len(e["base_command"]) == 3
               for e in states)
    info = m.ExecutionInfo.model_validate(c.execution(run["execution_id"]))
    assert info.state == "succeeded" and info.progress == 1.0, info
    assert np.allclose(info.base_pose[:2], place.base_pose[:2], atol=0.05)
    # live: the base moves along the drive (odometry of the sampled joint states), the demand leads it
    start, end = np.asarray(nav.start[:2]), np.asarray(info.base_pose[:2])
    away = [e for e in states if min(np.linalg.norm(np.subtract(e["base_pose"][:2], p)) for p in (start, end)) > 0.1]
    assert away, [e["base_pose"] for e in states]
    assert all(np.linalg.norm(np.subtract(e["base_command"][:2], e["base_pose"][:2])) < 0.3 for e in states)
    assert any(np.max(np.abs(np.subtract(e["q_command"], e["q"]))) > 1e-5 for e in states)   # the wheels' demand leads
    # consecutive live poses no farther apart than the base can drive between them (the events are
    # sampled in wall time: a loaded machine spaces them out, so the bound is in simulated time)
    v_max = BaseLimits().max_speed
    jumps = [(a["t"], a["base_pose"], b["t"], b["base_pose"]) for a, b in zip(states, states[1:])
             if np.linalg.norm(np.subtract(b["base_pose"][:2], a["base_pose"][:2])) > v_max * (b["t"] - a["t"]) + 0.05]
    assert not jumps, jumps
    assert max(info.max_tracking_error.values()) < 0.1
    # stand where the controller brought the robot, torso raised, then grasp
    placed = c.execute(places.plan_id)
    _events(c, placed["execution_id"])
    done = c.execution(placed["execution_id"])
    assert done["state"] == "succeeded"
    c.set_state(q=place.q, base_pose=info.base_pose)
    g = c.grasps("knife")
    run = c.execute(g.plan_id)
    events = _events(c, run["execution_id"])
    assert events[-1]["state"] == "succeeded", events[-1]
    steps = [e for e in events if e["type"] == "step_done"]
    assert steps[-1]["held"] is True
    c.close()


def test_quick_stop(server, placement):
    c = Client(server.url, token=TOKEN)
    nav = c.navigate(None, placement.base_pose)
    run = c.execute(nav.plan_id)
    stream = c.events(run["execution_id"])
    for event in stream:
        if event["type"] == "joint_state":
            c.stop(run["execution_id"])
            break
    rest = list(stream)
    assert rest[-1]["type"] == "end" and rest[-1]["state"] == "stopped", rest[-1]
    assert any(e["type"] == "quick_stop" for e in rest)
    assert c.execution(run["execution_id"])["state"] == "stopped"
    c.close()


def test_cli_server_option(server, planner, placement, monkeypatch):
    """``cocoa-db query ... --server URL`` asks the service: the same answer as in-process."""
    from click.testing import CliRunner

    from cocoa_db.cli.main import cli

    monkeypatch.setenv("COCOA_DB_TOKEN", TOKEN)
    run = CliRunner().invoke
    r = run(cli, ["query", "base-placement", "--object", "knife", "-n", "2", "--json", "--server", server.url])
    assert r.exit_code == 0, r.output
    from dataclasses import replace

    ref = planner.base_poses("knife", config=replace(planner.base_config, n=2)).summary()
    assert json.loads(r.output)["placements"] == ref["placements"]
    start, goal = planner.base_pose, placement.base_pose
    r = run(cli, ["query", "navigate", "--start", *map(repr, start), "--goal", *map(repr, goal), "--seed", "2",
                  "--json", "--server", server.url])
    assert r.exit_code == 0, r.output
    assert json.loads(r.output)["waypoints"] == planner.navigate(start, goal, seed=2).summary()["waypoints"]
    # the service's stores, robot and scene: --db and another --scene are refused, without a traceback
    r = run(cli, ["query", "grasp", "--object", "knife", "--db", "elsewhere", "--server", server.url])
    assert r.exit_code != 0 and "--db" in r.output and "Traceback" not in r.output
    r = run(cli, ["query", "grasp", "--object", "knife", "--scene", "shelf", "--server", server.url])
    assert r.exit_code != 0 and "apartment" in r.output and "Traceback" not in r.output


def test_client_connection_rules(client):
    """The Client's keep-alive connection: a connection the server closed while idle is replaced,
    NaN is refused before sending, a service that is not there is a typed error."""
    import http.server
    import socket
    import threading

    from cocoa_db.errors import CocoaError

    class OneShot(http.server.BaseHTTPRequestHandler):
        protocol_version = "HTTP/1.1"

        def do_GET(self):   # answers keep-alive, then closes: the client must notice before reusing it
            body = b'{"n": %d}' % self.server.count
            self.server.count += 1
            self.send_response(200)
            self.send_header("content-length", str(len(body)))
            self.end_headers()
            self.wfile.write(body)
            self.close_connection = True

        def log_message(self, *args):
            pass

    srv = http.server.HTTPServer(("127.0.0.1", 0), OneShot)
    srv.count = 0
    thread = threading.Thread(target=srv.serve_forever, daemon=True)
    thread.start()
    try:
        c = Client(f"http://127.0.0.1:{srv.server_address[1]}")
        assert [c.request("GET", "/x")["n"] for _ in range(3)] == [0, 1, 2]
        c.close()
    finally:
        srv.shutdown()
        srv.server_close()
    with pytest.raises(InvalidInput, match="NaN"):
        client.request("POST", "/v1/grasps", {"object": "knife", "base_pose": [float("nan"), 0.0, 0.0]})
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]     # nothing listens there once closed
    with pytest.raises(CocoaError, match="did not answer") as exc:
        Client(f"http://127.0.0.1:{port}").request("GET", "/healthz")
    assert exc.value.reason == "unreachable"


def test_msgpack_answer_is_the_json_answer(http, planner, placement):
    """The Client's encoding (Accept: application/x-msgpack) carries the same answer as JSON,
    the arrays as raw float64 (a navigation's trajectory), and the result rebuilt from either is the same."""
    from cocoa_db.query.service import wire

    body = {"goal": list(placement.base_pose), "seed": 2, "rate_hz": 25}
    js = http.post("/v1/navigate", json=body)
    mp = http.post("/v1/navigate", json=body, headers={"accept": wire.MSGPACK})
    assert js.headers["content-type"] == wire.JSON and mp.headers["content-type"] == wire.MSGPACK
    assert "accept" in mp.headers["vary"].lower()
    a, b = js.json(), wire.decode(mp.content, mp.headers["content-type"])
    assert len(mp.content) < 0.6 * len(js.content)
    assert isinstance(b["trajectory"]["q"], np.ndarray) and b["trajectory"]["q"].dtype == np.float64
    a.pop("plan_id"), b.pop("plan_id")
    for key in ("planning_time_s", "simplification_time_s", "total_time_s"):   # the two queries' own timings
        a.pop(key), b.pop(key)
    assert set(a) == set(b)
    for key in a:
        if key == "trajectory":
            for k in a[key]:
                assert np.array_equal(np.asarray(a[key][k]), np.asarray(b[key][k])), k
        else:
            assert np.array_equal(np.asarray(a[key]), np.asarray(b[key])), key
    ra, rb = wire.navigation_from_wire(js.json()), wire.navigation_from_wire(wire.decode(mp.content, wire.MSGPACK))
    assert np.array_equal(ra.trajectory.q, rb.trajectory.q) and np.array_equal(ra.waypoints, rb.waypoints)
    assert rb.trajectory.q.flags.writeable                    # rebuilt arrays are the caller's own
    # errors stay JSON whatever the client asks
    r = http.post("/v1/navigate", json={"goal": [5.9, 1.5]}, headers={"accept": wire.MSGPACK})
    assert_error(r, 422, "InvalidInput", field="goal")


def test_json_body_routes_path(http):
    """The JSON-body routes answer without FastAPI's request handling (query/service/fastpath.py):
    the same routes, schema and errors; a body that is not JSON is left to FastAPI (422)."""
    from cocoa_db.query.service.fastpath import body_model_routes

    schema = http.get("/openapi.json").json()
    for path, model in (("/v1/grasps", "GraspsRequest"), ("/v1/base-poses", "BasePosesRequest"),
                        ("/v1/navigate", "NavigateRequest"), ("/v1/arm-motion", "ArmMotionRequest")):
        op = schema["paths"][path]["post"]
        assert op["requestBody"]["content"]["application/json"]["schema"]["$ref"].endswith("/" + model)
        assert op["responses"]["200"]["content"]["application/json"]["schema"]["$ref"].endswith(
            model.replace("Request", "Response"))
        assert wire_media(op) >= {"application/json", "application/x-msgpack"}
    from fastapi.routing import APIRoute

    async def one(req: m.GraspsRequest):
        return None

    async def with_query(req: m.GraspsRequest, n: int = 0):
        return None

    table = body_model_routes([APIRoute("/a", one, methods=["POST"]), APIRoute("/b", with_query, methods=["POST"]),
                               APIRoute("/c/{x}", one, methods=["POST"]), APIRoute("/d", one, methods=["GET"])])
    assert set(table) == {"/a"} and table["/a"][0] is m.GraspsRequest
    # charset parameter: still the JSON path; no content type: FastAPI's strict rule, a typed 422
    ok = http.post("/v1/base-poses", content=b'{"target": "knife", "n": 1}',
                   headers={"content-type": "application/json; charset=utf-8"})
    assert ok.status_code == 200 and len(ok.json()["placements"]) == 1
    assert_error(http.post("/v1/base-poses", content=b'{"target": "knife"}', headers={"content-type": "text/plain"}),
                 422, "InvalidInput")
    assert_error(http.post("/v1/base-poses", content=b"", headers={"content-type": "application/json"}), 422, "InvalidInput")
    assert_error(http.post("/v1/base-poses", json={"target": "knife", "n": 0}), 422, "InvalidInput", field="n")
    assert_error(http.post("/v1/base-poses", json=[1, 2]), 422, "InvalidInput")


def wire_media(op) -> set:
    return set(op["responses"]["200"]["content"])


def test_answer_in_one_segment(server):
    """An answer's head and body leave together (query/service/http.py): the client's first read
    holds all of it, so it wakes once (uvicorn writes them apart; on its own, the body of a 404
    came in a second read every time)."""
    import socket

    with socket.create_connection(("127.0.0.1", server.port)) as s:
        s.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        request = (f"GET /v1/none HTTP/1.1\r\nhost: x\r\nauthorization: Bearer {TOKEN}\r\n\r\n").encode()
        for _ in range(10):
            s.sendall(request)
            first = s.recv(65536)
            head, _, body = first.partition(b"\r\n\r\n")
            length = int(next(v for k, _, v in (h.partition(b": ") for h in head.split(b"\r\n")[1:])
                              if k.lower() == b"content-length"))
            assert head.startswith(b"HTTP/1.1 404") and len(body) == length, first
