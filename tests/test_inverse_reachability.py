"""Inverse reachability: torso model, tilt classes, base offsets, query results re-checked by IK."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner
from scipy.spatial.transform import Rotation

from cocoa_db import stores
from cocoa_db.errors import InvalidInput, PlanningFailed, StaleDatabase
from cocoa_db.generators import inverse_reachability as gen
from cocoa_db.generators import reachability as rgen
from cocoa_db.query.reachability import InverseReachabilityMap
from cocoa_db.spatial import make_transforms, pose_errors, yaw_rotations


@pytest.fixture(scope="module")
def reach_store(tmp_path_factory, robot):
    """The 0.15 m reachability database (shared with tests/test_reachability.py in one session)."""
    path = tmp_path_factory.getbasetemp() / "shared-reachability-0.15" / "reachability.left_arm.h5"
    if not path.exists():
        path.parent.mkdir(exist_ok=True)
        rgen.build(rgen.ReachabilityConfig(xyz_delta=0.15), path, robot=robot, executor="processes", workers=2,
                   progress=False)
    return path


@pytest.fixture(scope="module")
def ir_store(reach_store, robot, tmp_path_factory):
    path = tmp_path_factory.mktemp("ir") / "inverse_reachability.left_arm.h5"
    rep = gen.build(gen.InverseReachabilityConfig(), path, reachability=reach_store, robot=robot, executor="serial",
                    progress=False)
    assert rep.counts["members"] > 0 and rep.counts["classes"] > 0
    return path


@pytest.fixture(scope="module")
def irmap(ir_store, robot):
    return InverseReachabilityMap.load(ir_store, robot=robot)


def _targets(irmap, arm, n, seed):
    """Reachable targets in front of the robot (FK of random torso + arm configurations),
    placed in the world by a random base pose."""
    rng = np.random.default_rng(seed)
    out = []
    while len(out) < n:
        t = rng.uniform(irmap.torso.lo, irmap.torso.hi)
        T = irmap.torso.T_base_mount(t) @ arm.fk(rng.uniform(arm.lower, arm.upper))
        if T[0, 3] > 0.45 and T[2, 3] > 0.3:
            T_world_base = make_transforms(yaw_rotations(rng.uniform(-np.pi, np.pi)), np.r_[rng.uniform(-3, 3, 2), 0.0])
            out.append(T_world_base @ T)
    return out


def test_torso_model_from_the_robot(robot, left_arm):
    tm = gen.torso_model(robot, left_arm, "torso_lift")
    assert (tm.lo, tm.hi) == (0.53, 0.93)
    np.testing.assert_allclose(tm.d, [0, 0, 1], atol=1e-12)
    for t in (0.53, 0.7, 0.93):
        q = np.array(robot.q_home)
        q[robot.active_joint_names.index("torso_lift")] = t
        np.testing.assert_allclose(tm.T_base_mount(t), robot.frame_poses(q, [left_arm.base_frame])[0], atol=1e-12)
    assert tm.T_base_mount(0.53)[2, 3] == pytest.approx(0.25 + 0.53)
    with pytest.raises(InvalidInput, match="torso_joint"):
        gen.torso_model(robot, left_arm, "no_such_joint")
    with pytest.raises(InvalidInput, match="is a joint of the arm"):
        gen.torso_model(robot, left_arm, "left_elbow")


def test_shared_reach_geometry(robot, left_arm, irmap):
    """cocoa_db.reach_geometry, which the generator and the query both use."""
    from cocoa_db import reach_geometry as rg

    assert stores.reachability.kinematics_hash(left_arm) == left_arm.kinematics_hash()
    ang = np.linspace(-4, 4, 9)
    np.testing.assert_allclose(yaw_rotations(ang), Rotation.from_euler("z", ang[:, None]).as_matrix(), atol=1e-15)
    R = Rotation.random(20, random_state=0).as_matrix()
    yaw = np.linspace(-3, 3, 20)
    np.testing.assert_allclose(rg.yaw_to_align(R, yaw_rotations(yaw) @ R), yaw, atol=1e-12)  # recovers a pure yaw
    np.testing.assert_array_equal(irmap.rotation_tilt_bin, gen.tilt_bins(gen.tilts(irmap.R), irmap.tilt_step))
    # another torso gives another store hash
    other = rg.TorsoModel("torso_lift", 0.5, 0.9, np.eye(3), np.zeros(3), np.array([0, 0, 1.0]))
    mount_hash = stores.inverse_reachability.mount_hash
    assert mount_hash(left_arm, other) != mount_hash(left_arm, rg.torso_model(robot, left_arm, "torso_lift"))


def test_tilt_bins_cover_the_sphere_and_ignore_yaw():
    rng = np.random.default_rng(0)
    Rs = Rotation.random(5000, random_state=1).as_matrix()
    v = gen.tilts(Rs)
    b = gen.tilt_bins(v, 0.15)
    n_phi, offsets = gen.tilt_rings(0.15)
    assert b.min() >= 0 and b.max() < offsets[-1]
    yawed = yaw_rotations(rng.uniform(-np.pi, np.pi, 5000)) @ Rs
    np.testing.assert_allclose(gen.tilts(yawed), v, atol=1e-12)
    np.testing.assert_array_equal(gen.tilt_bins(gen.tilts(yawed), 0.15), b)
    # bins are about tilt_step wide: members of a bin are within ~2 steps of each other
    for k in np.unique(b)[:50]:
        m = v[b == k]
        assert np.arccos(np.clip(m @ m.T, -1, 1)).max() < 2 * 0.15 * 1.5


def test_yaw_to_align_recovers_a_yaw():
    rng = np.random.default_rng(2)
    R = Rotation.random(100, random_state=3).as_matrix()
    a = rng.uniform(-np.pi, np.pi, 100)
    np.testing.assert_allclose(np.cos(gen.yaw_to_align(R, yaw_rotations(a) @ R) - a), 1.0, atol=1e-12)


def test_members_are_the_reachable_poses(ir_store, reach_store, irmap):
    """Each member maps back to a stored reachable pose: undo the base offset to get the tool
    position at the lowest torso, put it in the mount frame, find it in reachability_stats
    with the member's rotation."""
    with stores.open_store(ir_store) as s:
        members, rot, offsets, crot = s["members"], s["member_rotation"], s["class_offsets"], s["class_rotation"]
        assert s.dataset_attrs("members")["columns"] == gen.MEMBER_COLUMNS
    with stores.open_store(reach_store) as s:
        stats, quats = s["reachability_stats"], s["rotations"]
    assert offsets[-1] == len(members) == len(stats) and np.all(np.diff(offsets) > 0)
    lookup = {tuple(np.round(r[:7], 9)): r[7] for r in stats}
    tm = irmap.torso
    rng = np.random.default_rng(4)
    for i in rng.choice(len(members), 300, replace=False):
        x, y, delta, z0, w = members[i]
        c = np.searchsorted(offsets, i, side="right") - 1
        assert members[offsets[c], 4] >= w                      # best first within the class
        # base offset = -Rz(delta) @ tool_xy  =>  tool_xy = -Rz(delta)^T @ (x, y)
        txy = -yaw_rotations(delta)[:2, :2].T @ np.array([x, y])
        p_mount = tm.R.T @ (np.array([txy[0], txy[1], z0]) - tm.p0)
        key = tuple(np.round(np.r_[p_mount, quats[rot[i]]], 9))
        assert key in lookup, key
        # delta turns the member's rotation as close to the class reference as any yaw can
        R_i, ref = irmap.R[rot[i]], irmap.R[crot[c]]
        ang = lambda A: np.arccos(np.clip((np.trace(A.T @ ref) - 1) / 2, -1, 1))
        best = ang(yaw_rotations(delta) @ R_i)
        assert all(ang(yaw_rotations(a) @ R_i) >= best - 1e-9 for a in np.linspace(-np.pi, np.pi, 73))
        # members of a class share its height bin and tilt bin
        assert int(np.floor(z0 / irmap.height_step)) == irmap.class_height_bin[c]
        assert irmap.rotation_tilt_bin[rot[i]] == irmap.class_tilt_bin[c]


def test_best_base_pose_admits_ik(irmap, left_arm):
    """Most targets in front of the robot are solvable from the best base pose (checked by IK + FK)."""
    ik = left_arm.ik()
    ok = 0
    targets = _targets(irmap, left_arm, 40, seed=7)
    for T in targets:
        bp = irmap.base_poses(T, n=20)
        assert len(bp) <= 20 and bp.weights.sum() == pytest.approx(1.0)
        assert np.all(np.diff(bp.scores) <= 0)
        assert np.all((bp.poses[:, 3] >= irmap.torso.lo - 1e-9) & (bp.poses[:, 3] <= irmap.torso.hi + 1e-9))
        Tm = irmap.T_mount_tool(T, bp.best)
        res = ik.solve(Tm[None])
        if res.found[0]:
            q = res.solutions(0)
            dp, dr = pose_errors(left_arm.fk(q), Tm)
            ok += bool(((dp < 1e-6) & (dr < 1e-6) & left_arm.check_limits(q)).any())
    assert ok >= 0.85 * len(targets), ok


def test_returned_base_poses_put_the_stored_pose_on_the_target(irmap, left_arm, reach_store):
    """From each returned base pose the target, seen from the arm's mount, is a stored reachable
    position exactly (the torso gives the height) with a stored rotation at the reported error."""
    from cocoa_db.query.reachability import ReachabilityMap

    rm = ReachabilityMap.load(reach_store, arm=left_arm)
    for T in _targets(irmap, left_arm, 5, seed=11):
        bp = irmap.base_poses(T, n=30)
        for p, err, T_wb in zip(bp.poses, bp.rotation_error, bp.T_world_base):
            assert T_wb[2, 3] == 0.0
            Tm = irmap.T_mount_tool(T, p)                     # the target in the mount frame
            ijk = (Tm[:3, 3] - rm.origin) / rm.delta
            np.testing.assert_allclose(ijk, np.round(ijk), atol=1e-6)     # on a voxel centre
            near = rm.nearest_reachable(Tm, k=1, metres_per_radian=10.0)
            assert near.position_error[0] < 1e-6
            assert near.rotation_error[0] <= err + 1e-6


def test_query_errors(irmap):
    with pytest.raises(PlanningFailed) as e:
        irmap.base_poses(make_transforms(np.eye(3), np.array([0, 0, 5.0])))
    assert e.value.reason == "unreachable"
    with pytest.raises(InvalidInput, match="T_world_tool"):
        irmap.base_poses(np.zeros((3, 3)))
    with pytest.raises(InvalidInput, match="n must"):
        irmap.base_poses(np.eye(4), n=0)
    with pytest.raises(PlanningFailed):
        irmap.base_poses(make_transforms(np.eye(3), np.array([0, 0, 1.0])), max_rotation_error=1e-9)


def test_executors_give_the_same_store(tmp_path, reach_store, ir_store, robot):
    path = tmp_path / "ir2.h5"
    gen.build(gen.InverseReachabilityConfig(rotations_per_chunk=20), path, reachability=reach_store, robot=robot,
              executor="processes", workers=2, progress=False)
    with stores.open_store(ir_store) as a, stores.open_store(path) as b:
        assert a.names() == b.names()
        for n in a.names():
            assert a[n].tobytes() == b[n].tobytes(), n


def test_stale_sources_are_refused(tmp_path, reach_store, ir_store, robot, small_robot):
    with pytest.raises(StaleDatabase, match="rebuild with"):
        stores.open_store(ir_store, robot_hash="0" * 16)
    with pytest.raises(InvalidInput, match="torso_joint"):
        gen.build(gen.InverseReachabilityConfig(manipulator=small_robot.manipulator_names[0]), tmp_path / "x.h5",
                  reachability=reach_store, robot=small_robot, executor="serial", progress=False)
    name = small_robot.manipulator_names[0]
    with pytest.raises(StaleDatabase, match="another robot model"):
        gen.build(gen.InverseReachabilityConfig(manipulator=name, torso_joint=""), tmp_path / "x.h5",
                  reachability=reach_store, robot=small_robot, executor="serial", progress=False)
    with pytest.raises(StaleDatabase, match="expected 'cocoa-db/inverse-reachability'"):
        InverseReachabilityMap.load(reach_store)


def test_cli_build_inverse_reachability(tmp_path, reach_store):
    from cocoa_db.cli.main import cli

    res = CliRunner().invoke(cli, ["build", "inverse-reachability", "--out", str(tmp_path), "--reachability",
                                   str(reach_store), "--executor", "serial", "--quiet", "--json"])
    assert res.exit_code == 0, res.output
    summary = json.loads(res.output)
    assert summary["members"] > 0
    res = CliRunner().invoke(cli, ["verify", "--robot", summary["path"]])
    assert res.exit_code == 0 and "robot hash matches" in res.output


def test_reachability_counted_with_other_link_geometry_is_stale(tmp_path, reach_store):
    """Same kinematics, a thicker forearm: the self-collision tables the counts used no longer
    hold, so the inverse reachability build refuses the store."""
    from cocoa_db.robot import load_robot
    from cocoa_db.robot.loader import DEFAULT_SRDF, DEFAULT_URDF

    text = Path(DEFAULT_URDF).read_text()
    i = text.index('<link name="left_forearm_link"')
    j = text.index("</link>", i)
    thick = text[:i] + text[i:j].replace('cylinder radius="0.03"', 'cylinder radius="0.05"') + text[j:]
    assert thick != text
    urdf = tmp_path / "cocoa.urdf"
    urdf.write_text(thick)
    other = load_robot(urdf, DEFAULT_SRDF)
    assert other.manipulator("left_arm").kinematics_hash() == stores.reachability.kinematics_hash(other.manipulator("left_arm"))
    with pytest.raises(StaleDatabase, match="self-collision tables"):
        gen.build(gen.InverseReachabilityConfig(), tmp_path / "ir.h5", reachability=reach_store, robot=other,
                  executor="serial", progress=False)
