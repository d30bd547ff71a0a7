"""Shared fixtures: the built-in robot and the small test arm, loaded once per session."""

from __future__ import annotations

import os
from pathlib import Path

# As in the CLI: one BLAS thread per process (set before numpy loads); figures off-screen.
for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")
os.environ.setdefault("MPLBACKEND", "Agg")

import matplotlib  # noqa: E402
import pytest  # noqa: E402

matplotlib.use("Agg")

TEST_DATA = Path(__file__).resolve().parent / "data"


@pytest.fixture(scope="session")
def robot():
    from cocoa_db.robot import load_robot

    return load_robot()


@pytest.fixture(scope="session")
def left_arm(robot):
    return robot.manipulator("left_arm")


@pytest.fixture(scope="session")
def small_robot():
    from cocoa_db.robot import load_robot

    return load_robot(TEST_DATA / "small_arm.urdf", TEST_DATA / "small_arm.srdf")
