"""The Bowden-cable joint mechanics and the gain rule."""

from __future__ import annotations

import math

import numpy as np
import pytest

from cocoa_db.control.joint_plant import (
    CABLE_LEVER,
    CABLE_STIFFNESS_AT_TOOL,
    JointPlant,
    JointPlantConfig,
    default_plant_config,
    tune_gains,
)
from cocoa_db.errors import InvalidInput
from cocoa_db import accel as _accel


def test_parameters_from_chapter_2():
    c = default_plant_config("bowden")
    assert c.gear_ratio == 74.0
    assert c.encoder_cpr == 2000
    assert c.joint_sensor_resolution == pytest.approx(math.radians(0.07))
    assert c.rated_torque * c.gear_ratio == pytest.approx(14.06, abs=0.01)  # 190 mNm x 74 ~ 14 Nm (Section 2.1.2)
    assert c.stiffness == pytest.approx(CABLE_STIFFNESS_AT_TOOL * CABLE_LEVER**2)
    assert CABLE_LEVER == pytest.approx(0.645)
    # motor-side resolution at the joint: Table 1 gives 0.0025 deg
    assert math.degrees(1.0 / c.counts_per_unit) == pytest.approx(0.0025, abs=2e-4)


def test_config_validation():
    with pytest.raises(InvalidInput, match="stiffness"):
        JointPlantConfig(stiffness=0.0)
    with pytest.raises(InvalidInput, match="backlash"):
        JointPlantConfig(backlash=-1.0)
    with pytest.raises(InvalidInput, match="finite"):
        JointPlantConfig(load_inertia=float("nan"))
    with pytest.raises(InvalidInput, match="kind"):
        default_plant_config("hydraulic")
    with pytest.raises(InvalidInput, match="bandwidth"):
        tune_gains(JointPlantConfig(), 0.0)
    with pytest.raises(InvalidInput, match="substeps"):
        JointPlant([JointPlantConfig()], substeps=0)


@pytest.mark.parametrize("use_kernel", [False, True])
def test_static_deflection_is_load_over_stiffness_plus_half_backlash(use_kernel):
    if use_kernel and not _accel.ENABLED:
        pytest.skip("numba not installed (or COCOA_DB_NUMBA=0)")
    c = JointPlantConfig(joint_coulomb=0.0, motor_coulomb=0.0)
    plant = JointPlant([c, c.with_(backlash=0.0)], substeps=4)
    plant.use_kernel = use_kernel
    load = 3.0
    plant.external_torque[:] = load
    # the motor holds its position (a very stiff position servo on the motor side)
    for _ in range(20000):
        tau = -2000.0 * plant.q_motor - 20.0 * plant.w_motor
        plant.step(tau / c.gear_ratio, 1e-3)
    deflection = plant.q_motor - plant.q_joint
    assert deflection[0] == pytest.approx(load / c.stiffness + c.backlash / 2, rel=1e-3)
    assert deflection[1] == pytest.approx(load / c.stiffness, rel=1e-3)


def test_backlash_dead_band_and_coulomb_stiction():
    c = JointPlantConfig(joint_coulomb=0.5)
    plant = JointPlant([c])
    # inside the dead band the joint does not move at all
    plant.q_motor[:] = 0.4 * c.backlash
    for _ in range(100):
        plant.step(np.zeros(1), 1e-3)
    assert plant.q_joint[0] == 0.0 and plant.w_joint[0] == 0.0
    # a load below the Coulomb level does not move the free joint either (stiction)
    plant2 = JointPlant([c.with_(backlash=0.0)])
    plant2.external_torque[:] = 0.3
    for _ in range(100):
        plant2.step(np.zeros(1), 1e-3)
    assert np.all(plant2.state == 0.0)


def test_encoders_quantise():
    c = JointPlantConfig()
    plant = JointPlant([c], q0=[0.123456])
    assert plant.motor_counts()[0] == math.floor(0.123456 * c.counts_per_unit)
    assert plant.joint_counts()[0] == math.floor(0.123456 / math.radians(0.07))
    no_sensor = JointPlant([default_plant_config("torso")], q0=[0.6])
    assert no_sensor.joint_counts()[0] == 0


def test_torso_starts_in_equilibrium_against_gravity():
    plant = JointPlant([default_plant_config("torso")], q0=[0.7])
    c = default_plant_config("torso")
    hold = c.load_torque / c.gear_ratio  # the motor torque that holds the load
    for _ in range(2000):
        plant.step(np.array([hold]), 1e-3)
    assert abs(plant.q_joint[0] - 0.7) < 1e-4


@pytest.mark.skipif(not _accel.ENABLED, reason="numba not installed (or COCOA_DB_NUMBA=0): only the numpy path exists")
def test_compiled_plant_matches_numpy():
    cfgs = [default_plant_config(k) for k in ("bowden", "torso", "wheel_steer", "wheel_drive")] * 3
    q0 = np.tile([0.1, 0.6, -0.2, 3.0], 3)
    a, b = JointPlant(cfgs, q0, substeps=2), JointPlant(cfgs, q0, substeps=2)
    b.use_kernel = False
    rng = np.random.default_rng(3)
    torque = np.zeros(len(cfgs))
    for _ in range(3000):
        torque = 0.9 * torque + rng.normal(0.0, 0.02, len(cfgs))
        a.step(torque, 1e-3)
        b.step(torque, 1e-3)
    np.testing.assert_allclose(a.state, b.state, rtol=0, atol=1e-9)
    assert np.array_equal(a.motor_counts(), b.motor_counts())


def test_tune_gains_pole_placement():
    c = default_plant_config("bowden")
    g = tune_gains(c, 40.0, damping=0.8, integral_ratio=0.25)
    J = c.total_inertia
    assert g.kp == pytest.approx(J * 1600.0)
    assert g.kd == pytest.approx(2 * 0.8 * J * 40.0)
    assert g.ki == pytest.approx(g.kp * 40.0 * 0.25)
    assert g.kaff == pytest.approx(J)


@pytest.mark.skipif(not _accel.ENABLED, reason="numba not installed (or COCOA_DB_NUMBA=0): only the numpy path exists")
def test_warm_up_compiles_the_types_a_controller_run_uses(robot):
    """After ``accel.warm_up`` a controller run compiles nothing more: the warm-up examples have
    the callers' argument types, so no cycle (on a wire: no mailbox exchange) waits for numba."""
    from cocoa_db.control.controller import Controller, ControllerConfig

    _accel.warm_up()
    kernels = [k for k in _accel._KERNELS if k.example is not None]
    assert len(kernels) >= 3 and all(len(k._compiled.signatures) == 1 for k in kernels)
    for mode in ("csp", "ppm"):
        sim = Controller(robot, ControllerConfig(mode=mode))
        sim.start()
        sim.move_to({"left_elbow": 0.3, "torso_lift": 0.53}, 0.5)
        sim.close()
    assert all(len(k._compiled.signatures) == 1 for k in kernels)
