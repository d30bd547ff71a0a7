"""IKTest statistics (OpenRAVE's definitions), the ik.<manip>.h5 store, the CLI."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
from click.testing import CliRunner

from cocoa_db import stores
from cocoa_db.errors import StaleDatabase
from cocoa_db.generators.ik import IKBuildConfig, build, run_iktest, sample_configurations


@pytest.fixture(scope="module")
def stats(left_arm):
    return run_iktest(left_arm, IKBuildConfig(samples=3000, chunk=1500), progress=False)


def test_sampling_follows_openrave(left_arm):
    q = sample_configurations(left_arm.lower, left_arm.upper, 20000, np.random.default_rng(0))
    assert np.all(q[0] == 0)
    lo = left_arm.lower * 0.9999 + 0.0001 * left_arm.upper
    hi = left_arm.lower * 0.0001 + 0.9999 * left_arm.upper
    assert np.all((q >= lo - 1e-15) & (q <= hi + 1e-15))
    special = np.isclose(q, 0) | np.isclose(np.abs(q), math.pi / 2) | np.isclose(q, lo) | np.isclose(q, hi)
    assert 0.18 < special[1:].mean() < 0.22
    assert np.isclose(q[:, 3], 0).mean() > 0.05      # straight elbows are sampled


def test_iktest_bars(stats):
    assert stats.solver == "analytic" and stats.samples == 3000 and stats.grid_size == 63
    assert stats.wrong == 0.0
    assert stats.success >= 0.999
    assert stats.missing <= 0.001
    assert stats.missing_grid <= 0.001
    assert stats.no_solution == 0.0
    # a straight elbow (q4 = 0, sampled ~6.7% of the time) leaves only q3 + q5 determined: the
    # strict comparison misses those; they are found along the self-motion
    assert 0.03 < stats.missing_strict < 0.12
    assert stats.max_error < 1e-8
    assert 2 < stats.solutions_per_pose <= 8


def test_iktest_numeric_small_arm(small_robot):
    arm = small_robot.manipulator("arm")
    st = run_iktest(arm, IKBuildConfig(kind="numeric", samples=300), progress=False)
    assert st.solver == "numeric" and st.free_index is None
    assert st.wrong == 0.0 and st.success >= 0.99
    assert st.missing_grid is None


def test_iktest_small_arm_is_solved_in_closed_form(small_robot):
    """The small test arm (three parallel axes, the last two meeting) gets the decomposition solver."""
    arm = small_robot.manipulator("arm")
    st = run_iktest(arm, IKBuildConfig(samples=300), progress=False)
    assert st.solver == "analytic"
    assert st.wrong == 0.0 and st.success >= 0.99


def test_store_roundtrip_and_stale(tmp_path, robot, left_arm, small_robot, monkeypatch):
    import cocoa_db.generators.ik as gen

    monkeypatch.setattr(gen, "run_iktest", lambda arm, cfg, progress=True: run_iktest(
        arm, IKBuildConfig(samples=200), progress=False))
    rep = build(IKBuildConfig(samples=200), tmp_path, robot=robot, progress=False)
    path = rep.path
    assert path.name == "ik.left_arm.h5" and path.exists() and rep.details.samples == 200
    db = stores.ik.open(path, left_arm)
    assert db.solver_kind == "analytic"
    assert db.stats["wrong"] == 0.0 and db.stats["samples"] == 200
    assert db.structure["shoulder_point_m"] == pytest.approx([0, 0, 0.26])
    assert len(db.free_grid) == 63 and db.config["free_inc"] == 0.1
    ik = db.solver(left_arm)
    T = left_arm.fk(np.zeros(7))
    assert len(ik.solve_one(T)) > 0
    with pytest.raises(StaleDatabase, match="cocoa-db build ik --manipulator arm"):
        stores.ik.open(path, small_robot.manipulator("arm"))


def test_cli(tmp_path):
    from cocoa_db.cli.main import cli

    r = CliRunner().invoke(cli, ["ik-test", "--manipulator", "left_arm", "--samples", "300", "--json"])
    assert r.exit_code == 0, r.output
    out = json.loads(r.output[r.output.index("{"):])
    assert out["wrong"] == 0.0 and out["success"] >= 0.99 and out["samples"] == 300
    r = CliRunner().invoke(cli, ["build", "ik", "--manipulator", "left_arm", "--out", str(tmp_path), "--samples", "100"])
    assert r.exit_code == 0, r.output
    assert (tmp_path / "ik.left_arm.h5").exists() and "success" in r.output
    r = CliRunner().invoke(cli, ["ik-test", "--manipulator", "left_arm", "--kind", "analytic", "--free-index", "1",
                                 "--samples", "10"])
    assert r.exit_code == 2 and "RobotModelError" in r.output
