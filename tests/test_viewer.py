"""The 3D viewer (cocoa_db.query.viewer): its layers against the data they draw, its panel's
queries and failures, and what a headless Chromium actually renders (skipped without Chromium).

Render-based checks compare two frames of the same camera that differ by one change (a layer
off, the cut moved, a placement drawn) and look for the change where the geometry projects."""

from __future__ import annotations

import numpy as np
import pytest

pytest.importorskip("viser", reason="the viewer needs viser (pip install 'cocoa-db[viewer]')")
pytest.importorskip("yourdfpy", reason="the viewer's robot needs yourdfpy (pip install 'cocoa-db[viewer]')")

from cocoa_db.errors import InvalidInput, PlanningFailed  # noqa: E402
from cocoa_db.query import Planner  # noqa: E402
from cocoa_db.query.viewer import Camera, HeadlessBrowser, Motion, Viewer, ViewerConfig, find_chromium, project_points  # noqa: E402
from cocoa_db.query.viewer.browser import settled_render  # noqa: E402
from cocoa_db.query.viewer.layers import COLORS, colormap  # noqa: E402

W, H = 480, 360
needs_chromium = pytest.mark.skipif(find_chromium() is None, reason="no Chromium (Debian: apt-get install chromium)")


@pytest.fixture(scope="module")
def db(knife_db):
    """Coarse databases: reachability at 0.15 m / 72 rotations, its inverse, the knife's grasps
    (the session's knife_db, shared with the service tests)."""
    return knife_db


@pytest.fixture
def viewer(db, robot):
    v = Viewer(Planner(robot, db, "apartment"), ViewerConfig(port=0))
    yield v
    v.close()


# ----- without a browser ----------------------------------------------------------------------
def test_reachability_layer_draws_the_store_cut_and_thresholded(viewer, db, robot):
    from cocoa_db.query.reachability import ReachabilityMap
    from cocoa_db.spatial import invert_transforms

    rm = ReachabilityMap.load(db / "reachability.left_arm.h5", arm=robot.manipulator("left_arm"))
    T = viewer.T_world_mount
    assert viewer.reach.drawn > 0 and viewer.reach.drawn < len(viewer.reach.values)   # the default cut at the mount
    for height, threshold, mode in ((T[2, 3], 0.0, "below"), (T[2, 3] + 0.3, 0.4, "slice"), (10.0, 0.2, "below")):
        n = viewer.set_slice(height, threshold, mode)
        pts = viewer.reach.handle.points.astype(float)
        assert len(pts) == n > 0
        # every point drawn, taken back to the mount frame, is a voxel of the store at the threshold
        p_mount = pts @ invert_transforms(T)[:3, :3].T + invert_transforms(T)[:3, 3]
        assert np.all(rm.reachability_at(p_mount) >= max(threshold, 1e-12) - 1e-6)
        z = pts[:, 2]
        assert np.all(np.abs(z - height) <= rm.delta / 2 + 1e-4) if mode == "slice" else np.all(z <= height + 1e-4)
        # and the count is the store's own: voxels reachable at the threshold inside the cut
        grid = np.argwhere(rm.reachability >= max(threshold, 1e-12))
        zw = (rm.origin + grid * rm.delta) @ T[:3, :3].T[:, 2] + T[2, 3]
        inside = np.abs(zw - height) <= rm.delta / 2 if mode == "slice" else zw <= height + 1e-9
        assert n == int(inside.sum())


def test_panel_queries_and_their_failures(viewer):
    r = viewer.base_placement("knife", "left_arm")
    assert r is not None and viewer.last_error is None and len(r) >= 1
    ghost = viewer.placement_layer.ghost
    assert np.allclose(ghost.T_world_base, r.best.T_world_base) and np.allclose(ghost.q, r.best.q) and ghost.visible
    assert "verified" in viewer.gui["status"].content
    # no grasp chosen yet: the arm motion fails, and the panel says why
    assert viewer.plan_arm_motion() is None
    assert isinstance(viewer.last_error, PlanningFailed) and viewer.last_error.reason == "no_grasp"
    assert "no_grasp" in viewer.gui["status"].content
    # the doorless closet: the planner's reason is the panel's
    assert viewer.navigate("closet") is None
    assert isinstance(viewer.last_error, PlanningFailed) and viewer.last_error.reason in viewer.gui["status"].content
    plan = viewer.navigate("placement")
    assert plan is not None and viewer.motion is not None
    q0, T0 = viewer.motion.at(0.0)
    q1, T1 = viewer.motion.at(viewer.motion.duration)
    assert np.allclose(T0[:2, 3], viewer.planner.base_pose[:2], atol=1e-6)
    assert np.allclose(T1[:2, 3], r.best.pose[:2], atol=1e-3)
    viewer.set_time(viewer.motion.duration / 2)
    assert np.allclose(viewer.robot_view.T_world_base, viewer.motion.at(viewer.motion.duration / 2)[1])
    with pytest.raises(InvalidInput, match="layer"):
        viewer.set_layer("walls", False)


def test_camera_projection():
    cam = Camera((3.0, 0.0, 1.0), (0.0, 0.0, 1.0), fov=1.0)
    uv = project_points(cam, [[0.0, 0.0, 1.0], [0.0, -1.0, 1.0], [0.0, 0.0, 2.0], [6.0, 0.0, 1.0]], 400, 300)
    assert np.allclose(uv[0], [200, 150])
    assert uv[1, 0] < 200 and abs(uv[1, 1] - 150) < 1e-9      # looking along -x, +y is to the right
    assert uv[2, 1] < 150                                      # up is up in the picture
    assert np.all(np.isnan(uv[3]))                             # behind the camera
    with pytest.raises(InvalidInput, match="--camera"):
        Camera.parse("1,2,3")


# ----- in a headless Chromium ----------------------------------------------------------------
def _map_pixels(img) -> int:
    """Pixels within 25 of the reachability colour map."""
    ref = colormap(np.linspace(0, 1, 48)).astype(float)
    d = np.linalg.norm(img[:, :, None, :3].astype(float) - ref[None, None], axis=-1).min(axis=-1)
    return int((d < 25).sum())


def _green(img) -> np.ndarray:
    r, g, b = (img[:, :, k].astype(int) for k in range(3))
    return (g > r + 50) & (g > b + 50)


@needs_chromium
def test_renders_robot_reachability_slice_and_placement(viewer):
    cam = Camera((3.2, 0.4, 2.6), (1.2, 2.2, 0.7))
    with HeadlessBrowser(viewer.url, width=640, height=480) as browser:
        client = browser.wait_for_client(viewer.server)
        shot = lambda c=cam: settled_render(client, c, W, H)     # noqa: E731
        full = shot()
        # the robot: hiding it changes the picture where its links project, and only there
        viewer.set_layer("robot", False)
        no_robot = shot()
        viewer.set_layer("robot", True)
        changed = np.abs(full.astype(int) - no_robot.astype(int)).sum(axis=2) > 40
        assert changed.sum() > 300
        rows, cols = np.nonzero(changed)
        box = project_points(cam, _robot_box(viewer.planner), W, H)
        assert np.mean((cols >= np.nanmin(box[:, 0]) - 5) & (cols <= np.nanmax(box[:, 0]) + 5)
                       & (rows >= np.nanmin(box[:, 1]) - 5) & (rows <= np.nanmax(box[:, 1]) + 5)) > 0.95
        # the reachability layer: its colours come and go with it
        on = _map_pixels(full)
        viewer.set_layer("reachability", False)
        off = _map_pixels(shot())
        viewer.set_layer("reachability", True)
        assert on > 2000 and off < on / 20
        # moving the cut changes the picture and the map's pixels
        viewer.set_slice(viewer.T_world_mount[2, 3] + 0.6)
        higher = shot()
        assert np.abs(higher.astype(int) - full.astype(int)).mean() > 1.0 and _map_pixels(higher) != on
        # a base placement draws the robot (green) where it stands
        top = Camera((6.0, 3.0, 4.5), (6.0, 1.2, 0.4))
        viewer.set_layer("reachability", False)
        before = _green(shot(top)).sum()
        r = viewer.base_placement("knife")
        after = _green(shot(top))
        assert r is not None and before < 50 and after.sum() > 1500
        rows, cols = np.nonzero(after)
        x, y = r.best.pose[:2]
        foot = project_points(top, [[x - 0.45, y - 0.45, 0.0], [x + 0.45, y + 0.45, 0.0], [x - 0.45, y + 0.45, 1.4],
                                    [x + 0.45, y - 0.45, 1.4]], W, H)
        in_foot = ((cols >= foot[:, 0].min() - 10) & (cols <= foot[:, 0].max() + 10)
                   & (rows >= foot[:, 1].min() - 10) & (rows <= foot[:, 1].max() + 10))
        assert in_foot.mean() > 0.7      # the arm may reach out of the footprint's box, most of the robot may not
    assert browser.process.poll() is not None


def _robot_box(planner) -> np.ndarray:
    """``(8, 3)`` the corners of a world box around the robot at the planner's state (its
    collision geometry's placements, padded)."""
    pts = []
    checker = planner.full_checker()
    for _, _, T_base_geom in checker.geometry_placements(planner.q):
        pts.append((planner.T_world_base @ T_base_geom)[:3, 3])
    pts = np.array(pts)
    lo, hi = pts.min(axis=0) - 0.2, pts.max(axis=0) + 0.2
    return np.array([[x, y, z] for x in (lo[0], hi[0]) for y in (lo[1], hi[1]) for z in (lo[2], hi[2])])


@needs_chromium
def test_selenium_pick_the_knife_and_press_base_placement(viewer):
    pytest.importorskip("selenium", reason="the GUI test drives the page with selenium")
    from selenium import webdriver
    from selenium.webdriver.chrome.service import Service
    from selenium.webdriver.common.by import By
    from selenium.webdriver.support import expected_conditions as EC
    from selenium.webdriver.support.ui import WebDriverWait

    from cocoa_db.query.viewer.browser import chromium_flags, find_chromedriver

    driver_path = find_chromedriver()
    if driver_path is None:
        pytest.skip("no chromedriver (Debian: apt-get install chromium-driver)")
    import tempfile

    viewer.gui["object"].value = "bowl"          # the page must change it
    opts = webdriver.ChromeOptions()
    opts.binary_location = find_chromium()
    profile = tempfile.mkdtemp(prefix="cocoa-db-selenium-")
    for flag in chromium_flags(900, 700, profile):
        opts.add_argument(flag)
    service = Service(driver_path, popen_kw={"start_new_session": True})
    driver = webdriver.Chrome(service=service, options=opts)
    try:
        driver.get(viewer.url)
        wait = WebDriverWait(driver, 60)
        label = wait.until(EC.presence_of_element_located((By.XPATH, "//label[text()='object']")))
        driver.find_element(By.ID, label.get_attribute("for")).click()
        wait.until(EC.element_to_be_clickable((By.XPATH, "//*[@role='option'][normalize-space()='knife']"))).click()
        wait.until(lambda _: viewer.gui["object"].value == "knife")
        driver.find_element(By.XPATH, "//button[normalize-space()='base placement']").click()
        wait.until(lambda _: viewer.placements is not None or viewer.last_error is not None)
        assert viewer.last_error is None and viewer.placements.target == "knife"
        # the placements are in the page's scene: the green robot is drawn
        client = next(iter(viewer.server.get_clients().values()))
        img = settled_render(client, Camera((6.0, 3.0, 4.5), (6.0, 1.2, 0.4)), W, H)
        assert _green(img).sum() > 1500
        status = driver.execute_script("return document.body.innerText")
        assert "verified" in status
    finally:
        driver.quit()
        import os
        import signal
        try:
            os.killpg(service.process.pid, signal.SIGKILL)
        except (ProcessLookupError, AttributeError, TypeError):
            pass
        import shutil
        shutil.rmtree(profile, ignore_errors=True)


def test_motion_of_an_arm_plan_follows_its_trajectory(viewer, robot):
    from cocoa_db.query.arm_motion import ArmMotionConfig

    p = viewer.planner
    arm = robot.manipulator("left_arm")
    q0 = p.q[list(arm.indices)]
    goal = np.asarray(robot.q_home)[list(arm.indices)]      # from the tuck to the working posture
    plan = p.arm_motion("left_arm", None, goal, config=ArmMotionConfig())
    m = Motion.from_arm_plan(plan, robot, arm.tool_frame)
    assert np.allclose(m.qs[0][list(arm.indices)], q0, atol=1e-6) and np.allclose(m.qs[-1][list(arm.indices)], goal, atol=1e-6)
    fk = p.T_world_base @ robot.frame_poses(m.qs[-1], [arm.tool_frame])[0]
    assert np.allclose(m.path_points[-1], fk[:3, 3])
    assert tuple(COLORS["robot"]) != tuple(COLORS["placement_robot"])


def test_follow_an_event_stream_draws_the_robot_and_the_commanded_ghost(viewer, robot):
    p = viewer.planner
    q1 = p.q.copy()
    q1[0] = 0.2                                   # the torso up 0.2 m
    q_cmd = q1.copy()
    q_cmd[0] = 0.3
    events = [{"type": "step_started", "label": "torso"},
              {"type": "joint_state", "t": 0.1, "q": q1.tolist()},
              {"type": "joint_state", "t": 0.2, "q": q1.tolist(), "base_pose": [2.0, 3.0, 0.5],
               "q_command": q_cmd.tolist(), "base_command": [2.1, 3.0, 0.5]},
              {"type": "end", "state": "done"}]
    viewer.follow(events).join(10)
    assert np.allclose(viewer.robot_view.q, q1)
    assert np.allclose(viewer.robot_view.T_world_base[:3, 3], [2.0, 3.0, 0.0])
    assert np.allclose(viewer.command_view.q, q_cmd) and np.allclose(viewer.command_view.T_world_base[0, 3], 2.1)


def test_choosing_the_other_arm_shows_its_map_or_none(viewer):
    left = viewer.reach.points_world.copy()
    viewer.set_arm("right_arm")          # the test databases hold no right-arm map
    assert viewer.arm == "right_arm" and viewer.reach is None and viewer.update_reachability() == 0
    viewer.set_arm("left_arm")
    assert np.allclose(viewer.reach.points_world, left)
    with pytest.raises(InvalidInput, match="arm"):
        viewer.set_arm("third_arm")
