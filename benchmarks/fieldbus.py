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
3. The wire (issue 17; needs root for a private network namespace, skipped otherwise): the 19
   drives emulated by ``cocoa-db fieldbus emulate`` on one end of a veth pair, SOEM (pysoem) on
   the other. (a) Cycle round trip (send_processdata to receive_processdata) at 1 kHz, paced by
   sleep, p50 / p99 / max, frames late (> 1 ms, > 2 ms) and wrong working counters, with the
   emulator blocking in recv and busy-polling. (b) Real-time factor of the controller: every
   joint holding for --wire-seconds, simulated time / wall time, ``ethercat="soem:IFACE"``
   unpaced against the in-process bus, in the same run.

    .venv/bin/python benchmarks/fieldbus.py --wire-only [--wire-cycles 3000]

4. Scenario 3 (mobile) over the wire (``--scenario``; root): ``cocoa-db scenario mobile
   --ethercat soem:IFACE`` inside a private namespace, the emulator started ``--start tuck``
   (where the scenario starts) on the other end; and the same scenario in-process, in the same
   run: success, simulated and wall time, real-time factor, the largest tracking errors.

    .venv/bin/python benchmarks/fieldbus.py --scenario [--db DIR]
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


def wire_round_trip(cycles: int, poll: str) -> dict:
    import pysoem

    from cocoa_db.fieldbus.wire import emulated_wire, in_netns

    with emulated_wire("--poll", poll) as (ns, emu):
        m = pysoem.Master()
        with in_netns(ns.name):
            m.open(ns.master_iface)
        try:
            n = m.config_init()
            m.config_map()
            m.state_check(pysoem.SAFEOP_STATE, 2_000_000)
            m.state = pysoem.OP_STATE
            m.send_processdata()
            m.receive_processdata(100_000)
            m.write_state()
            for _ in range(200):
                m.send_processdata()
                m.receive_processdata(100_000)
                if m.state_check(pysoem.OP_STATE, 50_000) == pysoem.OP_STATE:
                    break
            rtt, wrong = np.empty(cycles), 0
            t_next = time.perf_counter()
            t0, c0 = time.perf_counter(), time.process_time()
            for k in range(cycles):
                t_next += 1e-3
                a = time.perf_counter()
                m.send_processdata()
                wkc = m.receive_processdata(100_000)
                rtt[k] = time.perf_counter() - a
                wrong += wkc != m.expected_wkc
                pause = t_next - time.perf_counter()
                if pause > 0:
                    time.sleep(pause)
            wall = time.perf_counter() - t0
            m.state = pysoem.INIT_STATE
            m.write_state()
        finally:
            m.close()
    us = rtt * 1e6
    return {"slaves": n, "poll": poll, "cycles": cycles, "rate_hz": cycles / wall, "p50_us": float(np.median(us)),
            "p99_us": float(np.percentile(us, 99)), "max_us": float(us.max()), "late_1ms": int((us > 1000).sum()),
            "late_2ms": int((us > 2000).sum()), "wrong_wkc": int(wrong), "load_average": os.getloadavg()[0]}


def wire_real_time_factor(seconds: float) -> dict:
    from cocoa_db.control.controller import Controller, ControllerConfig
    from cocoa_db.fieldbus.wire import emulated_wire
    from cocoa_db.robot import load_robot

    robot = load_robot()
    out = {}
    with emulated_wire("--poll", "busy") as (ns, emu):
        for bus in ("sim", "soem"):
            ctl = Controller(robot, ControllerConfig(), ethercat="sim" if bus == "sim" else f"soem:{ns.master_iface}", netns=ns.name)
            ctl.start()
            t0 = time.perf_counter()
            log = ctl.hold(seconds)
            wall = time.perf_counter() - t0
            ctl.close()
            out[f"{bus}_ratio"] = float(log.t[-1] / wall)
    out["soem_over_sim"] = out["soem_ratio"] / out["sim_ratio"]
    out["load_average"] = os.getloadavg()[0]
    return out


def wire_figures(cycles: int, seconds: float) -> dict:
    from cocoa_db.fieldbus.wire import netns_unavailable

    reason = netns_unavailable()
    if reason:
        return {"skipped": reason}
    return {"round_trip": [wire_round_trip(cycles, poll) for poll in ("block", "busy")],
            "real_time_factor": wire_real_time_factor(seconds)}


def print_wire(w: dict) -> None:
    if "skipped" in w:
        print(f"wire: skipped ({w['skipped']})")
        return
    for r in w["round_trip"]:
        print(f"wire, {r['slaves']} drives, 1 kHz paced ({r['rate_hz']:.0f} Hz achieved), emulator {r['poll']}: cycle round trip "
              f"p50 {r['p50_us']:.0f} us, p99 {r['p99_us']:.0f} us, max {r['max_us']:.0f} us; late > 1 ms {r['late_1ms']}, "
              f"> 2 ms {r['late_2ms']} of {r['cycles']}; wrong WKC {r['wrong_wkc']}; load average {r['load_average']:.2f}")
    f = w["real_time_factor"]
    print(f"controller holding all 25 joints, unpaced: in-process {f['sim_ratio']:.1f}x real time, over the wire "
          f"{f['soem_ratio']:.2f}x real time (soem/sim = {f['soem_over_sim']:.3f}); load average {f['load_average']:.2f} "
          f"on {os.cpu_count()} CPUs")


def _scenario_report(cmd: list, out_dir: str) -> dict:
    import subprocess

    t0 = time.perf_counter()
    r = subprocess.run(cmd + ["-o", out_dir, "--no-snapshots", "--quiet"], capture_output=True, text=True)
    wall = time.perf_counter() - t0
    rep = {}
    path = os.path.join(out_dir, "report.json")
    if os.path.exists(path):
        with open(path) as f:
            rep = json.load(f)
    return {"exit": r.returncode, "wall_s": wall, "report": rep, "stdout": r.stdout[-2000:], "stderr": r.stderr[-2000:]}


def scenario_over_the_wire(db_dir: str) -> dict:
    """Scenario 3 in-process and over SOEM + the emulator in a private namespace."""
    import sys
    import tempfile

    from cocoa_db.fieldbus.wire import EmulatorProcess, Netns, netns_unavailable

    reason = netns_unavailable()
    if reason:
        return {"skipped": reason}
    cli = [sys.executable, "-c", "from cocoa_db.cli.main import cli; cli()", "scenario", "mobile", "--db", db_dir]
    out = {}
    with tempfile.TemporaryDirectory() as tmp:
        out["sim"] = _scenario_report(cli, os.path.join(tmp, "sim"))
        with Netns() as ns:
            emu = EmulatorProcess(ns, "--start", "tuck")
            try:
                out["soem"] = _scenario_report(ns.exec_prefix() + cli + ["--ethercat", f"soem:{ns.master_iface}"],
                                               os.path.join(tmp, "soem"))
                out["soem"]["emulator"] = emu.command("status")["cycles"]
            finally:
                out["soem"]["emulator_exit"] = emu.stop()[0]
    out["load_average"] = os.getloadavg()[0]
    return out


def print_scenario(w: dict) -> None:
    if "skipped" in w:
        print(f"scenario over the wire: skipped ({w['skipped']})")
        return
    for bus in ("sim", "soem"):
        r = w[bus]
        rep = r["report"]
        ex = rep.get("execution", {})
        track = rep.get("tracking_errors", {})
        worst = sorted(((v["max"], k) for k, v in track.items() if isinstance(v, dict) and "max" in v), reverse=True)[:3]
        print(f"scenario mobile, ethercat {bus}: success {rep.get('success')} (exit {r['exit']}), wall {r['wall_s']:.1f} s; "
              f"execution {ex.get('sim_time_s')} s simulated in {ex.get('wall_time_s')} s ({ex.get('real_time_factor')}x real "
              f"time); largest tracking errors {[(k, v) for v, k in worst]}; objects {rep.get('objects')}")
        if r["exit"]:
            print("  stderr:", r["stderr"][-800:])
    print(f"emulator cyclic frames {w['soem'].get('emulator')}, emulator exit {w['soem'].get('emulator_exit')}; "
          f"load average {w['load_average']:.2f} on {os.cpu_count()} CPUs")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=10.0, help="simulated seconds per run")
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--json", action="store_true")
    ap.add_argument("--wire-cycles", type=int, default=3000, help="1 kHz cycles per wire round-trip measurement")
    ap.add_argument("--wire-seconds", type=float, default=3.0, help="simulated seconds of the real-time-factor runs")
    ap.add_argument("--wire-only", action="store_true", help="measure the wire only (section 3)")
    ap.add_argument("--scenario", action="store_true", help="Scenario 3 in-process and over the wire only (section 4)")
    ap.add_argument("--db", default="db-small", help="databases of the scenario (missing small ones are built)")
    args = ap.parse_args()
    if args.scenario:
        w = scenario_over_the_wire(os.path.abspath(args.db))
        print(json.dumps(w, indent=2)) if args.json else print_scenario(w)
        return
    if args.wire_only:
        w = wire_figures(args.wire_cycles, args.wire_seconds)
        print(json.dumps(w, indent=2)) if args.json else print_wire(w)
        return
    from cocoa_db import accel as _accel

    figures = {"numba_kernels": _accel.ENABLED}
    figures["speed_loopback"] = speed(args.seconds, args.repeats, "loopback")
    figures["speed_pty"] = speed(min(args.seconds, 5.0), 1, "pty")
    figures["left_elbow_smooth_trajectory"] = dual_vs_single()
    figures["wire"] = wire_figures(args.wire_cycles, args.wire_seconds)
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
    print_wire(figures["wire"])


if __name__ == "__main__":
    main()
