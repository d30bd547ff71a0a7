"""Measure the figures of issue 8: PVFC passivity and convergence, HIC against the thesis, and
the wheel kinematics bars (and, when the fieldbus segment is available, the odometry drift of the
base driven through it).

    .venv/bin/python benchmarks/pvfc.py [--dt 0.002] [--json]

Prints one line per figure; ``--json`` prints them as one JSON object.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import sys
import time

import numpy as np


def pvfc_figures(dt: float) -> dict:
    from cocoa_db.contour import Ellipse, FigureEight
    from cocoa_db.control.pvfc import PVFCConfig, SimulationConfig, simulate

    out = {}
    for name, contour in (("ellipse", Ellipse()), ("figure8", FigureEight())):
        for damping in (0.0, 2.0):
            t0 = time.perf_counter()
            sim = SimulationConfig(duration=50.0, dt=dt, damping=damping, yaw_damping=0.1 * damping)
            r = simulate(contour, PVFCConfig(), sim, contour_name=name)
            el = time.perf_counter() - t0
            e = r.contour_error_norm
            key = f"{name}/{'damped' if damping else 'undamped'}"
            free = simulate(contour, PVFCConfig(), SimulationConfig(duration=20.0, dt=dt, windows=())) if not damping else None
            out[key] = {
                "passivity_error_relative": r.passivity_error,
                "controller_work_J": float(r.controller_work[-1]),
                "external_work_J": float(r.work[-1]),
                "dissipated_J": float(r.dissipated[-1]),
                "K_start_J": float(r.kinetic_energy[0]),
                "K_end_J": float(r.kinetic_energy[-1]),
                "contour_error_m": {f"t={t:g}": float(e[r.at(t)]) for t in (0.0, 7.0, 15.0, 17.0, 30.0, 36.0, 50.0)},
                "max_error_in_normal_window_m": float(e[r.at(30.0):r.at(36.0)].max()),
                "no_force_energy_drift_relative": (float(np.abs(free.kinetic_energy - free.kinetic_energy[0]).max()
                                                         / free.kinetic_energy[0]) if free is not None else None),
                "seconds": el,
            }
    return out


def hic_figures() -> dict:
    from cocoa_db.control.hic import hic_closed_form, hic_numeric_impact

    out = {}
    cases = {"cocoa@1": (0.5, 4.0, 5000.0, 1.0), "cocoa@2.5": (0.5, 4.0, 5000.0, 2.5), "puma560@1": (25.0, 4.0, 25000.0, 1.0)}
    for name, (m1, m2, k, v) in cases.items():
        for dt_max in (0.015, 0.036):
            r = hic_closed_form(m1, m2, k, v, dt_max)
            n = hic_numeric_impact(m1, m2, k, v, dt_max)
            out[f"{name}/HIC_{1e3 * dt_max:g}"] = {
                "short_impact_form": r.hic_short, "closed_form": r.hic, "numeric": n["hic"],
                "numeric_vs_closed_relative": n["hic"] / r.hic - 1, "hic_pub": r.hic_pub,
                "numeric_hic_pub": n["hic_pub"], "impact_ms": 1e3 * r.duration,
                "short_impact_limit_ms": 1e3 * r.short_impact_limit, "short_impact_valid": r.short_impact_valid,
                "short_form_overestimate": r.short_impact_overestimate,
            }
    return out


def wheel_figures() -> dict:
    from cocoa_db.control.wheels import (WheelBaseGeometry, forward_kinematics, inverse_kinematics,
                                         inverse_kinematics_trajectory, rolling_residuals, steering_flips)

    g = WheelBaseGeometry()
    rng = np.random.default_rng(8)
    tw = np.column_stack([rng.uniform(-1, 1, 1000), rng.uniform(-1, 1, 1000), rng.uniform(-2, 2, 1000)])
    t0 = time.perf_counter()
    cmd = inverse_kinematics(g, tw)
    t_ik = time.perf_counter() - t0
    est = forward_kinematics(g, cmd.steer, cmd.wheel_rate)
    t = np.arange(0, 6, 0.01)
    v = np.clip(np.minimum(t / 0.5, (2.5 - t) / 0.5), 0, 1) * 0.5
    w = np.clip(np.minimum((t - 3.0) / 0.5, (6.0 - t) / 0.5), 0, 1)
    line_turn = inverse_kinematics_trajectory(g, np.column_stack([v, 0 * t, w]))
    return {
        "random_twists": 1000,
        "max_rolling_residual_m_s": float(np.abs(rolling_residuals(g, tw, cmd.steer)).max()),
        "max_forward_twist_error": float(np.abs(est.twist - tw).max()),
        "inverse_us_per_twist": 1e6 * t_ik / 1000,
        "line_then_turn_flips": int(len(steering_flips(line_turn.steer))),
        "line_then_turn_max_steer_step_deg": float(np.degrees(np.abs(np.diff(line_turn.steer, axis=0)).max())),
    }


def drive_figures() -> dict | None:
    try:
        from cocoa_db.control import base_drive
    except ImportError:
        return None
    return base_drive.benchmark_figures()


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--dt", type=float, default=0.002)
    ap.add_argument("--json", action="store_true")
    a = ap.parse_args(argv)
    load = os.getloadavg()
    res = {"load_average": load, "wheels": wheel_figures(), "hic": hic_figures(), "pvfc": pvfc_figures(a.dt)}
    drive = drive_figures()
    if drive is not None:
        res["base_drive"] = drive
    if a.json:
        print(json.dumps(res, indent=2, default=float))
        return
    print(f"load average {load[0]:.2f} {load[1]:.2f} {load[2]:.2f}")
    for k, v in res["wheels"].items():
        print(f"wheels  {k}: {v:.3g}" if isinstance(v, float) else f"wheels  {k}: {v}")
    for k, v in res["hic"].items():
        print(f"hic     {k}: short {v['short_impact_form']:.5g}, closed {v['closed_form']:.5g}, numeric "
              f"{v['numeric']:.5g} ({100 * v['numeric_vs_closed_relative']:+.5f}%), HIC_pub {v['hic_pub']:.5g}, "
              f"T {v['impact_ms']:.2f} ms vs {v['short_impact_limit_ms']:.2f} ms -> short-impact "
              f"{'valid' if v['short_impact_valid'] else 'INVALID, short form +%.1f%%' % (100 * v['short_form_overestimate'])}")
    for k, v in res["pvfc"].items():
        errs = ", ".join(f"{t} {1e3 * e:.3g} mm" for t, e in v["contour_error_m"].items())
        drift = v["no_force_energy_drift_relative"]
        print(f"pvfc    {k}: |dK - W + D| {v['passivity_error_relative']:.2e} rel, W {v['external_work_J']:+.3f} J, "
              f"D {v['dissipated_J']:.3f} J, controller work {v['controller_work_J']:+.1e} J"
              + (f", no-force drift {drift:.1e}" if drift is not None else "")
              + f"; contour error {errs}; normal-window max {1e3 * v['max_error_in_normal_window_m']:.1f} mm; "
                f"{v['seconds']:.1f} s")
    if drive is not None:
        for k, v in drive.items():
            print(f"drive   {k}: {v}")


if __name__ == "__main__":
    sys.exit(main())
