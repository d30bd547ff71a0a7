"""Shared fixtures: the built-in robot and the small test arm, loaded once per session."""

from __future__ import annotations

import os
from pathlib import Path

import matplotlib
import pytest

matplotlib.use("Agg")
os.environ.setdefault("MPLBACKEND", "Agg")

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
