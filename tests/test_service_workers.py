"""The service with stores replaced under it, a corrupt store, and two workers one of which is killed."""

from __future__ import annotations

import os
import shutil
import signal
import threading
import time

import h5py
import numpy as np
import pytest

# runtime dependencies since the service landed; a venv installed before it lacks them (`make test` installs them)
for _mod in ("fastapi", "uvicorn", "pydantic", "httpx", "orjson"):
    pytest.importorskip(_mod, reason=f"{_mod} is not installed: pip install -e '.[test]' (a runtime dependency of cocoa-db serve)")

import httpx  # noqa: E402


@pytest.fixture(scope="module")
def db_copy(knife_db, tmp_path_factory):
    out = tmp_path_factory.mktemp("db_copy")
    for p in knife_db.glob("*.h5"):
        shutil.copy2(p, out / p.name)
    return out


@pytest.fixture(scope="module")
def other_grasps(robot, tmp_path_factory):
    """A second, different grasp store of the knife (coarser grid)."""
    from cocoa_db.generators import grasp
    from cocoa_db.objects import load_object

    out = tmp_path_factory.mktemp("other_grasps")
    grasp.build(grasp.GraspConfig(grid_spacing=0.06, robust_samples=0, standoffs=(0.0,)), out, obj=load_object("knife"),
                robot=robot, executor="serial", progress=False)
    return next(out.glob("grasp.*.h5"))


def replace_atomically(src, dst):
    """What a rebuild does: the new file beside the old one, then one rename."""
    tmp = dst.with_name(dst.name + ".partial")
    shutil.copyfile(src, tmp)
    os.replace(tmp, dst)


def test_store_replaced_and_corrupt(db_copy, other_grasps, tmp_path):
    from conftest import Server

    s = Server(db_copy, tmp_path)
    try:
        c = httpx.Client(base_url=s.url, timeout=120.0)
        name = other_grasps.name
        stored = c.post("/v1/base-poses", json={"target": "knife"}).json()
        old_checksum = {x["path"]: x["checksum"] for x in c.get("/v1/stores").json()["stores"]}[str(db_copy / name)]
        original = tmp_path / "original.h5"
        shutil.copy2(db_copy / name, original)
        # a rebuild replaces the grasp store: the next request sees the new one, no restart
        replace_atomically(other_grasps, db_copy / name)
        stores = {x["path"]: x for x in c.get("/v1/stores").json()["stores"]}
        assert stores[str(db_copy / name)]["checksum"] != old_checksum
        r = c.post("/v1/grasps", json={"object": "knife", "base_pose": [5.9, 1.5259, -3.1416]})
        assert r.status_code in (200, 409), r.text
        from cocoa_db import stores

        assert stores.info(other_grasps)["config"]["grid_spacing"] == 0.06
        # a corrupt store: 503 with its rebuild command; endpoints that do not need it keep working
        data = bytearray(original.read_bytes())
        with h5py.File(original, "r") as f:   # bytes the query reads (datasets are checked as they are first read)
            table = f["query_table"].id
            at, n = table.get_offset(), min(table.get_storage_size(), 4096)
        data[at: at + n] = np.random.default_rng(0).bytes(n)
        bad = tmp_path / "bad.h5"
        bad.write_bytes(bytes(data))
        replace_atomically(bad, db_copy / name)
        h = c.get("/healthz")
        assert h.status_code == 503 and h.json()["status"] == "degraded"
        assert "CorruptDatabase" in h.json()["stores"][name]
        r = c.post("/v1/base-poses", json={"target": "knife"})
        assert r.status_code == 503, r.text
        assert r.json()["error"] == "CorruptDatabase" and "cocoa-db build grasp" in r.json()["message"]
        assert c.post("/v1/navigate", json={"goal": [5.9, 1.5259, -3.1416]}).status_code == 200
        # the original back: healthy again, the same answer as before
        replace_atomically(original, db_copy / name)
        assert c.get("/healthz").status_code == 200
        again = c.post("/v1/base-poses", json={"target": "knife"}).json()
        assert again["placements"] == stored["placements"]
        c.close()
    finally:
        s.stop()


def test_worker_killed_mid_request(knife_db, tmp_path):
    """Two workers; one is killed while it answers; the other keeps answering, and uvicorn starts a new one."""
    from conftest import Server

    s = Server(knife_db, tmp_path, workers=2)
    try:
        pids = set()
        deadline = time.monotonic() + 60
        while len(pids) < 2 and time.monotonic() < deadline:   # the socket spreads connections over both
            with httpx.Client(base_url=s.url, timeout=120.0) as c:
                pids.add(c.get("/healthz").json()["pid"])
        assert len(pids) == 2, pids
        victim = min(pids)
        answers, failures = [], []

        def load():
            end = time.monotonic() + 8
            while time.monotonic() < end:
                try:
                    with httpx.Client(base_url=s.url, timeout=120.0) as c:
                        r = c.post("/v1/navigate", json={"goal": [5.9, 1.5259, -3.1416], "planner": "rrtstar",
                                                         "time_budget": 0.5})
                        answers.append((r.status_code, r.json().get("plan_id")))
                except httpx.TransportError as exc:
                    failures.append(exc)

        threads = [threading.Thread(target=load) for _ in range(3)]
        for t in threads:
            t.start()
        time.sleep(1.5)
        os.kill(victim, signal.SIGKILL)
        for t in threads:
            t.join()
        ok = [a for a in answers if a[0] == 200]
        assert len(ok) >= 3, (answers, failures)
        assert len(failures) <= 3        # at most the requests the dead worker held
        # a replacement worker answers
        new = set()
        deadline = time.monotonic() + 60
        while not (new - pids) and time.monotonic() < deadline:
            with httpx.Client(base_url=s.url, timeout=120.0) as c:
                new.add(c.get("/healthz").json()["pid"])
        assert victim not in new and new - pids, (pids, new)
        # the plans made before the kill are visible to every worker (shared state)
        with httpx.Client(base_url=s.url, timeout=120.0) as c:
            r = c.post("/v1/executions", json={"plan_id": ok[0][1]})
            assert r.status_code == 202, r.text
    finally:
        s.stop()


def test_concurrent_edits_of_one_scene_copy_all_land(knife_db, tmp_path):
    """Two workers, eight clients adding objects to the same scene copy at once: every edit is
    kept (the copy's lock), and the version counts them all."""
    from concurrent.futures import ThreadPoolExecutor

    from conftest import Server

    s = Server(knife_db, tmp_path, workers=2)
    try:
        with httpx.Client(base_url=s.url, timeout=120.0) as c:
            sid = c.post("/v1/scenes").json()["scene_id"]
        names = [f"extra_mug_{k}" for k in range(8)]

        def add(k):
            with httpx.Client(base_url=s.url, timeout=120.0) as c:
                pose = [1.0 + 0.3 * k, 5.0, 0.8, 0, 0, 0, 1]
                return c.put(f"/v1/scenes/{sid}/objects/{names[k]}", json={"pose": pose, "kind": "mug"}).status_code

        with ThreadPoolExecutor(8) as pool:
            codes = list(pool.map(add, range(len(names))))
        assert codes == [200] * len(names)
        with httpx.Client(base_url=s.url, timeout=120.0) as c:
            doc = c.get(f"/v1/scenes/{sid}").json()
        assert set(names) <= set(doc["objects"]), sorted(doc["objects"])
        assert doc["version"] == len(names)
    finally:
        s.stop()
