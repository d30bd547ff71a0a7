"""``cocoa-db fieldbus emulate``: the robot's EtherCAT drives as a segment on a network interface."""

from __future__ import annotations

import click

from cocoa_db.cli.options import count, load_robot_options, number, robot_options


@click.group("fieldbus")
def fieldbus():
    """Fieldbus tools: the emulated EtherCAT segment on a real interface."""


@fieldbus.command("emulate")
@click.option("--iface", required=True, help="network interface to answer EtherCAT frames on (e.g. one end of a veth pair)")
@robot_options
@click.option("--drives", type=count(1, 1000), default=None, help="emulate only the first N EtherCAT drives (default: all of the robot's)")
@click.option("--period", type=number(1e-5, 1.0), default=1e-3, show_default=True,
              help="control period the drives advance per cyclic frame, s (the master's DC SYNC0 cycle overrides it)")
@click.option("--start", "start", type=click.Choice(["zero", "home", "tuck"]), default="zero", show_default=True,
              help="initial joint positions: 0 clipped into the limits (the controller's default), the robot's home, "
                   "or tuck: the navigation configuration (arms tucked, torso down) where Scenario 3 starts")
@click.option("--poll", type=click.Choice(["block", "busy"]), default="block", show_default=True,
              help="wait for frames in recv (little CPU) or spin (lower latency, one core busy)")
@click.option("--commands/--no-commands", default=False, show_default=True,
              help="read fault-injection lines (lose N, miss NAME N, cut K, restore, status) on stdin, answer JSON on stdout")
def emulate(iface, urdf, srdf, drives, period, start, poll, commands):
    """Run the robot's CiA 402 drives (EPOS3, in the robot's joint order) as an EtherCAT segment
    on IFACE until SIGINT or SIGTERM. Any EtherCAT master (SOEM/pysoem, IgH, TwinCAT) on the
    other end of the link sees one slave per drive."""
    import signal
    import sys

    import numpy as np

    from cocoa_db.control.controller import ControllerConfig, ethercat_drives, joint_specs_from_robot
    from cocoa_db.errors import InvalidInput
    from cocoa_db.fieldbus.esc import EscSegment
    from cocoa_db.fieldbus.wire import WireEmulator, read_commands
    from cocoa_db.validate import check_int, check_number

    check_number("--period", period, positive=True)
    robot = load_robot_options(urdf, srdf)
    specs = joint_specs_from_robot(robot)
    ec = [i for i, s in enumerate(specs) if s.bus == "ethercat"]
    if drives is not None:
        check_int("--drives", drives, low=1, high=len(ec))
        ec = ec[:drives]
    if not ec:
        raise InvalidInput("--urdf: the robot has no EtherCAT joints to emulate")
    if start == "tuck":
        from cocoa_db.query.navigation import navigation_configuration

        q = navigation_configuration(robot)
    else:
        q = robot.q_home if start == "home" else np.array([min(max(0.0, s.lower), s.upper) for s in specs])
    q = np.clip(np.asarray(q, dtype=float), robot.lower, robot.upper)  # where the controller's Simulation starts
    _, plant, bank = ethercat_drives([specs[i] for i in ec], np.asarray(q)[ec], ControllerConfig(cycle_time=period))
    emulator = WireEmulator(EscSegment([bank], period=period), iface, poll=poll, plants=[plant])
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: emulator.stop())
    click.echo(f"emulating {len(ec)} EPOS3 drives on {iface} ({', '.join(specs[i].name for i in ec)}); "
               f"SIGINT or SIGTERM stops", err=True)
    if commands:
        read_commands(emulator, sys.stdin, sys.stdout)
    frames = emulator.serve()
    seg = emulator.segment
    click.echo(f"stopped after {frames} frames, {seg.cycles} cycles, {seg.time:.3f} s simulated", err=True)
