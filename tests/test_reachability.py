"""Kinematic reachability: grid, pruning, counts re-checked by FK and numeric IK, executors
byte for byte, SIGKILL + resume, the query API, the CLI."""

from __future__ import annotations

import dataclasses
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner

from cocoa_db import stores
from cocoa_db.errors import CorruptDatabase, InvalidInput, StaleDatabase
from cocoa_db.generators import reachability as gen
from cocoa_db.query.reachability import ReachabilityMap
from cocoa_db.spatial import make_transforms, pose_errors, rows_to_transforms

COARSE = dict(xyz_delta=0.25, poses_per_chunk=3000)   # ~30k poses: a second to build
MEDIUM = dict(xyz_delta=0.15)


def _datasets(path):
    with stores.open_store(path) as s:
        return {n: s[n] for n in s.names()}


def _same(a, b):
    assert a.keys() == b.keys()
    for n in a:
        assert a[n].dtype == b[n].dtype and a[n].shape == b[n].shape and a[n].tobytes() == b[n].tobytes(), n


@pytest.fixture(scope="module")
def coarse(tmp_path_factory, robot):
    path = tmp_path_factory.mktemp("reach") / "coarse.h5"
    gen.build(gen.ReachabilityConfig(**COARSE), path, robot=robot, executor="serial", progress=False)
    return path


def shared_medium(tmp_path_factory, robot) -> Path:
    """The 0.15 m database, built once per session (tests/test_inverse_reachability.py uses it too)."""
    path = tmp_path_factory.getbasetemp() / "shared-reachability-0.15" / "reachability.left_arm.h5"
    if not path.exists():
        path.parent.mkdir(exist_ok=True)
        gen.build(gen.ReachabilityConfig(**MEDIUM), path, robot=robot, executor="processes", workers=2, progress=False)
    return path


@pytest.fixture(scope="module")
def medium(tmp_path_factory, robot):
    path = shared_medium(tmp_path_factory, robot)
    with stores.open_store(path) as s:
        assert s.attrs["poses"]["reachable"] > 1000
    return path


@pytest.fixture(scope="module")
def rmap(medium, left_arm):
    return ReachabilityMap.load(medium, arm=left_arm)


# --- geometry -----------------------------------------------------------------------------
def test_grid_is_openrave_s(left_arm):
    g = gen.make_grid(left_arm, 0.04)
    assert g.K % 2 == 1
    np.testing.assert_allclose(g.origin + g.delta * (g.K // 2), left_arm.anchor_points()[0])
    assert g.radius == pytest.approx(left_arm.chain_length() + 0.04 * np.sqrt(3) * 1.05)
    assert g.K == 2 * int(np.floor(g.radius / 0.04)) + 1


def test_pruning_is_a_necessary_condition(left_arm):
    """Every configuration's tool pose passes both prune tests, and the bounds are tight."""
    p = gen.prune_geometry(left_arm)
    assert p.wrist_in_tool is not None
    rng = np.random.default_rng(3)
    qs = rng.uniform(left_arm.lower, left_arm.upper, size=(20000, left_arm.dof))
    T = left_arm.fk(qs)
    d_tool = np.linalg.norm(T[:, :3, 3] - p.shoulder, axis=1)
    W = T[:, :3, 3] + np.einsum("nij,j->ni", T[:, :3, :3], p.wrist_in_tool)
    d_wrist = np.linalg.norm(W - p.shoulder, axis=1)
    assert d_tool.max() <= p.reach + 1e-9
    assert d_wrist.min() >= p.wrist_min and d_wrist.max() <= p.wrist_max
    # tight: straight arm and the elbow at its limit
    q = np.zeros(left_arm.dof)
    T0 = left_arm.fk(q)
    assert np.linalg.norm(T0[:3, 3] - p.shoulder) == pytest.approx(p.reach, abs=1e-9)
    e = 3                                  # the elbow (CoCoA joint 4): bent to its limit
    q[e] = left_arm.lower[e]
    Te = left_arm.fk(q)
    We = Te[:3, 3] + Te[:3, :3] @ p.wrist_in_tool
    assert np.linalg.norm(We - p.shoulder) == pytest.approx(p.wrist_min, abs=1e-5)


def test_no_wrist_pruning_without_a_spherical_wrist(small_robot):
    name = small_robot.manipulator_names[0]
    p = gen.prune_geometry(small_robot.manipulator(name))
    assert p.wrist_in_tool is None and p.wrist_max == np.inf


def test_manipulability_matches_pinocchio(robot, left_arm):
    import pinocchio as pin

    rng = np.random.default_rng(0)
    qs = rng.uniform(left_arm.lower, left_arm.upper, size=(5, left_arm.dof))
    ours = gen.manipulability(left_arm.chain, qs)
    fid = robot.model.getFrameId(left_arm.tool_frame)
    bid = robot.model.getFrameId(left_arm.base_frame)
    for q_arm, w in zip(qs, ours):
        q = robot.to_pinocchio(left_arm.full_configuration(q_arm))
        pin.computeJointJacobians(robot.model, robot.data, q)
        pin.framesForwardKinematics(robot.model, robot.data, q)
        J = pin.getFrameJacobian(robot.model, robot.data, fid, pin.LOCAL_WORLD_ALIGNED)
        cols = [robot.model.joints[robot.model.getJointId(j)].idx_v for j in left_arm.joint_names]
        R_base = robot.data.oMf[bid].rotation
        Jb = np.vstack([R_base.T @ J[:3, cols], R_base.T @ J[3:, cols]])
        assert w == pytest.approx(np.sqrt(np.linalg.det(Jb @ Jb.T)), rel=1e-8, abs=1e-12)



def test_manipulability_kernel_equals_numpy(left_arm, small_robot):
    """The compiled Yoshikawa loop against the numpy reference, on random configurations and on
    singular ones (straight elbow, wrist axes in line: both are rounding noise near 0 there),
    for CoCoA's arm and a second chain."""
    if gen._YOSHIKAWA is None:
        pytest.skip("numba is off (COCOA_DB_NUMBA=0) or missing: manipulability runs the numpy path")
    rng = np.random.default_rng(3)
    for arm in (left_arm, small_robot.manipulator(small_robot.manipulator_names[0])):
        qs = rng.uniform(np.maximum(arm.lower, -np.pi), np.minimum(arm.upper, np.pi), size=(400, arm.dof))
        qs[:20, min(3, arm.dof - 1)] = 0.0
        qs[20:40, arm.dof - 2] = 0.0
        ours, ref = gen.manipulability(arm.chain, qs), gen.manipulability_numpy(arm.chain, qs)
        assert ref.max() > 1e-3
        np.testing.assert_allclose(ours, ref, rtol=1e-7, atol=1e-8)
    prismatic = np.array(left_arm.chain.prismatic, dtype=bool)   # the prismatic branches (no stock arm has one)
    prismatic[[1, 4]] = True
    sliding = dataclasses.replace(left_arm.chain, prismatic=prismatic)
    qs = rng.uniform(-0.5, 0.5, size=(200, left_arm.dof))
    ours, ref = gen.manipulability(sliding, qs), gen.manipulability_numpy(sliding, qs)
    assert ref.max() > 1e-4 and not np.allclose(ref, gen.manipulability_numpy(left_arm.chain, qs))
    np.testing.assert_allclose(ours, ref, rtol=1e-7, atol=1e-10)

# --- the database -------------------------------------------------------------------------
def test_datasets_are_consistent(medium, left_arm):
    d = _datasets(medium)
    K = int(d["grid_shape"][0])
    R = len(d["rotations"])
    assert R == 72 and d["reachability"].shape == (K, K, K) == d["density"].shape == d["manipulability"].shape
    counts = d["voxel_counts"].astype(float)
    vox = d["voxel_index"]
    assert np.all(np.diff(vox) > 0)
    np.testing.assert_allclose(d["reachability"].ravel()[vox], (counts > 0).mean(axis=1))
    np.testing.assert_allclose(d["density"].ravel()[vox], counts.mean(axis=1))
    others = np.setdiff1d(np.arange(K ** 3), vox)
    assert not d["reachability"].ravel()[others].any()
    stats = d["reachability_stats"]
    assert stats.shape == (np.count_nonzero(counts), 8)
    np.testing.assert_array_equal(np.sort(stats[:, 7]), np.sort(counts[counts > 0]))
    P = stats[:, :3]
    p = gen.prune_geometry(left_arm)
    assert np.linalg.norm(P - p.shoulder, axis=1).max() <= p.reach + 1e-9
    np.testing.assert_allclose(np.linalg.norm(stats[:, 3:7], axis=1), 1.0, atol=1e-12)
    assert (d["manipulability"].ravel()[vox][counts.max(axis=1) > 0] > 0).all()
    with stores.open_store(medium) as s:
        assert s.dataset_attrs("reachability_stats")["columns"] == stores.reachability.STATS_COLUMNS
        assert s.attrs["frame"] == "left_arm_mount"


def test_stored_counts_are_real_ik_solutions(medium, robot, left_arm):
    """Re-solve a sample of stored poses: every solution checked by FK and limits; the count is
    that of the solutions free of the arm's own collisions, which coal confirms."""
    from cocoa_db.collision import CollisionChecker
    from cocoa_db.self_collision import arm_self_collision

    stats = _datasets(medium)["reachability_stats"]
    with stores.open_store(medium) as s:
        summary = s.attrs["self_collision"]
    table = arm_self_collision(robot, left_arm, summary["step_rad"])
    assert summary["digest"] == table.digest()
    rng = np.random.default_rng(1)
    rows = stats[rng.choice(len(stats), 60, replace=False)]
    Ts = rows_to_transforms(rows[:, :7])
    res = left_arm.ik().solve(Ts)
    checker = CollisionChecker(robot)
    folded = 0
    for i, T in enumerate(Ts):
        q = res.solutions(i)
        dp, dr = pose_errors(left_arm.fk(q), T)
        assert dp.max() < 1e-6 and dr.max() < 1e-6 and left_arm.check_limits(q).all()
        free = q[table.free(q)]
        assert len(free) == rows[i, 7]
        folded += len(q) - len(free)
        # the counted solutions do not collide in the tabulated pairs (coal, whole model)
        for qf in free[:3]:
            hit = set(checker.colliding_pairs(left_arm.full_configuration(qf, robot.q_home)))
            assert not hit & {t.geometries for t in table.tables}
    assert folded > 0     # the filter did remove solutions


def test_without_self_collision_every_solution_counts(coarse, robot, left_arm, tmp_path):
    path = tmp_path / "all.h5"
    gen.build(gen.ReachabilityConfig(**COARSE, self_collision=False), path, robot=robot, executor="serial",
              progress=False)
    every, free = _datasets(path)["voxel_counts"], _datasets(coarse)["voxel_counts"]
    assert (every >= free).all() and (every > free).any()
    with stores.open_store(path) as s:
        assert "self_collision" not in s.attrs
    rows = _datasets(path)["reachability_stats"][:50]
    np.testing.assert_array_equal(left_arm.ik().count_solutions(rows_to_transforms(rows[:, :7])), rows[:, 7])


def test_independent_numeric_ik_agrees(rmap, left_arm):
    rng = np.random.default_rng(2)
    num = left_arm.ik(kind="numeric")
    stored = rmap.stats[rng.choice(len(rmap.stats), 40, replace=False)]
    assert num.solve(rows_to_transforms(stored[:, :7])).found.all()
    # in-sphere grid poses that are not stored (pruned ones included)
    K = rmap.shape[0]
    flat = rng.integers(0, K ** 3, 4000)
    ijk = np.stack(np.unravel_index(flat, (K,) * 3), axis=1)
    P = rmap.origin + rmap.delta * ijk
    g = gen.make_grid(left_arm, rmap.delta)
    P = P[np.linalg.norm(P - g.centre, axis=1) < g.radius]
    r = rng.integers(0, len(rmap.rotations), len(P))
    from scipy.spatial.transform import Rotation

    Ts = make_transforms(Rotation.from_quat(rmap.rotations[r]).as_matrix(), P)
    Ts = Ts[rmap.solution_counts(Ts) == 0][:40]
    assert len(Ts) == 40
    # a solution the numeric IK finds there must fold the arm (the database counts only free ones)
    from cocoa_db.self_collision import arm_self_collision

    free = arm_self_collision(left_arm.robot, left_arm).free
    assert (num.count_solutions(Ts, accept=free) > 0).sum() <= 1


@pytest.fixture(scope="module")
def coarse_reference(coarse):
    return _datasets(coarse)


@pytest.mark.parametrize("executor,workers", [("processes", 1), ("processes", 2)])
def test_processes_write_the_same_datasets(tmp_path, robot, coarse_reference, executor, workers):
    path = tmp_path / "p.h5"
    gen.build(gen.ReachabilityConfig(**COARSE), path, robot=robot, executor=executor, workers=workers, progress=False)
    _same(_datasets(path), coarse_reference)


def test_dask_writes_the_same_datasets(tmp_path, robot, coarse_reference):
    distributed = pytest.importorskip("distributed")
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=False, dashboard_address=None) as cl, \
            distributed.Client(cl) as client:
        path = tmp_path / "d.h5"
        rep = gen.build(gen.ReachabilityConfig(**COARSE), path, robot=robot, executor="dask", scheduler=client,
                        progress=False)
        assert rep.job.executor == "dask"
    _same(_datasets(path), coarse_reference)


def test_chunking_does_not_change_the_datasets(tmp_path, robot, coarse_reference):
    path = tmp_path / "c.h5"
    gen.build(gen.ReachabilityConfig(**dict(COARSE, poses_per_chunk=20000)), path, robot=robot, executor="serial",
              progress=False)
    _same(_datasets(path), coarse_reference)


def test_sigkill_halfway_and_resume_from_the_cli(tmp_path, coarse_reference):
    out = tmp_path / "out"
    cmd = [sys.executable, "-m", "cocoa_db.cli.main", "build", "reachability", "--out", str(out),
           "--xyz-delta", str(COARSE["xyz_delta"]), "--poses-per-chunk", str(COARSE["poses_per_chunk"]),
           "--workers", "2"]
    env = dict(os.environ, COCOA_DB_PROGRESS_INTERVAL="0")
    proc = subprocess.Popen(cmd, stderr=subprocess.PIPE, stdout=subprocess.DEVNULL, text=True, env=env)
    total = None
    for line in proc.stderr:
        if line.startswith("reachability left_arm:"):
            done, total = (int(x) for x in line.split()[2].split("/"))
            if done >= total // 2 and done > 0:
                break
    proc.kill()
    proc.wait(timeout=10)
    proc.stderr.close()
    path = gen.path(out, "left_arm")
    assert total and total >= 6
    assert not path.exists() and stores.partial_path(path).exists()
    res = subprocess.run(cmd + ["--resume", "--json"], capture_output=True, text=True, env=env, timeout=120)
    assert res.returncode == 0, res.stderr
    summary = json.loads(res.stdout)
    assert 0 < summary["resumed_chunks"] < total
    _same(_datasets(path), coarse_reference)


def test_ctrl_c_from_the_cli_leaves_a_partial_and_says_how_to_resume(tmp_path):
    out = tmp_path / "out"
    code = ("import signal, sys; signal.signal(signal.SIGINT, signal.default_int_handler); "
            "from cocoa_db.cli.main import cli; sys.argv[0] = 'cocoa-db'; cli()")
    cmd = [sys.executable, "-c", code, "build", "reachability", "--out", str(out), "--xyz-delta",
           str(COARSE["xyz_delta"]), "--poses-per-chunk", str(COARSE["poses_per_chunk"]), "--workers", "2"]
    env = dict(os.environ, COCOA_DB_PROGRESS_INTERVAL="0")
    proc = subprocess.Popen(cmd, stderr=subprocess.PIPE, stdout=subprocess.DEVNULL, text=True, env=env,
                            start_new_session=True)
    for line in proc.stderr:
        if line.startswith("reachability left_arm:") and int(line.split()[2].split("/")[0]) >= 2:
            break
    os.killpg(proc.pid, signal.SIGINT)          # Ctrl-C reaches the driver and its workers
    err = proc.stderr.read()
    proc.wait(timeout=30)
    assert proc.returncode == 130, err
    assert "--resume" in err and "interrupted" in err
    path = gen.path(out, "left_arm")
    assert stores.partial_path(path).exists() and not path.exists()
    hdr = _partial_header(path)
    w = stores.create(path, resume=True, format=stores.reachability.FORMAT, format_version=stores.reachability.FORMAT_VERSION,
                     robot_hash=hdr["robot_hash"], manipulator="left_arm", config=hdr["config"],
                     generator_version=gen.GENERATOR_VERSION)
    assert len(w.done_chunks()) >= 2
    w.close()


def _partial_header(path):
    import h5py

    with h5py.File(stores.partial_path(path), "r") as f:
        return {"robot_hash": str(f.attrs["robot_hash"]), "config": json.loads(f.attrs["config"])}


# --- queries ------------------------------------------------------------------------------
def test_reachability_at_points_batched(rmap):
    K = rmap.shape[0]
    rng = np.random.default_rng(4)
    ijk = rng.integers(0, K, size=(2, 3, 3))
    P = rmap.origin + rmap.delta * ijk + rng.uniform(-0.4, 0.4, size=ijk.shape) * rmap.delta
    got = rmap.reachability_at(P)
    assert got.shape == (2, 3)
    for idx in np.ndindex(2, 3):
        assert got[idx] == rmap.reachability[tuple(ijk[idx])]
        assert rmap.reachability_at(P[idx]) == got[idx]
    assert rmap.reachability_at([10.0, 0, 0]) == 0.0
    assert rmap.density_at(P).shape == (2, 3) and rmap.manipulability_at(P).shape == (2, 3)
    assert rmap.reachability_at(np.zeros((0, 3))).shape == (0,)


def test_is_reachable_and_counts_of_stored_poses(rmap, left_arm):
    rng = np.random.default_rng(5)
    rows = rmap.stats[rng.choice(len(rmap.stats), 200, replace=False)]
    np.testing.assert_array_equal(rmap.solution_counts(rows[:, :7]), rows[:, 7])
    assert rmap.is_reachable(rows_to_transforms(rows[:, :7])).all()
    flipped = rows[:, :7].copy()
    flipped[:, 3:] *= -1                                   # -q is the same rotation
    np.testing.assert_array_equal(rmap.solution_counts(flipped), rows[:, 7])
    assert rmap.is_reachable(rows[:, :7].reshape(10, 20, 7)).shape == (10, 20)
    far = rows[:5, :7].copy()
    far[:, 0] += 5.0
    assert not rmap.is_reachable(far).any()


def test_nearest_reachable_against_brute_force(rmap):
    rng = np.random.default_rng(6)
    rows = rmap.stats[rng.choice(len(rmap.stats), 20, replace=False)]
    near = rmap.nearest_reachable(rows[:, :7], k=1)
    np.testing.assert_array_equal(near.rows[:, 0], rows)
    assert np.allclose(near.distance[:, 0], 0.0)
    # perturbed queries, with the quaternion sign flipped for half of them
    q = rows[:, :7].copy()
    q[:, :3] += rng.normal(scale=0.05, size=(20, 3))
    from scipy.spatial.transform import Rotation

    q[:, 3:] = (Rotation.from_rotvec(rng.normal(scale=0.3, size=(20, 3))) * Rotation.from_quat(q[:, 3:])).as_quat()
    q[::2, 3:] *= -1
    got = rmap.nearest_reachable(q, k=3, metres_per_radian=0.25)
    S = rmap.stats
    for i in range(20):
        chord = np.minimum(np.linalg.norm(S[:, 3:7] - q[i, 3:], axis=1), np.linalg.norm(S[:, 3:7] + q[i, 3:], axis=1))
        d = np.sqrt(np.sum((S[:, :3] - q[i, :3]) ** 2, axis=1) + (0.5 * chord) ** 2)
        np.testing.assert_allclose(got.distance[i], np.sort(d)[:3], atol=1e-12)
        assert set(got.index[i]) == set(np.argsort(d)[:3]) or np.allclose(np.sort(d)[:3], got.distance[i])
    assert got.rows.shape == (20, 3, 8) and got.rotation_error.shape == (20, 3)
    assert np.all(np.diff(got.distance, axis=1) >= 0)


def test_query_input_errors(rmap):
    with pytest.raises(InvalidInput, match="points"):
        rmap.reachability_at(np.zeros((3, 2)))
    with pytest.raises(InvalidInput, match="Ts_base_tool"):
        rmap.is_reachable(np.zeros((3, 5)))
    bad = np.eye(4)
    bad[0, 0] = 2.0
    with pytest.raises(InvalidInput, match="rigid"):
        rmap.is_reachable(bad)
    with pytest.raises(InvalidInput, match="k must"):
        rmap.nearest_reachable(np.eye(4), k=0)


def test_stale_and_wrong_format(medium, small_robot, robot, tmp_path):
    other = small_robot.manipulator(small_robot.manipulator_names[0])
    with pytest.raises(StaleDatabase, match="cocoa-db build reachability --manipulator left_arm"):
        ReachabilityMap.load(medium, arm=other)
    with pytest.raises(InvalidInput, match="right_arm"):
        ReachabilityMap.load(medium, arm=robot.manipulator("right_arm"))   # same kinematics, other arm
    fake = tmp_path / "fake.h5"
    w = stores.create(fake, format="cocoa-db/ik", format_version=1, robot_hash="x", manipulator="left_arm",
                     config={}, generator_version="1")
    w.commit()
    with pytest.raises(StaleDatabase, match="expected 'cocoa-db/reachability'"):
        ReachabilityMap.load(fake)


def test_config_validation():
    with pytest.raises(InvalidInput, match="xyz_delta"):
        gen.ReachabilityConfig(xyz_delta=0)
    with pytest.raises(InvalidInput, match="rotation_level"):
        gen.ReachabilityConfig(rotation_level=7)
    with pytest.raises(InvalidInput, match="ik_kind"):
        gen.ReachabilityConfig(ik_kind="fast")


# --- CLI ----------------------------------------------------------------------------------
def test_cli_build_info_verify_plot(tmp_path):
    from cocoa_db.cli.main import cli

    r = CliRunner()
    out = tmp_path / "db"
    res = r.invoke(cli, ["build", "reachability", "--out", str(out), "--xyz-delta", "0.3", "--executor", "serial",
                         "--quiet", "--json"])
    assert res.exit_code == 0, res.output
    path = Path(json.loads(res.output)["path"])
    res = r.invoke(cli, ["info", str(path), "--json"])
    assert res.exit_code == 0 and json.loads(res.output)["format"] == "cocoa-db/reachability"
    res = r.invoke(cli, ["info", str(path)])
    assert "reachability_stats" in res.output and "[x y z qx qy qz qw count]" in res.output
    res = r.invoke(cli, ["verify", "--robot", str(path)])
    assert res.exit_code == 0 and "robot hash matches" in res.output
    png = tmp_path / "slice.png"
    res = r.invoke(cli, ["plot", "reachability", str(path), "--z", "1.0", "-o", str(png)])
    assert res.exit_code == 0, res.output
    assert png.stat().st_size > 10_000 and png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    res = r.invoke(cli, ["plot", "reachability", str(path), "--z", "9.0", "-o", str(png)])
    assert res.exit_code == 2 and "--z must lie in" in res.output
    # a flipped byte in the stats is reported, with exit code 2
    with __import__("h5py").File(path, "r") as f:
        info = f["reachability_stats"].id.get_chunk_info(0)
    with open(path, "r+b") as fh:
        fh.seek(info.byte_offset + info.size // 2)
        b = fh.read(1)
        fh.seek(info.byte_offset + info.size // 2)
        fh.write(bytes([b[0] ^ 0xFF]))
    res = r.invoke(cli, ["verify", str(path)])
    assert res.exit_code == 2 and "CorruptDatabase" in res.output


def test_manipulability_picks_equal_the_per_voxel_rule():
    """The vectorised choice of manipulability rotations is the per-voxel rule it replaced:
    ``round(linspace(0, n - 1, min(m, n)))`` of each voxel's n reachable rotations, once each."""
    from cocoa_db.generators.reachability import _manipulability_picks

    rng = np.random.default_rng(4)
    for _ in range(100):
        V, R, m = int(rng.integers(1, 30)), int(rng.integers(1, 80)), int(rng.integers(1, 9))
        counts = (rng.random((V, R)) < rng.random()) * rng.integers(1, 5, (V, R))
        ref_v, ref_r = [], []
        for k in range(V):
            rr = np.flatnonzero(counts[k])
            if len(rr):
                pick = rr[np.unique(np.linspace(0, len(rr) - 1, min(m, len(rr))).round().astype(int))]
                ref_v += [k] * len(pick)
                ref_r += list(pick)
        sv, sr = _manipulability_picks(counts, m)
        assert sv.tolist() == ref_v and sr.tolist() == ref_r


def test_work_reports_progress_in_poses_and_small_builds_are_split(robot, monkeypatch):
    """Issue 18 item 9: a chunk reports the poses done as its IK batches finish (cumulative,
    ending at the chunk's weight), and a build of few voxels still gets MIN_CHUNKS chunks."""
    from cocoa_db import jobs

    arm = robot.manipulator("left_arm")
    cfg = gen.ReachabilityConfig(xyz_delta=0.25)
    chunks = gen.plan(arm, cfg)
    voxels = sum(len(c.payload["voxels"]) for c in chunks)
    assert len(chunks) >= min(gen.MIN_CHUNKS, voxels) and voxels * 72 <= cfg.poses_per_chunk * 3
    seen = []
    monkeypatch.setattr(jobs, "report_progress", seen.append)
    c = max(chunks, key=lambda c: c.weight)
    gen.work(jobs.Chunk(c.id, c.seed, dict(c.payload, ik_batch=100), c.weight))
    assert len(seen) >= 2 and seen == sorted(seen) and seen[-1] == c.weight


def test_compiled_staged_count_equals_the_numpy_filter(robot, left_arm):
    """count_solutions(accept=ArmSelfCollision) (the tables applied stage by stage, the wrist
    in cocoa_db.ik.wrist_count) equals the numpy path (every joint vector, then the filter) on
    the build's grid poses and on FK poses with a straight elbow, a wrist singularity and a
    free joint at its limit."""
    from cocoa_db.ik import wrist_count
    from cocoa_db.self_collision import arm_self_collision

    if wrist_count.kernel() is None:
        pytest.skip("numba missing or COCOA_DB_NUMBA=0: only the numpy path runs")
    sc = arm_self_collision(robot, left_arm, 0.02)
    solver = left_arm.ik(kind="analytic", free_inc=0.1)
    rng = np.random.default_rng(3)
    chunks = gen.plan(left_arm, gen.ReachabilityConfig(xyz_delta=0.06))
    chunk = chunks[len(chunks) // 2]
    P = gen._grid_from(chunk.payload).centres(chunk.payload["voxels"])
    from scipy.spatial.transform import Rotation

    from cocoa_db.spatial import hopf_rotation_grid

    Rs = Rotation.from_quat(hopf_rotation_grid(0)).as_matrix()
    v, r = rng.integers(0, len(P), 3000), rng.integers(0, len(Rs), 3000)
    q = rng.uniform(left_arm.lower, left_arm.upper, (400, 7))
    q[:100, 3] = 0.0              # straight elbow
    q[100:200, 5] = 0.0           # wrist axes in line
    q[200:260, 0] = left_arm.upper[0]
    Ts = np.concatenate([make_transforms(Rs[r], P[v]), left_arm.fk(q)])
    ref = solver.count_solutions(Ts, accept=sc.free)
    got = solver.count_solutions(Ts, accept=sc)       # the free grid: the loop makes the candidates
    assert solver._staged_cache is not None and solver._staged_cache[0] is sc
    assert ref.sum() > 1000 and ref[3000:].sum() > 100 and np.array_equal(got, ref)
    # free values per pose: numpy makes the candidates, the other loop takes them
    fv = rng.uniform(left_arm.lower[0], left_arm.upper[0], (len(Ts), 6))
    ref = solver.count_solutions(Ts, free_values=fv, accept=sc.free)
    assert ref.sum() > 100 and np.array_equal(solver.count_solutions(Ts, free_values=fv, accept=sc), ref)
