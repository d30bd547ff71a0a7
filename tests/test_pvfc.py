"""Passive velocity field control of the base (thesis Section 3.5) and the contours it tracks."""

import json
import math

import numpy as np
import pytest

from cocoa_db.contour import (
    ClosestPointTracker,
    Ellipse,
    FigureEight,
    SplineContour,
    load_contour_csv,
    make_contour,
)
from cocoa_db.control.pvfc import (
    FIGURE_FILES,
    PVFC,
    THESIS_FORCE_WINDOWS,
    ForceWindow,
    PVFCConfig,
    SimulationConfig,
    simulate,
)
from cocoa_db.errors import InvalidInput, PlanningFailed

DT = 0.004  # passivity holds at any step; a coarser one keeps the suite fast


@pytest.fixture(scope="module")
def thesis_run():
    """The Section 3.5 run on the ellipse: force windows 1-7 s, 15-17 s (negative), 30-36 s (normal)."""
    return simulate(Ellipse(), PVFCConfig(), SimulationConfig(duration=46.0, dt=DT), contour_name="ellipse")


@pytest.fixture(scope="module")
def damped_run():
    return simulate(Ellipse(), PVFCConfig(), SimulationConfig(duration=46.0, dt=DT, damping=2.0, yaw_damping=0.2))


def test_passivity_energy_change_equals_external_work(thesis_run):
    r = thesis_run
    # every window did real work
    s = r.summary()
    works = [w["work_J"] for w in s["windows"]]
    assert works[0] > 5.0 and works[1] < -3.0 and abs(works[2]) > 0.1
    # K(t) - K(0) = W(t) over the whole run, to 1e-6 relative (the bar); measured ~1e-13
    assert r.passivity_error < 1e-6
    assert r.passivity_error < 1e-10
    # the controller neither adds nor removes energy: its work is round-off
    assert np.abs(r.controller_work).max() < 1e-9
    # between windows the energy is constant
    for t0, t1 in ((7.2, 15.0), (17.2, 30.0), (36.2, 46.0)):
        seg = r.kinetic_energy[r.at(t0):r.at(t1)]
        assert np.ptp(seg) < 1e-10 * seg.mean()


def test_energy_constant_without_external_force():
    r = simulate(FigureEight(), PVFCConfig(), SimulationConfig(duration=12.0, dt=DT, windows=()))
    K = r.kinetic_energy
    assert np.abs(K - K[0]).max() / K[0] < 1e-12
    assert np.all(r.work == 0.0)
    # yet energy moves between flywheel and base: the base accelerates from rest
    assert r.base_energy[0] == 0.0 and r.base_energy[-1] > 3.0


def test_contour_error_converges_after_each_disturbance(thesis_run):
    r = thesis_run
    e = r.contour_error_norm
    assert e[0] == pytest.approx(0.1, abs=1e-9)  # the initial offset
    # the normal force opens a real contour error...
    i0, i1 = r.at(30.0), r.at(36.0)
    assert e[i0:i1].max() > 0.03
    # ... and after every window (and the initial offset) it decays to zero
    assert e[r.at(15.0)] < 1e-5
    assert e[r.at(30.0)] < 1e-5
    assert e[-1] < 1e-5
    # monotone decay at the end: exponential convergence
    tail = e[r.at(40.0):]
    assert tail[-1] < tail[0] * 1e-2


def test_velocity_converges_to_scaled_field(thesis_run):
    # eq. 3.14: q_dot -> rho V with rho = sqrt(K / E_bar)
    r = thesis_run
    ctl = PVFC(Ellipse(), r.config)
    for t in (14.0, 29.0, 45.0):
        k = r.at(t)
        fs = ctl.field(r.q[k], r.v_bar[k], r.s[k])
        rho = math.sqrt(r.kinetic_energy[k] / r.config.energy)
        np.testing.assert_allclose(r.v_bar[k], rho * fs.V, atol=1e-4)


def test_damped_run_energy_bookkeeping(damped_run):
    r = damped_run
    assert r.dissipated[-1] > 10.0
    assert r.passivity_error < 1e-6
    # with damping and no force the energy only decreases
    seg = r.kinetic_energy[r.at(7.2):r.at(15.0)]
    assert np.all(np.diff(seg) < 0)
    assert r.kinetic_energy[-1] < r.kinetic_energy[0] + r.work[-1] - 10.0


def test_control_law_is_skew_and_follows_field_on_field():
    rng = np.random.default_rng(0)
    ctl = PVFC(FigureEight(), PVFCConfig())
    for _ in range(20):
        s = rng.uniform(0, 2 * np.pi)
        q = np.r_[ctl.contour.point(s) + rng.normal(0, 0.05, 2), rng.uniform(-3, 3)]
        v = rng.normal(0, 0.5, 4)
        Om, fs = ctl.skew_matrix(q, v, s)
        np.testing.assert_array_equal(Om, -Om.T)
        assert abs(v @ ctl.control(q, v, s)) < 1e-12
        # the augmented field has the constant energy E_bar (eq. 3.17)
        assert 0.5 * fs.V @ (ctl.M_bar * fs.V) == pytest.approx(ctl.config.energy, rel=1e-12)
        # its derivative along the motion keeps that energy (V^T M V_dot = 0)
        assert abs(fs.V @ (ctl.M_bar * fs.V_dot)) < 1e-9
    # on the field (q_dot = V) the feed-forward term is exactly the inverse dynamics M V_dot
    s = 0.7
    q = np.r_[ctl.contour.point(s), 0.2]
    fs = ctl.field(q, np.zeros(4), s)
    for _ in range(3):  # fixed point: V_dot depends on the velocity
        fs = ctl.field(q, fs.V, s)
    tau = ctl.control(q, fs.V, s)
    np.testing.assert_allclose(tau, ctl.M_bar * fs.V_dot, atol=1e-9)


def test_field_derivative_matches_finite_differences():
    ctl = PVFC(Ellipse(), PVFCConfig())
    q = np.array([1.9, 0.3, 1.4])
    v = np.array([-0.1, 0.35, 0.2, 1.5])
    s = float(ctl.contour.closest(q[:2])) + 0.01
    fs = ctl.field(q, v, s)
    h = 1e-6
    qp, sp = q + h * v[:3], s + h * fs.s_dot
    qm, sm = q - h * v[:3], s - h * fs.s_dot
    fd = (ctl.field(qp, v, sp).V - ctl.field(qm, v, sm).V) / (2 * h)
    np.testing.assert_allclose(fs.V_dot, fd, atol=1e-7)


def test_tracker_converges_to_closest_point():
    c = Ellipse()
    tr = ClosestPointTracker(c)
    r = np.array([2.1, 0.4])
    s = 0.0  # wrong start
    for _ in range(400):
        s += 0.005 * tr.rate(s, r, np.zeros(2))
    assert s == pytest.approx(float(c.closest(r)), abs=1e-6)
    with pytest.raises(PlanningFailed) as exc:
        tr.rate(0.0, np.array([-5.0, 0.0]), np.zeros(2))  # beyond the centre of curvature
    assert exc.value.reason == "tracker_lost"


def test_figure8_and_spline_contours_tracked(tmp_path):
    # a CSV of a rounded square, header row, closed by repeating the first point
    ang = np.linspace(0, 2 * np.pi, 41)
    pts = np.column_stack([1.5 * np.sign(np.cos(ang)) * np.abs(np.cos(ang)) ** 0.5,
                           1.0 * np.sign(np.sin(ang)) * np.abs(np.sin(ang)) ** 0.5])
    pts[-1] = pts[0]
    path = tmp_path / "square.csv"
    path.write_text("x,y\n" + "\n".join(f"{x:.6f},{y:.6f}" for x, y in pts))
    spl = load_contour_csv(path)
    assert spl.closed and spl.period == pytest.approx(spl.length(), rel=1e-3)
    speed = np.linalg.norm(spl.derivatives(np.linspace(0, spl.period, 500))[1], axis=1)
    assert np.abs(speed - 1).max() < 0.02  # arc-length parameterisation
    for c in (FigureEight(), spl):
        r = simulate(c, PVFCConfig(speed=0.3), SimulationConfig(duration=20.0, dt=DT, windows=(
            ForceWindow(2.0, 5.0, "tangential", 5.0), ForceWindow(8.0, 10.0, "normal", 8.0))))
        assert r.passivity_error < 1e-6
        assert r.contour_error_norm[-1] < 1e-3


def test_open_contour_ends_the_run(tmp_path):
    x = np.linspace(0, 3, 20)
    spl = SplineContour(points=tuple(zip(x, 0.2 * np.sin(x))))
    assert not spl.closed
    r = simulate(spl, PVFCConfig(speed=0.4), SimulationConfig(duration=60.0, dt=0.01, windows=()))
    assert r.t[-1] < 30.0 and r.s[-1] >= spl.s_max - 0.01


def test_contour_geometry():
    e = Ellipse(a=2.0, b=1.0)
    assert e.length() == pytest.approx(9.688448220547675, rel=1e-9)  # Ramanujan-exact value
    assert e.curvature(0.0) == pytest.approx(2.0 / 1.0**2)
    f8 = FigureEight()
    assert np.all(np.linalg.norm(f8.derivatives(np.linspace(0, 2 * np.pi, 1000))[1], axis=1) > 0.5)
    pts = np.array([[2.5, 0.1], [-1.0, 1.5], [0.3, -0.9]])
    s = e.closest(pts)
    f, d1, _ = e.derivatives(s)
    assert np.abs(np.sum(d1 * (pts - f), axis=1)).max() < 1e-10


def test_make_contour_and_csv_errors(tmp_path):
    assert isinstance(make_contour("ellipse"), Ellipse)
    assert isinstance(make_contour("figure8"), FigureEight)
    with pytest.raises(InvalidInput, match="ellipse"):
        make_contour("no-such-contour")
    bad = tmp_path / "bad.csv"
    bad.write_text("x,y\n0,0\n1,zz\n")
    with pytest.raises(InvalidInput, match="row"):
        load_contour_csv(bad)
    few = tmp_path / "few.csv"
    few.write_text("0,0\n1,0\n")
    with pytest.raises(InvalidInput, match="at least"):
        load_contour_csv(few)


@pytest.mark.parametrize(
    "kwargs, word",
    [
        (dict(energy=1.0), "energy must exceed"),
        (dict(mass=-1.0), "mass"),
        (dict(heading="sideways"), "heading"),
        (dict(speed=float("nan")), "speed"),
    ],
)
def test_config_validation(kwargs, word):
    with pytest.raises(InvalidInput, match=word):
        PVFCConfig(**kwargs)


def test_sim_config_validation():
    with pytest.raises(InvalidInput, match="t_end"):
        ForceWindow(5.0, 2.0)
    with pytest.raises(InvalidInput, match="damping"):
        SimulationConfig(damping=-1.0)
    with pytest.raises(InvalidInput, match="windows"):
        SimulationConfig(windows=("not a window",))
    assert [w.kind for w in THESIS_FORCE_WINDOWS] == ["tangential", "tangential", "normal"]
    assert [(w.t_start, w.t_end) for w in THESIS_FORCE_WINDOWS] == [(1, 7), (15, 17), (30, 36)]


def test_energy_too_low_for_disturbance_is_reported():
    cfg = PVFCConfig(energy=5.0, speed=0.4)  # m v^2 / 2 = 4.8 J: no margin for a contour error
    with pytest.raises(PlanningFailed) as exc:
        simulate(Ellipse(), cfg, SimulationConfig(duration=5.0, dt=0.01, initial_offset=0.3, windows=()))
    assert exc.value.reason == "energy_too_low"


def test_cli_pvfc_writes_the_figures(tmp_path):
    from click.testing import CliRunner

    from cocoa_db.cli.base_cmds import pvfc

    ang = np.linspace(0, 2 * np.pi, 25)
    csv = tmp_path / "loop.csv"
    csv.write_text("\n".join(f"{1.5 * np.cos(a):.6f},{np.sin(a) + 0.2 * np.sin(3 * a):.6f}" for a in ang))
    out_dir = tmp_path / "figs"
    res = CliRunner().invoke(pvfc, ["--contour", str(csv), "-o", str(out_dir), "--duration", "4",
                                    "--dt", "0.02", "--json"])
    assert res.exit_code == 0, res.output
    out = json.loads(res.output)
    assert out["undamped"]["passivity_error_relative"] < 1e-6
    for name in FIGURE_FILES.values():
        p = out_dir / name
        assert p.is_file() and p.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
