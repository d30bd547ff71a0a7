"""Measure the figures of issue 7: simulation speed of the 25-axis fieldbus at 1 kHz, and dual
against single loop on a Bowden-cable joint with elasticity and backlash on.

    .venv/bin/python benchmarks/fieldbus.py [--seconds 10] [--repeats 3] [--json]

1. Every one of the robot's 25 joints follows a smooth trajectory (the ``trajectory``
   reference input of each joint, repeated) in CSP at 1 kHz: 19 EPOS3-like drives on the
   EtherCAT segment, 6 AX-18A servos with goal SYNC_WRITEs and present-position reads through
   dynamixel-sdk every 10 ms. The ratio is simulated time / wall time (median of the repeats),
   with the servos on the in-process port and, once, on a pseudo-terminal; also simulated time
   per CPU second of the process, which other processes on a shared machine disturb less.
2. left_elbow, smooth trajectory, cable elasticity and backlash on: RMS of (demand - true
   joint position) in single and in dual loop.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import time

import numpy as np


def all_joint_trajectory(ctl, seconds: float):
    from cocoa_db.control.controller import JointTrajectory, reference_input

    t = np.arange(0.0, seconds + 1e-9, 0.01)
    cols = []
    here = ctl.current_positions()
    for j, spec in enumerate(ctl.specs):
        ref = reference_input("trajectory", spec, q0=here[j])
        period = ref.times[-1]
        cols.append(np.interp(t % period, ref.times, ref.positions[:, 0]))
    return JointTrajectory(ctl.names, t, np.stack(cols, axis=1))


def speed(seconds: float, repeats: int, transport: str) -> dict:
    from cocoa_db.control.controller import Controller, ControllerConfig
    from cocoa_db.robot import load_robot

    robot = load_robot()
    ratios, cpu_ratios = [], []
    for _ in range(repeats):
        ctl = Controller(robot, ControllerConfig(servo_transport=transport))
        ctl.start()
        traj = all_joint_trajectory(ctl, seconds)
        t0, c0 = time.perf_counter(), time.process_time()
        log = ctl.execute(traj)
        wall, cpu = time.perf_counter() - t0, time.process_time() - c0
        ctl.close()
        ratios.append(log.t[-1] / wall)
        cpu_ratios.append(log.t[-1] / cpu)
    return {"axes": len(ctl.names), "ethercat_axes": int(len(ctl.ec_idx)), "servo_axes": int(len(ctl.servo_idx)),
            "simulated_s": float(log.t[-1]), "ratio_median": statistics.median(ratios), "ratios": ratios,
            "cpu_ratio_median": statistics.median(cpu_ratios), "load_average": os.getloadavg()[0]}


def dual_vs_single() -> dict:
    from cocoa_db.control.controller import Controller, ControllerConfig, reference_input
    from cocoa_db.robot import load_robot

    robot = load_robot()
    out = {}
    for dual in (False, True):
        ctl = Controller(robot, ControllerConfig(dual_loop=dual, elasticity=True, backlash=True))
        spec = next(s for s in ctl.specs if s.name == "left_elbow")
        mid = 0.5 * (spec.lower + spec.upper)
        ctl = Controller(robot, ControllerConfig(dual_loop=dual, elasticity=True, backlash=True), q0={"left_elbow": mid})
        ctl.start()
        log = ctl.execute(reference_input("trajectory", spec, q0=mid))
        ctl.close()
        key = "dual" if dual else "single"
        out[f"{key}_rms_rad"] = log.rms_error("left_elbow")
        out[f"{key}_rms_percent"] = log.rms_percent("left_elbow")
        out[f"{key}_max_rad"] = float(np.abs(log.error("left_elbow")).max())
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=10.0, help="simulated seconds per run")
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args()
    from cocoa_db.fieldbus import _accel

    figures = {"numba_kernels": _accel.ENABLED}
    figures["speed_loopback"] = speed(args.seconds, args.repeats, "loopback")
    figures["speed_pty"] = speed(min(args.seconds, 5.0), 1, "pty")
    figures["left_elbow_smooth_trajectory"] = dual_vs_single()
    if args.json:
        print(json.dumps(figures, indent=2))
        return
    s, p, d = figures["speed_loopback"], figures["speed_pty"], figures["left_elbow_smooth_trajectory"]
    print(f"kernels: {'numba' if figures['numba_kernels'] else 'numpy'}")
    print(f"{s['axes']} axes ({s['ethercat_axes']} EtherCAT, {s['servo_axes']} Dynamixel) at 1 kHz, servos on the in-process port: "
          f"{s['ratio_median']:.1f}x real time (wall clock, median of {len(s['ratios'])}: {', '.join(f'{r:.1f}' for r in s['ratios'])}); "
          f"{s['cpu_ratio_median']:.1f}x per CPU second; load average {s['load_average']:.2f} on {os.cpu_count()} CPUs")
    print(f"same, servos on a pseudo-terminal through dynamixel-sdk: {p['ratio_median']:.1f}x real time "
          f"({p['cpu_ratio_median']:.1f}x per CPU second of this process; the servo thread is included)")
    print(f"left_elbow smooth trajectory, elasticity + backlash on: single loop RMS {d['single_rms_rad']:.5f} rad "
          f"({d['single_rms_percent']:.3f} %), dual loop RMS {d['dual_rms_rad']:.5f} rad ({d['dual_rms_percent']:.3f} %), "
          f"dual/single = {d['dual_rms_rad'] / d['single_rms_rad']:.2f}")


if __name__ == "__main__":
    main()
